"""Numerical LPV data of an agent's error system, Section V.A (66), and the model-error bounds of
Assumption IV.1 (55).

The sampled system matrix at a point e_k is [A_k | D_k | A_-k] with A_k = d f~_o/d e at e_k by
central differences (the paper's point: no analytic model needed), D_k = D~(e_k), A_-k = f~_-(e_k).
A scheduling box picks which coordinates of e vary (the others stay at a nominal point) and their
ranges; `dependence_report` tells, numerically, which coordinates the matrices depend on.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .design_config import ScheduledCoordinate, distinct_indices


def numerical_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences, one column per coordinate of x."""
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fun(xp) - fun(xm)) / (2.0 * h))
    return np.column_stack(cols)


@dataclass
class SchedulingBox:
    """Which coordinates of e vary over the design region, and how."""
    names: list
    indices: np.ndarray          # into e
    lower: np.ndarray
    upper: np.ndarray
    points: np.ndarray           # grid points per coordinate
    nominal: np.ndarray          # e at which the non-scheduled coordinates are held
    minus: np.ndarray = None     # p_k = e[indices[k]] - e[minus[k]] where minus[k] >= 0

    def __post_init__(self):
        if self.minus is None:
            self.minus = np.full(len(self.indices), -1)

    def embed(self, p) -> np.ndarray:
        e = self.nominal.copy()
        e[self.indices] = p
        rel = self.minus >= 0
        e[self.indices[rel]] += e[self.minus[rel]]
        return e

    def extract(self, e) -> np.ndarray:
        """The scheduling vector of an error state (what the run-time weights are evaluated at)."""
        p = np.asarray(e, float)[self.indices].copy()
        rel = self.minus >= 0
        p[rel] -= np.asarray(e, float)[self.minus[rel]]
        return p

    def grids(self) -> list:
        return [np.linspace(lo, hi, int(n)) for lo, hi, n in zip(self.lower, self.upper, self.points)]

    @classmethod
    def from_config(cls, items: list, nominal: np.ndarray, where: str) -> "SchedulingBox":
        """From the mappings of a design YAML's `scheduling` list (design_config.ScheduledCoordinate)."""
        return cls.from_items([ScheduledCoordinate.parse(item, f"{where}[{k}]", nominal.size)
                               for k, item in enumerate(items)], nominal, where)

    @classmethod
    def from_items(cls, items, nominal: np.ndarray, where: str) -> "SchedulingBox":
        """From validated ScheduledCoordinate items (indices into `nominal`, the error state)."""
        distinct_indices(items, where)
        return cls([it.name for it in items], np.array([it.index for it in items]),
                   np.array([it.lower for it in items]), np.array([it.upper for it in items]),
                   np.array([it.points for it in items]), nominal.astype(float),
                   np.array([it.minus_index for it in items]))


@dataclass
class AgentLPV:
    """System-matrix function of one agent type's error system (duck-typed: .f, .disturbance_matrix,
    .coupling_matrix, .input_matrix, .n)."""
    error_system: object
    coupling_gain: float = 0.01
    h: float = 1e-6
    shapes: tuple = field(init=False)

    def __post_init__(self):
        es = self.error_system
        e0 = np.zeros(es.n)
        self.n_v = es.disturbance_matrix(e0).shape[1]
        self.n_x = es.coupling_matrix(e0, self.coupling_gain).shape[1]
        self.shapes = (es.n, es.n, self.n_v, self.n_x)

    def matrices(self, e) -> tuple:
        es = self.error_system
        A = numerical_jacobian(es.f, e, self.h)
        return A, es.disturbance_matrix(e), es.coupling_matrix(e, self.coupling_gain)

    def stacked(self, e) -> np.ndarray:
        """[A | D | A_-] of (66), n x (n + n_v + n_x)."""
        A, D, Am = self.matrices(e)
        return np.hstack([A, D, Am])

    def split(self, S: np.ndarray) -> tuple:
        n = self.error_system.n
        return S[..., :n], S[..., n:n + self.n_v], S[..., n + self.n_v:]


