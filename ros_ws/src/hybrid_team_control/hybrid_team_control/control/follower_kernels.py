"""Compiled (numba) follower control step: error state (44), gait feed-forward (50)-(51), PDC
feedback (69) with one gain, and the joint rates/accelerations of the computed torque (22).

`FollowerErrorSystem.error_state` is `error_state` below (one implementation);
`FollowerErrorSystem.control_step` runs `control` and then Pinocchio's RNEA.  tests/test_gait.py
checks `control` against the step composed from the error system's own methods.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import kernel_cache
from ..models import biped_kernels
from . import gait_kernels
from ..models.biped_kernels import computed_torque_kinematics
from .gait_kernels import desired_hybrid_velocity, wrap

kernel_cache.drop_stale(__file__, biped_kernels.__file__, gait_kernels.__file__)


@njit(cache=True)
def error_state(X, X_r, s5, q_star, e):
    """e_j of (44): [X_r; S5 (q - q*); T_R(X_r) (X_R - X_r[:3]) (heading wrapped); V_h] into e (36)."""
    for i in range(9):
        e[i] = X_r[i]
    for i in range(12):
        s = 0.0
        for j in range(12):
            s += s5[i, j] * (X[j] - q_star[j])
        e[9 + i] = s
    dx, dy = X[12] - X_r[0], X[13] - X_r[1]
    c, s = math.cos(X_r[2]), math.sin(X_r[2])
    e[21] = c * dx + s * dy
    e[22] = -s * dx + c * dy
    e[23] = wrap(X[14] - X_r[2])
    for i in range(12):
        e[24 + i] = X[15 + i]


@njit(cache=True)
def control(t, X, X_r, C, s5, K, e, fb, u, qdot, qdd):
    """One follower step with the single PDC gain K (12 x 36): e (44); V_hd, dV_hd/dt from the gait
    C at the body pose X_R = X[12:15] (N22, N29); fb = e with V_h - V_hd (N22); u = K fb (69); qdot, qddot of ID_R(dV_hd + u) (22)."""
    geom, q_star = C[1], C[6]
    error_state(X, X_r, s5, q_star, e)
    Vhd, dVhd = np.empty(12), np.empty(12)
    q, Vh = X[0:12], X[15:27]
    desired_hybrid_velocity(t, q, X[12:15], Vh, X_r, C, Vhd, dVhd)
    for i in range(36):
        fb[i] = e[i]
    for i in range(12):
        fb[24 + i] -= Vhd[i]
    a = np.empty(12)
    for i in range(12):
        s = 0.0
        for j in range(36):
            s += K[i, j] * fb[j]
        u[i] = s
        a[i] = dVhd[i] + s
    computed_torque_kinematics(q, Vh, a, geom, qdot, qdd)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the follower's run-time kernels, so that the
    first control step of a node is not a compilation. The launcher calls it before starting nodes."""
    from ..models.biped import Biped
    from .error_system import FollowerErrorSystem
    from .gait import Gait
    from . import reference_kernels
    biped_kernels.warm_up()                  # kinematics, dynamics, the simulator's RK4 step
    reference_kernels.warm_up()              # r (29)/(30) and X_r (27)/(28) of every step
    model = Biped()
    es = FollowerErrorSystem(model, gait=Gait(model))
    X = np.r_[es.q_star, np.zeros(15)]
    es.control_step(X, np.zeros(9), 0.0, np.zeros((12, 36)))
    model.dynamics(X, np.zeros(12))
