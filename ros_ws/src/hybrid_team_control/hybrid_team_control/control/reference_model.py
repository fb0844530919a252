"""The linear reference model (27)/(28) of every agent: dX_r/dt = A_r X_r + B_r r (Remark 1)."""
from __future__ import annotations

from functools import cached_property
from typing import Mapping

import numpy as np
from scipy.linalg import expm

from ..models.validation import as_vector, positive_scalar
from .layouts import N_R
from .plan_utils import _check_keys, _matrix, _number


class ReferenceModel:
    """Linear reference model (27)/(28): dX_r/dt = A_r X_r + B_r r, A_r Hurwitz (Remark 1).

    Defaults A_r = -10 I_n, B_r = 10 I_n (Section VI.A).  A_r, B_r may be full matrices or scalars
    (times I_n); `rate` sets A_r = -rate I, B_r = rate I; B_r defaults to -A_r (unit DC gain).
    """

    def __init__(self, A_r=None, B_r=None, n: int = N_R, rate=None):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n: expected a positive integer, got {n!r}")
        n = int(n)
        if rate is not None:
            if A_r is not None or B_r is not None:
                raise ValueError("rate: give either rate or A_r/B_r, not both")
            k = positive_scalar("rate", rate)
            A_r, B_r = -k, k
        if A_r is None:
            A_r = -10.0
            B_r = 10.0 if B_r is None else B_r
        A = self._as_matrix("A_r", A_r, n, None)
        B = -A if B_r is None else self._as_matrix("B_r", B_r, n, "any")
        eig = np.linalg.eigvals(A)
        if not np.max(eig.real) < 0.0:
            raise ValueError(f"A_r: not Hurwitz (max Re(eig) = {np.max(eig.real):.3g}); "
                             "the reference model must be asymptotically stable (Remark 1)")
        self.n, self.m = n, B.shape[1]
        self.A_r, self.B_r = A, B
        self._zoh: dict = {}

    @staticmethod
    def _as_matrix(name, value, n, cols):
        """Scalar -> value * I_n; else an n x n (cols None) or n x m (cols 'any') finite matrix."""
        if np.ndim(value) == 0:
            return _number(name, value) * np.eye(n)
        shape = np.shape(value)
        m = shape[1] if cols == "any" and len(shape) == 2 and shape[1] >= 1 else n
        return _matrix(name, value, (n, m))

    @classmethod
    def from_config(cls, cfg: Mapping, n: int = N_R, where: str = "reference_model") -> "ReferenceModel":
        """{rate: 10} or {A_r: ..., B_r: ...} (matrices or scalars)."""
        _check_keys(cfg, [], ["rate", "A_r", "B_r"], where)
        try:
            return cls(cfg.get("A_r"), cfg.get("B_r"), n=n, rate=cfg.get("rate"))
        except ValueError as exc:
            raise ValueError(f"{where}.{exc}") from None

    def derivative(self, X_r, r) -> np.ndarray:
        """Right-hand side of (27)/(28)."""
        return self.A_r @ as_vector("X_r", X_r, self.n) + self.B_r @ as_vector("r", r, self.m)

    def zoh(self, dt) -> tuple:
        """(A_d, B_d) = (e^{A_r dt}, int_0^dt e^{A_r s} ds B_r): the exact zero-order-hold
        discretisation of (27)/(28) over dt (cached; dt rounded to 1e-12 s)."""
        if type(dt) is float and dt > 0.0:
            dt = round(dt, 12)                           # k dt - (k-1) dt jitters in the last bits
        else:
            dt = round(positive_scalar("dt", dt), 12)
        ab = self._zoh.get(dt)
        if ab is None:
            n, m = self.n, self.m
            aug = np.zeros((n + m, n + m))
            aug[:n, :n], aug[:n, n:] = self.A_r, self.B_r
            E = expm(aug * dt)
            ab = (E[:n, :n].copy(), E[:n, n:].copy())
            if len(self._zoh) >= 32:
                self._zoh.clear()
            self._zoh[dt] = ab
        return ab

    def step(self, X_r, r, dt) -> np.ndarray:
        """Exact zero-order-hold step of (27)/(28) over dt with r held constant."""
        Ad, Bd = self.zoh(dt)
        return Ad @ as_vector("X_r", X_r, self.n) + Bd @ as_vector("r", r, self.m)

    @cached_property
    def steady_state_gain(self) -> np.ndarray:
        """S = -A_r^{-1} B_r: X_r = S r at rest (Remark 1)."""
        return np.ascontiguousarray(-np.linalg.solve(self.A_r, self.B_r))

    def steady_state(self, r) -> np.ndarray:
        """Remark 1: X_r = -A_r^{-1} B_r r (= r for the defaults)."""
        return -np.linalg.solve(self.A_r, self.B_r @ as_vector("r", r, self.m))