def dependence_report(fun: Callable[[np.ndarray], np.ndarray], box: SchedulingBox, rng, n_base: int = 8,
                      rtol: float = 1e-6) -> dict:
    """Relative change of fun(embed(p)) when each scheduled coordinate alone moves across its range,
    maximised over random base points: ~0 means the matrices do not depend on it."""
    out = {}
    for k, name in enumerate(box.names):
        worst = 0.0
        for _ in range(n_base):
            p = rng.uniform(box.lower, box.upper)
            q = p.copy()
            q[k] = box.lower[k] if p[k] > 0.5 * (box.lower[k] + box.upper[k]) else box.upper[k]
            a, b = fun(box.embed(p)), fun(box.embed(q))
            worst = max(worst, float(np.linalg.norm(a - b) / max(np.linalg.norm(a), 1e-300)))
        out[name] = {"relative_change": worst, "depends": worst > rtol}
    return out


def estimate_model_error(nominal_es, true_plant, box: SchedulingBox, rng, n_samples: int = 400,
                         safety: float = 1.2, probe: float = 1e-3) -> dict:
    """Bounds of Assumption IV.1 (55) from the nominal-vs-true difference over the region.

    Delta f~(e) = de/dt(true plant) - de/dt(nominal) at u = 0, r = 0 under the nominal control split;
    Delta g~(e) = (d/du of the true error dynamics) - g~_o.  Returns Delta F = delta * S (S selects the
    coordinates Delta f~ depends on; ||Delta f~(e)|| <= ||Delta F e|| on every sample, times `safety`)
    and Delta eps = safety * max ||Delta g~(e)||_2.
    """
    es = nominal_es
    n, m = es.n, es.n_u
    r0 = np.zeros(9)
    samples = [box.embed(rng.uniform(box.lower, box.upper)) for _ in range(n_samples)]
    diffs, eps = [], 0.0
    for e in samples:
        d_true = es.exact_derivative(e, np.zeros(m), r0, plant=true_plant)
        d_nom = es.exact_derivative(e, np.zeros(m), r0)
        diffs.append(d_true - d_nom)
        G = np.column_stack([(es.exact_derivative(e, probe * col, r0, plant=true_plant) - d_true) / probe
                             for col in np.eye(m)])
        eps = max(eps, float(np.linalg.norm(G - es.input_matrix(), 2)))
    diffs = np.array(diffs)
    E = np.array(samples)
    mask = np.zeros(n, bool)               # Delta F acts on the coordinates that vary over the region
    mask[box.indices] = True
    ratios = np.linalg.norm(diffs, axis=1) / np.maximum(np.linalg.norm(E[:, mask], axis=1), 1e-12)
    delta = safety * float(ratios.max())
    dF = np.zeros((n, n))
    dF[np.flatnonzero(mask), np.flatnonzero(mask)] = delta
    return {"delta_F": dF, "delta_eps": safety * eps, "delta": delta, "max_abs_delta_f": float(np.abs(diffs).max()),
            "n_samples": n_samples, "selected": np.flatnonzero(mask).tolist()}


# ---------------------------------------------------------------------------------- constant bounds
# The LMIs (76)/(78) use D_k and A_-k only through D_k D_k^T and A_-k A_-k^T, so a constant matrix
# whose Gram matrix dominates them over the region keeps (76) sufficient (N17).

def coupling_bound(n: int, rows: slice, selector: np.ndarray, state_bound: np.ndarray, gain: float,
                   n_other: int) -> np.ndarray:
    """A_b with A_b A_b^T >= f~_- f~_-^T: f~_- = [0; S f_-], f_- = [gain diag(X)] x n_other, |X| <= bound.

    sum_k S (gain diag X)^2 S^T <= n_other gain^2 S diag(bound^2) S^T; for the leader S8 contains the
    rotation T on the position rows, handled by using max(|x|, |y|) for both position entries."""
    X = np.asarray(state_bound, float)
    A = np.zeros((n, X.size))
    A[rows] = np.sqrt(n_other) * gain * (np.asarray(selector, float) @ np.diag(X))
    return A
