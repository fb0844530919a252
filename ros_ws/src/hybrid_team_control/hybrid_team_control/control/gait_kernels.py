"""Compiled (numba) gait: the desired hybrid velocity V_hd and dV_hd/dt of design/gait.py.

The plan, its formulas and the reasons for them are in design/gait.py's docstring (and
design/NOTES.md N22); this module is their one implementation, compiled, so that a follower's
control step costs tens of microseconds.  `Gait` packs its parameters into `gp` (order: GP_*).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import kernel_cache
from ..models import biped_kernels
from ..models.biped_kernels import flow_kinematics, locomotion_map, solve_task, task_kinematics

kernel_cache.drop_stale(__file__, biped_kernels.__file__)

# layout of the packed gait parameters gp
GP_FIELDS = ("step_period", "swing_height", "max_step_length", "max_turn_step", "double_support",
             "lift_fraction", "swing_gain", "height_gain", "redundant_gain", "feedback_ramp", "fd_step",
             "position_gain")
(T_S, H, MAX_STEP, MAX_TURN, D_SUP, LIFT, K_SW, K_Z, K_RED, RAMP, FD, K_POS) = range(len(GP_FIELDS))
# swing plan vector: position (3), velocity (3), sweep u (2), yaw, yaw rate, feedback window W
PLAN_SIZE = 11


@njit(cache=True)
def smoothstep(x):
    """Quintic smoothstep on [0, 1] (clamped) and its derivative."""
    if x <= 0.0:
        return 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0
    return x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2


@njit(cache=True)
def _window(p, ramp):
    """Smooth window 0 -> 1 -> 0 on [0, 1] (ramps of width `ramp`) and its derivative in p."""
    a, da = smoothstep(p / ramp)
    b, db = smoothstep((1.0 - p) / ramp)
    return a * b, (da * b - a * db) / ramp


@njit(cache=True)
def _lift(prog):
    """Plateau lift profile Z(p): rise on [0, 0.3], hold, fall on [0.7, 1]; dZ/dp."""
    up, dup = smoothstep(prog / 0.3)
    down, ddown = smoothstep((1.0 - prog) / 0.3)
    return up * down, (dup * down - up * ddown) / 0.3


@njit(cache=True)
def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def branch(t, gp):
    """(half cycle k, swinging) at t: the piece of the plan that is active."""
    s = t / gp[T_S]
    k = math.floor(s)
    return k, s - k >= gp[D_SUP]


@njit(cache=True)
def phase(t, k, swinging, gp):
    """(swing leg or -1, swing progress p) within the half cycle k and sub-phase `swinging`."""
    if not swinging:
        return -1, 0.0
    sigma = t / gp[T_S] - k
    return int(k % 2), (sigma - gp[D_SUP]) / (1.0 - gp[D_SUP])


@njit(cache=True)
def steps(phi, xd, gp, perp0, u, delta):
    """Body-frame command (v_x, v_y, w), per leg the sweep velocity u (2, 2) and half step delta
    (2, 2) (clipped to max_step_length / 2), and the half turn Delta_psi."""
    c, s = math.cos(phi), math.sin(phi)
    vx, vy, w = c * xd[0] + s * xd[1], -s * xd[0] + c * xd[1], xd[2]
    half_stance = 0.5 * (1.0 + gp[D_SUP]) * gp[T_S]
    half_max = 0.5 * gp[MAX_STEP]
    for leg in range(2):
        ux, uy = vx + w * perp0[leg, 0], vy + w * perp0[leg, 1]
        dx, dy = half_stance * ux, half_stance * uy
        n = math.hypot(dx, dy)
        if n > half_max:
            dx, dy = dx * half_max / n, dy * half_max / n
        u[leg, 0], u[leg, 1] = ux, uy
        delta[leg, 0], delta[leg, 1] = dx, dy
    half_turn = 0.5 * gp[MAX_TURN]
    dpsi = min(max(half_stance * w, -half_turn), half_turn)
    return vx, vy, w, dpsi


@njit(cache=True)
def swing(leg, prog, w, u, delta, dpsi, gp, r0, psi0, plan):
    """Planned body-frame pose of the swing ankle (see gait.py) into plan (PLAN_SIZE)."""
    ux, uy, dx, dy = u[leg, 0], u[leg, 1], delta[leg, 0], delta[leg, 1]
    T_sw = (1.0 - gp[D_SUP]) * gp[T_S]
    tau = prog * T_sw
    a = gp[LIFT]
    S, dS = smoothstep((prog - a) / (1.0 - 2.0 * a))
    dS_dt = dS / ((1.0 - 2.0 * a) * T_sw)
    sx, sy = 2.0 * dx + ux * T_sw, 2.0 * dy + uy * T_sw
    Z, dZ = _lift(prog)
    plan[0] = r0[leg, 0] - dx - ux * tau + sx * S
    plan[1] = r0[leg, 1] - dy - uy * tau + sy * S
    plan[2] = r0[leg, 2] + gp[H] * Z
    plan[3] = -ux + sx * dS_dt
    plan[4] = -uy + sy * dS_dt
    plan[5] = gp[H] * dZ / T_sw
    plan[6], plan[7] = ux, uy
    span_psi = 2.0 * dpsi + w * T_sw
    plan[8] = psi0[leg] - dpsi - w * tau + span_psi * S
    plan[9] = -w + span_psi * dS_dt
    plan[10] = _window(prog, gp[RAMP])[0]


@njit(cache=True)
def swing_plan(t, phi, xd, C, plan):
    """The swing plan at t (own branch) into plan; returns the swing leg, -1 in double support."""
    gp, r0, psi0, perp0 = C[0], C[3], C[4], C[5]
    k, swinging = branch(t, gp)
    leg, prog = phase(t, k, swinging, gp)
    if leg < 0:
        return -1
    u, delta = np.empty((2, 2)), np.empty((2, 2))
    _, _, w, dpsi = steps(phi, xd, gp, perp0, u, delta)
    swing(leg, prog, w, u, delta, dpsi, gp, r0, psi0, plan)
    return leg


@njit(cache=True)
def _solve3(M, b):
    """x = M^{-1} b for a 3x3 M by cofactors (M = G G^T is well conditioned: det > 0 for w_L + w_R = 1)."""
    c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
    inv = np.empty((3, 3))
    inv[0, 0], inv[1, 0], inv[2, 0] = c00 / det, c01 / det, c02 / det
    inv[0, 1] = (M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]) / det
    inv[1, 1] = (M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]) / det
    inv[2, 1] = (M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]) / det
    inv[0, 2] = (M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]) / det
    inv[1, 2] = (M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]) / det
    inv[2, 2] = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) / det
    x = np.empty(3)
    for i in range(3):
        x[i] = inv[i, 0] * b[0] + inv[i, 1] * b[1] + inv[i, 2] * b[2]
    return x


@njit(cache=True)
def hybrid_velocity(t, q, phi, xd, k, swinging, C, out):
    """V_hd(t, q, phi_R, xdot_d) (12) within the plan piece (k, swinging), into out (12); C: the
    gait's constants (Gait.constants)."""
    gp, geom, eps, r0, psi0, perp0, q_star, s5_red, red_from_task, red_p = C
    Jb, ank, yaw = np.empty((8, 8)), np.empty(6), np.empty(2)
    O, A = np.empty((2, 4, 3)), np.empty((2, 4, 3))
    task_kinematics(q, geom, Jb, ank, yaw, O, A)
    G = np.empty((3, 8))
    locomotion_map(phi, ank, eps, G)
    u, delta = np.empty((2, 2)), np.empty((2, 2))
    vx, vy, w, dpsi = steps(phi, xd, gp, perp0, u, delta)
    sw, prog = phase(t, k, swinging, gp)
    plan = np.empty(PLAN_SIZE)
    V = np.empty(8)
    for leg in range(2):
        rx, ry, rz = ank[3 * leg], ank[3 * leg + 1], ank[3 * leg + 2]
        # rigid stance sweep at the actual ankle: the foot stays put in the world (16)
        sweep_x, sweep_y = -(vx - w * ry), -(vy + w * rx)
        j = 4 * leg
        if leg == sw:
            swing(leg, prog, w, u, delta, dpsi, gp, r0, psi0, plan)
            kf = gp[K_SW] * plan[10]
            V[j] = sweep_x + plan[3] + plan[6] + kf * (plan[0] - rx)
            V[j + 1] = sweep_y + plan[4] + plan[7] + kf * (plan[1] - ry)
            V[j + 2] = plan[5] + gp[K_Z] * (plan[2] - rz)
            V[j + 3] = plan[9] + kf * wrap(plan[8] - yaw[leg])
        else:
            V[j] = sweep_x
            V[j + 1] = sweep_y
            V[j + 2] = gp[K_Z] * (r0[leg, 2] - rz)
            V[j + 3] = -w
    # through the null space of G: V_leg = V + G^T (G G^T)^{-1} (xdot_d - G V), G V_leg = xdot_d (16)
    # G G^T (3x3, symmetric positive definite) solved by Cramer's rule
    M = np.zeros((3, 3))
    res = np.empty(3)
    for i in range(3):
        s = xd[i]
        for jj in range(8):
            s -= G[i, jj] * V[jj]
        res[i] = s
        for j in range(3):
            acc = 0.0
            for jj in range(8):
                acc += G[i, jj] * G[j, jj]
            M[i, j] = acc
    lam = _solve3(M, res)
    for jj in range(8):
        out[jj] = V[jj] + G[0, jj] * lam[0] + G[1, jj] * lam[1] + G[2, jj] * lam[2]
    qt_dot = np.empty(8)
    solve_task(Jb, out, qt_dot)
    # redundant joints: soles parallel to the torso, qtilde_red = S5[8:] (q - q*) -> 0 at rate k_red
    q_red = np.empty(4)
    for i in range(4):
        s = 0.0
        for jj in range(12):
            s += s5_red[i, jj] * (q[jj] - q_star[jj])
        q_red[i] = s
    for i in range(4):
        s = 0.0
        for jj in range(8):
            s += red_from_task[i, jj] * qt_dot[jj]
        for jj in range(4):
            s -= gp[K_RED] * red_p[i, jj] * q_red[jj]
        out[8 + i] = s


