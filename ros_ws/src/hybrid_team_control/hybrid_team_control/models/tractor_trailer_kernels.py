"""Compiled (numba) flow of the tractor-trailer (leader), dX_0/dt = f_0(X_0) + g_0(X_0) U of (25)
with the closed-form reduced model (11), and the plant simulator's RK4 step over it.

`flow` evaluates `TractorTrailer._f` + `g` U (delta = phi0 - phi1, Mbar diagonal, Hbar and the
wheel friction F V on V, Bbar constant) with the same operations; `rk4_step` is the simulator's
classical RK4 with torque and exogenous term held, one call per control period (N23).
tests/test_tractor_trailer_kernels.py checks both against the model's Python methods (1e-12:
numpy evaluates g U with fused multiply-adds, so the last bit may differ).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def flow(x, U, consts, out):
    """dX_0/dt of (25) at X_0 = x (23) with wheel torques U: [J_t V_t (6); -Mbar^{-1} (Hbar + F V)
    + Mbar^{-1} Bbar U (11)], delta = phi0 - phi1. consts from `constants`."""
    m_v0, kappa, m_w0, d, ml, F, B = consts
    f1, f0, v, w = x[2], x[3], x[4], x[5]
    delta = f0 - f1
    s, c = math.sin(delta), math.cos(delta)
    m11 = m_v0 + kappa * s * s
    dd = w - v * s / d
    out[0] = math.cos(f1) * c * v
    out[1] = math.sin(f1) * c * v
    out[2] = s * v / d
    out[3] = w
    out[4] = (-((kappa * s * c * v * dd - ml * w * w) + (F[0, 0] * v + F[0, 1] * w)) / m11
              + (B[0, 0] / m11 * U[0] + B[0, 1] / m11 * U[1]))
    out[5] = (-(ml * v * w + (F[1, 0] * v + F[1, 1] * w)) / m_w0
              + (B[1, 0] / m_w0 * U[0] + B[1, 1] / m_w0 * U[1]))


@njit(cache=True)
def _all_finite(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def _rk4_stage(x, k_prev, c, xs, U, w, consts, k):
    """k = flow(x + c k_prev) + w (c = 0: at x itself); False if the stage state is non-finite."""
    for i in range(6):
        xs[i] = x[i] + c * k_prev[i] if c != 0.0 else x[i]
    if not _all_finite(xs):
        return False
    flow(xs, U, consts, k)
    for i in range(6):
        k[i] += w[i]
    return True


@njit(cache=True)
def rk4_step(X, U, w, h, n, consts, out):
    """n classical RK4 steps of size h of dX_0/dt = f_0 + g_0 U + w (25), torque U and exogenous
    term w held (zero-order hold, hybrid_team_sim.plant), from X into out.  Returns False (out
    undefined) as soon as a stage state or the result is non-finite."""
    x = X.copy()
    xs = np.empty(6)
    k1, k2, k3, k4 = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(n):
        if not (_rk4_stage(x, x, 0.0, xs, U, w, consts, k1)
                and _rk4_stage(x, k1, hh, xs, U, w, consts, k2)
                and _rk4_stage(x, k2, hh, xs, U, w, consts, k3)
                and _rk4_stage(x, k3, h, xs, U, w, consts, k4)):
            return False
        for i in range(6):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if not _all_finite(x):
        return False
    for i in range(6):
        out[i] = x[i]
    return True


def constants(model) -> tuple:
    """The `consts` tuple of a TractorTrailer parameter set: (m_v0, kappa, m_w0, d, m_t0 l_0,
    friction gain F (2x2, on V), Bbar (2x2))."""
    p = model.params
    return (float(model.m_v0), float(model.kappa), float(model.m_w0), float(p.d), float(p.m_t0 * p.l_0),
            np.ascontiguousarray(model.friction_gain, dtype=np.float64),
            np.ascontiguousarray(model.Bbar, dtype=np.float64))


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels once."""
    consts = (1.0, 0.1, 1.0, 1.0, 0.1, np.zeros((2, 2)), np.eye(2))
    flow(np.zeros(6), np.zeros(2), consts, np.empty(6))
    rk4_step(np.zeros(6), np.zeros(2), np.zeros(6), 0.01, 1, consts, np.empty(6))
