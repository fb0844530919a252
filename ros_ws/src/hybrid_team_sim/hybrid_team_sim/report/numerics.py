"""Numerics of the metrics on recorded (t, x) samples (conventions in metrics.py): per-sample norms,
linear interpolation, trapezoidal integrals over windows cut by interpolation, the energy and
quadratic-form integrals of the index (53), the Lyapunov value V = e'W^{-1}e of (71)."""
from __future__ import annotations

from typing import Iterable

import numpy as np


def _t(t) -> np.ndarray:
    return np.asarray(t, dtype=float).ravel()


def _sqnorm(x) -> np.ndarray:
    """Per-sample squared Euclidean norm of a scalar (N,) or vector (N, k) signal."""
    x = np.asarray(x, dtype=float)
    return x * x if x.ndim == 1 else np.einsum("ni,ni->n", x, x)


def _norm(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.abs(x) if x.ndim == 1 else np.sqrt(np.einsum("ni,ni->n", x, x))


def _interp(tq, t, y):
    """Linear interpolation of y (N,) or (N, k) at tq (clamped at the ends)."""
    y = np.asarray(y, dtype=float)
    tq = np.asarray(tq, dtype=float)
    if y.ndim == 1:
        return np.interp(tq, t, y)
    return np.stack([np.interp(tq, t, y[:, k]) for k in range(y.shape[1])], axis=-1)


def trapezoid(t, y) -> float:
    """Trapezoidal-rule integral of y over the sample times t (nonuniform allowed); 0 for < 2 samples."""
    t = _t(t)
    y = np.asarray(y, dtype=float)
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def clip_series(t, y, t0=None, t1=None):
    """The samples of y inside [t0, t1] (clipped to the run), with linearly interpolated end points
    at t0 and t1, so that a windowed trapezoidal integral is exact for piecewise-linear y."""
    t = _t(t)
    y = np.asarray(y, dtype=float)
    if t.size == 0:
        return t, y
    lo = t[0] if t0 is None else max(float(t0), t[0])
    hi = t[-1] if t1 is None else min(float(t1), t[-1])
    if hi < lo:
        return t[:0], y[:0]
    if t.size == 1 or hi == lo:
        return np.array([lo]), np.asarray(_interp([lo], t, y))
    inside = (t > lo) & (t < hi)
    tt = np.concatenate([[lo], t[inside], [hi]])
    ends = _interp([lo, hi], t, y)
    yy = np.concatenate([ends[:1], y[inside], ends[1:]], axis=0)
    return tt, yy


def integral(t, y, t0=None, t1=None) -> float:
    """∫_{t0}^{t1} y dt, trapezoidal on the recorded samples, window cut by interpolation."""
    tt, yy = clip_series(t, y, t0, t1)
    return trapezoid(tt, yy)


def energy(t, x, t0=None, t1=None) -> float:
    """∫ x(t)ᵀ x(t) dt over [t0, t1] (the energy terms ∫ṽᵀṽ, ∫X̃₋ⱼᵀX̃₋ⱼ of (53), ∫‖U‖²)."""
    return integral(t, _sqnorm(x), t0, t1)


def quadratic_integral(t, x, M, t0=None, t1=None) -> float:
    """∫ x(t)ᵀ M x(t) dt over [t0, t1] (the terms ∫ẽᵀQ̃ẽ and ∫uᵀRu of the numerator of (53))."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    M = np.asarray(M, dtype=float)
    if x.shape[0] == 0:
        return 0.0
    return integral(t, np.einsum("ni,ij,nj->n", x, M, x), t0, t1)


def lyapunov_value(e0, W) -> float:
    """V(ẽ(0)) = ẽ(0)ᵀ P ẽ(0) with P = W⁻¹ (the quadratic Lyapunov function (71); W of the LMIs (76))."""
    e0 = np.asarray(e0, dtype=float).ravel()
    W = np.asarray(W, dtype=float)
    W = 0.5 * (W + W.T)
    return float(e0 @ np.linalg.solve(W, e0))


def kept_intervals(t0: float, t1: float, exclude: Iterable = ()) -> list:
    """[t0, t1] minus the union of the `exclude` windows, as a list of (a, b) intervals."""
    pieces = [(float(t0), float(t1))] if t1 >= t0 else []
    for w in exclude or ():
        a, b = float(w[0]), float(w[1])
        nxt = []
        for lo, hi in pieces:
            if b <= lo or a >= hi:
                nxt.append((lo, hi))
                continue
            if a > lo:
                nxt.append((lo, a))
            if b < hi:
                nxt.append((b, hi))
        pieces = nxt
    return pieces


def _in_windows(t, windows) -> np.ndarray:
    mask = np.zeros(t.shape, dtype=bool)
    for w in windows or ():
        mask |= (t >= float(w[0])) & (t <= float(w[1]))
    return mask