@njit(cache=True)
def desired_hybrid_velocity(t, q, pose, Vh, X_r, C, Vhd, dVhd):
    """(V_hd, dV_hd/dt) at (t, q, X_R = pose, V_h, X_r). The gait walks the body at the commanded
    velocity xdot_c = xdot_d - k_x (X_R - X_d) (heading error wrapped; k_x = position_gain, N29);
    dV_hd/dt is the central difference along the current motion (1, qdot = J_E V_h, phidot_R =
    (G V_leg)_3, xddot_c = xddot_d - k_x (G V_leg - xdot_d), xddot_d = X_r[6:9]) within the active
    plan piece."""
    gp, geom, eps = C[0], C[1], C[2]
    phi = pose[2]
    qdot, vb = np.empty(12), np.empty(3)
    O, A, ank = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6)
    flow_kinematics(q, Vh, geom, eps, phi, qdot, vb, O, A, ank)          # vb = dX_R/dt = G V_leg (16)
    phidot = vb[2]
    k, swinging = branch(t, gp)
    h = gp[FD]
    kx = gp[K_POS]
    xd, xdd = np.empty(3), np.empty(3)
    for i in range(3):
        err = pose[i] - X_r[i] if i < 2 else wrap(pose[2] - X_r[2])
        xd[i] = X_r[3 + i] - kx * err
        xdd[i] = X_r[6 + i] - kx * (vb[i] - X_r[3 + i])
    hybrid_velocity(t, q, phi, xd, k, swinging, C, Vhd)
    Vp, Vm = np.empty(12), np.empty(12)
    hybrid_velocity(t + h, q + h * qdot, phi + h * phidot, xd + h * xdd, k, swinging, C, Vp)
    hybrid_velocity(t - h, q - h * qdot, phi - h * phidot, xd - h * xdd, k, swinging, C, Vm)
    for i in range(12):
        dVhd[i] = (Vp[i] - Vm[i]) / (2.0 * h)
