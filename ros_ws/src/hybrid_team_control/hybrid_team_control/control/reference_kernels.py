"""Compiled (numba) reference side of one control step: the agent's reference input r_{j,i}
(29)/(30) from the broadcast r_{0,1} and its offset, and the reference model state X_r of
(27)/(28) advanced by its exact zero-order-hold step (or reset to its steady state, Remark 1).

`AgentController.step` runs `reference_step`; tests/test_reference_kernels.py checks it against
`trailer_planar_from_leader`, `ReferenceModel.step` and `ReferenceModel.steady_state`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def trailer_planar(r0, d, out):
    """`reference.trailer_planar_from_leader` of one sample: the trailer point P1's follower-layout
    motion from a leader-layout r_0 (27), hitch length d."""
    x1, y1, f1, f0, v, w0, w1, a = r0[0], r0[1], r0[2], r0[3], r0[4], r0[5], r0[6], r0[7]
    c, s, ddl = math.cos(f0 - f1), math.sin(f0 - f1), w0 - w1
    ex, ey = math.cos(f1), math.sin(f1)
    at, an = a * c - v * s * ddl, v * c * w1
    out[0], out[1], out[2] = x1, y1, f1
    out[3], out[4], out[5] = v * c * ex, v * c * ey, w1
    out[6], out[7] = at * ex - an * ey, at * ey + an * ex
    out[8] = (a * s + v * c * ddl) / d


@njit(cache=True)
def reference_step(r01, offset, follower, d, restart, Ad, Bd, S, X_r_prev, r_prev, X_r, r):
    """r = r01 + offset (leader, (29)) or trailer_planar(r01) + offset (follower, (30));
    X_r = S r (restart: the steady state -A_r^{-1} B_r r) or Ad X_r_prev + Bd r_prev (the ZOH
    step over [t_prev, t] with the previous input held). Writes r and X_r (9 each)."""
    n = r.shape[0]
    if follower:
        trailer_planar(r01, d, r)
        for i in range(n):
            r[i] += offset[i]
    else:
        for i in range(n):
            r[i] = r01[i] + offset[i]
    for i in range(n):
        acc = 0.0
        if restart:
            for j in range(n):
                acc += S[i, j] * r[j]
        else:
            for j in range(n):
                acc += Ad[i, j] * X_r_prev[j]
            for j in range(n):
                acc += Bd[i, j] * r_prev[j]
        X_r[i] = acc


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels once."""
    z, M = np.zeros(9), np.eye(9)
    for follower in (False, True):
        for restart in (False, True):
            reference_step(z, z, follower, 1.0, restart, M, M, M, z, z, np.empty(9), np.empty(9))
