r"""LMI pole regions (D-stability, Chilali & Gahinet 1996) for the PDC closed loops, replacing the
gain cap of N21 (design/NOTES.md N49).

With the common Lyapunov matrix W of (76)/(78) and the PDC gains K_k = Y_k W^{-1}, the closed loop
of vertex k, A_cl,k = A_k + g K_k, has ``A_cl,k W = A_k W + g Y_k``, and the two standard region
LMIs are linear in (W, Y_k):

* decay rate alpha (every pole has Re < -alpha)::

      A_k W + W A_k^T + g Y_k + Y_k^T g^T + 2 alpha W  < 0

* disk of centre -c and radius r (every pole has |lambda + c| < r)::

      [[-r W,              (A_k W + g Y_k + c W)^T],
       [A_k W + g Y_k + c W,             -r W     ]]  < 0

Because g is the same at every vertex, the PDC loop sum_k h_k (A_k + g K_k) is a convex combination
of the vertex loops, and both LMIs are affine in (A_k, Y_k) with W fixed: they hold for every
frozen h, i.e. every frozen closed loop of the model has its poles in the region (quadratic
D-stability, with the same W that certifies (76)).

Why a disk for the 100 Hz zero-order hold (sample time h): the forward-Euler step of the loop is
``I + h A_cl = (1 - h c) I + h (A_cl + c I)``; the disk LMI says ``||A_cl + c I||_P < r`` with
``P = W^{-1}``, so ``||I + h A_cl||_P <= |1 - h c| + h r``.  With ``h c <= 1`` and ``r < c`` this
is ``<= 1 - h (c - r) < 1``: the sampled loop contracts in the same norm.  ``c + r <= 1 / h``
(checked at parsing) keeps every pole's ``|lambda| h <= 1``, where the zero-order-hold loop
``e^{A h} + Gamma K`` differs from the Euler step by O((|lambda| h)^2); that remainder is not
bounded here, so the design's discretised loops are checked numerically
(:func:`sampled_loop_check`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import numpy as np
import scipy.linalg as sla


@dataclasses.dataclass(frozen=True)
class PoleRegion:
    """Pole region of the vertex closed loops: Re < -min_decay and |lambda + disk_center| <
    disk_radius (either may be absent: 0 / None), designed for the zero-order hold at sample_time.
    With a sample time and no disk given, the disk is centre -1/(2h), radius 1/(2h) - min_decay
    (|lambda| < 1/h; it implies the decay rate, so only the disk LMI is imposed)."""
    min_decay: float = 0.0               # alpha, 1/s
    disk_center: float | None = None     # c > 0: the disk's centre is -c
    disk_radius: float | None = None     # r > 0
    sample_time: float | None = None     # h, s: the control period the region is chosen for

    KEYS = ("min_decay", "disk_center", "disk_radius", "sample_time")

    @property
    def has_disk(self) -> bool:
        return self.disk_radius is not None

    @property
    def decay_block(self) -> bool:
        """Whether the decay-rate LMI is needed: a disk with c - r >= alpha implies it."""
        implied = self.has_disk and self.disk_center - self.disk_radius >= self.min_decay
        return self.min_decay > 0 and not implied

    def to_array(self) -> np.ndarray:
        """[alpha, c, r, h] with NaN for an absent disk / sample time (the artifact's layout)."""
        nan = math.nan
        return np.array([self.min_decay, nan if self.disk_center is None else self.disk_center,
                         nan if self.disk_radius is None else self.disk_radius,
                         nan if self.sample_time is None else self.sample_time], float)

    @classmethod
    def from_array(cls, a) -> "PoleRegion | None":
        a = np.asarray(a, float).reshape(-1)
        if a.shape != (4,):
            raise ValueError(f"pole_region: expected 4 entries [alpha, c, r, h], got shape {a.shape}")
        opt = [None if math.isnan(x) else float(x) for x in a[1:]]
        return cls.validated(float(a[0]), *opt, where="pole_region")

    @classmethod
    def validated(cls, min_decay, disk_center, disk_radius, sample_time, where: str) -> "PoleRegion":
        def num(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        if not (num(min_decay) and min_decay >= 0):
            raise ValueError(f"{where}.min_decay: expected a number >= 0 (1/s), got {min_decay!r}")
        if (disk_center is None) != (disk_radius is None):
            raise ValueError(f"{where}: disk_center and disk_radius go together (the disk |lambda + c| < r)")
        if disk_center is None and sample_time is not None and num(sample_time) and sample_time > 0:
            # default disk: centre -1/(2h), radius 1/(2h) - alpha: |lambda| < 1/h and Re < -alpha
            disk_center = 0.5 / sample_time
            disk_radius = disk_center - min_decay if num(min_decay) else None
            if disk_radius is not None and not disk_radius > 0:
                raise ValueError(f"{where}: min_decay {min_decay:g} >= 1 / (2 sample_time) = {disk_center:g} 1/s")
        if disk_radius is not None:
            if not (num(disk_center) and num(disk_radius) and disk_center > 0 and disk_radius > 0):
                raise ValueError(f"{where}: disk_center and disk_radius must be numbers > 0, got "
                                 f"{disk_center!r}, {disk_radius!r}")
            if disk_radius > disk_center:
                raise ValueError(f"{where}: disk_radius {disk_radius:g} > disk_center {disk_center:g}: the disk "
                                 f"would reach into the right half-plane")
            if min_decay >= disk_center + disk_radius:
                raise ValueError(f"{where}: min_decay {min_decay:g} leaves no part of the disk")
        if sample_time is not None:
            if not (num(sample_time) and sample_time > 0):
                raise ValueError(f"{where}.sample_time: expected a number > 0 (s), got {sample_time!r}")
            if disk_radius is None:
                raise ValueError(f"{where}: sample_time needs a disk (its poles must satisfy |lambda| h <= 1)")
            if (disk_center + disk_radius) * sample_time > 1 + 1e-12:
                raise ValueError(f"{where}: disk_center + disk_radius = {disk_center + disk_radius:g} 1/s exceeds "
                                 f"1 / sample_time = {1 / sample_time:g} 1/s (N49)")
        return cls(float(min_decay), None if disk_center is None else float(disk_center),
                   None if disk_radius is None else float(disk_radius),
                   None if sample_time is None else float(sample_time))

    @classmethod
    def parse(cls, m, where: str) -> "PoleRegion | None":
        """A design YAML's `pole_region` mapping (None: no region)."""
        if m is None:
            return None
        if not isinstance(m, Mapping):
            raise ValueError(f"{where}: expected a mapping {{min_decay, disk_center, disk_radius, sample_time}}")
        unknown = set(m) - set(cls.KEYS)
        if unknown:
            raise ValueError(f"{where}: unknown key '{sorted(unknown)[0]}' (expected {', '.join(cls.KEYS)})")
        return cls.validated(m.get("min_decay", 0.0), m.get("disk_center"), m.get("disk_radius"),
                             m.get("sample_time"), where)

    def describe(self) -> str:
        parts = [f"Re(lambda) < -{self.min_decay:g}"] if self.min_decay > 0 else []
        if self.has_disk:
            parts.append(f"|lambda + {self.disk_center:g}| < {self.disk_radius:g}")
        if self.sample_time is not None:
            parts.append(f"for a {1 / self.sample_time:g} Hz zero-order hold")
        return ", ".join(parts) or "no pole region"


# ----------------------------------------------------------------------------- numpy blocks
def region_blocks(region: PoleRegion, W: np.ndarray, Y: np.ndarray, A: np.ndarray, g: np.ndarray) -> list:
    """The region LMIs' left-hand sides at every vertex: a list of (L, N, N) stacks (decay, disk)."""
    A = np.asarray(A, float)
    Y = np.asarray(Y, float)
    if Y.ndim == 2:
        Y = np.broadcast_to(Y, (A.shape[0],) + Y.shape)
    X = A @ W + g @ Y                      # A_cl,k W
    n = W.shape[0]
    out = []
    if region.decay_block:
        out.append(X + X.transpose(0, 2, 1) + 2.0 * region.min_decay * W)
    if region.has_disk:
        L = A.shape[0]
        B = np.zeros((L, 2 * n, 2 * n))
        B[:, :n, :n] = -region.disk_radius * W
        B[:, n:, n:] = -region.disk_radius * W
        Xc = X + region.disk_center * W
        B[:, n:, :n] = Xc
        B[:, :n, n:] = Xc.transpose(0, 2, 1)
        out.append(B)
    return out


def region_max_eig(region: PoleRegion | None, W, Y, A, g) -> np.ndarray | None:
    """(L,) largest eigenvalue over the region blocks of each vertex (None without a region)."""
    if region is None:
        return None
    blocks = region_blocks(region, W, Y, A, g)
    if not blocks:
        return None
    return np.max([np.linalg.eigvalsh(0.5 * (B + B.transpose(0, 2, 1)))[:, -1] for B in blocks], axis=0)


# ----------------------------------------------------------------------------- the sampled loop
def zoh(A: np.ndarray, g: np.ndarray, h: float) -> tuple:
    """(Phi, Gamma) of the zero-order-hold discretisation of (A, g) at sample time h."""
    n, m = g.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, g
    E = sla.expm(M * h)
    return E[:n, :n], E[:n, n:]


def sampled_loop_check(A_list, K_list, g: np.ndarray, W: np.ndarray, h: float) -> dict:
    """The zero-order-hold closed loops Phi + Gamma K at the given (A, K) pairs: the largest spectral
    radius, and the largest P-norm ||Phi_cl||_P (P = W^{-1}; < 1: every frozen sampled loop contracts
    the same quadratic form, a common Lyapunov function of the sampled system)."""
    w, V = np.linalg.eigh(0.5 * (W + W.T))
    if not w.min() > 0:
        raise ValueError("W is not positive definite")
    Ph = (V / np.sqrt(w)) @ V.T            # P^{1/2}
    Pmh = (V * np.sqrt(w)) @ V.T           # P^{-1/2}
    rad, pn = [], []
    for A, K in zip(A_list, K_list):
        Phi, Gam = zoh(A, g, h)
        F = Phi + Gam @ K
        rad.append(float(np.max(np.abs(np.linalg.eigvals(F)))))
        pn.append(float(np.linalg.norm(Ph @ F @ Pmh, 2)))
    rad, pn = np.array(rad), np.array(pn)
    return {"n": int(rad.size), "max_spectral_radius": float(rad.max()), "max_P_norm": float(pn.max()),
            "spectral_radius": rad, "P_norm": pn}
