"""Compiled (numba) leader control step: error state (43), PDC feedback (69) with one gain, and
U_0 = tau_inv (48) + tau_fb (49) of the tractor-trailer (13).

`LeaderErrorSystem.control_step` runs `control`; tests/test_error_system.py checks it against the
step composed from the error system's own methods (`error_state`, the PDC law, `torque`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi


@njit(cache=True)
def _wrap(a):
    """To [-pi, pi), as error_system.wrap_angle."""
    return (a + math.pi) % TWO_PI - math.pi


@njit(cache=True)
def control(X, X_r, K, consts, e, u, U):
    """e_0 (43) from X_0 (23) and X_r0 (27); u = K e_0 (69); U_0 = Bbar^{-1} (Mbar Vdot_d + Hbar
    + F V) + Bbar^{-1} Mbar u (48)-(49), with X_0 rebuilt from e_0 as `torque` does and Vdot_d =
    X_r0[7:9]. consts = (m_v0, kappa, m_w0, d, m_t0 l_0, F (2x2), Bbar^{-1} (2x2))."""
    m_v0, kappa, m_w0, d, ml, F, Binv = consts
    for i in range(9):
        e[i] = X_r[i]
    c, s = math.cos(X_r[2]), math.sin(X_r[2])
    dx, dy = X[0] - X_r[0], X[1] - X_r[1]
    e[9] = c * dx + s * dy
    e[10] = -s * dx + c * dy
    e[11] = _wrap(X[2] - X_r[2])
    e[12] = _wrap(X[3] - X_r[3])
    e[13] = X[4] - X_r[4]
    e[14] = X[5] - X_r[5]
    for i in range(2):
        acc = 0.0
        for j in range(15):
            acc += K[i, j] * e[j]
        u[i] = acc
    # the plant state as `torque` rebuilds it from e_0: X_r + T^T e (angles: unwrapped reference + wrapped error)
    f1 = X_r[2] + e[11]
    f0 = X_r[3] + e[12]
    v = X_r[4] + e[13]
    w = X_r[5] + e[14]
    delta = f0 - f1
    sd, cd = math.sin(delta), math.cos(delta)
    m11 = m_v0 + kappa * sd * sd
    dd = w - v * sd / d
    g0 = m11 * X_r[7] + (kappa * sd * cd * v * dd - ml * w * w) + (F[0, 0] * v + F[0, 1] * w) + m11 * u[0]
    g1 = m_w0 * X_r[8] + ml * v * w + (F[1, 0] * v + F[1, 1] * w) + m_w0 * u[1]
    U[0] = Binv[0, 0] * g0 + Binv[0, 1] * g1
    U[1] = Binv[1, 0] * g0 + Binv[1, 1] * g1
    ok = True
    for i in range(2):
        if not math.isfinite(U[i]):
            ok = False
    return ok


def constants(model) -> tuple:
    """The `consts` tuple of a TractorTrailer parameter set."""
    p = model.params
    return (float(model.m_v0), float(model.kappa), float(model.m_w0), float(p.d), float(p.m_t0 * p.l_0),
            np.ascontiguousarray(model.friction_gain, dtype=np.float64),
            np.ascontiguousarray(model.Bbar_inv, dtype=np.float64))


def warm_up() -> None:
    """Compile (or load from numba's cache) the leader's run-time kernels once."""
    from . import reference_kernels
    reference_kernels.warm_up()
    consts = (1.0, 0.1, 1.0, 1.0, 0.1, np.zeros((2, 2)), np.eye(2))
    control(np.zeros(6), np.zeros(9), np.zeros((2, 15)), consts, np.empty(15), np.empty(2), np.empty(2))
