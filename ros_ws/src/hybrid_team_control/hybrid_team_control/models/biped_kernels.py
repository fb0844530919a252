"""Compiled (numba) task kinematics of the biped, (15)-(18): the run-time hot path.

Pinocchio stays the model (dynamics by RNEA/ABA, analytic derivatives for the design); these
kernels recompute only what the controller and the simulator need at every step, without the
Python overhead of one Pinocchio call per frame quantity:

* `task_kinematics`: the ankle points r_l, the foot yaw and J_b (8x8, paper task columns) of (15),
  the LOCAL_WORLD_ALIGNED ankle Jacobian rows (v_x, v_y, v_z, w_z) of the four task joints of
  each leg: column c = [a_c x (r - o_c); a_c,z] with a_c the joint axis and o_c its origin;
* `ankle_acceleration`: the classical ankle acceleration [a_l (3), dw_l,z] = J_b qddot_t +
  dJ_b/dt qdot_t, with da_c/dt = w_(c-1) x a_c and d(r - o_c)/dt = v_r - v_(o_c);
* `solve_task`, `locomotion_map`: J_b^{-1} x (block diagonal, one 4x4 block per leg) and G of (16).

The ankle point is placed by the task joints only (the ankle pitch and roll joints sit at it), so
the chains below have four joints.  tests/test_biped.py checks every output against Pinocchio.

Joint order is the paper's (left = even index, right = odd); a leg's task joints are
q[leg], q[2 + leg], q[4 + leg], q[6 + leg] (hip yaw, hip roll, hip pitch, knee).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

# joint axes of the four task joints of a leg: hip yaw (z), hip roll (x), hip pitch (y), knee (y)
AXES = np.array([2, 0, 1, 1], dtype=np.int64)


def leg_geometry(lengths: dict) -> np.ndarray:
    """(2, 5, 3): per leg the placements of the four task joints (each relative to its parent,
    identity rotations at q = 0, as Biped._build) and the ankle point relative to the knee."""
    g = np.zeros((2, 5, 3))
    for leg, side in enumerate((1.0, -1.0)):
        g[leg, 0] = (0.0, side * lengths["L1"], -lengths["L2"])
        g[leg, 1] = (0.0, 0.0, -lengths["L3"])
        g[leg, 3] = (0.0, 0.0, -lengths["L4"])
        g[leg, 4] = (0.0, 0.0, -lengths["L5"])
    return g


@njit(cache=True)
def _leg_chain(geom_l, q0, q1, q2, q3, O, A, r, R):
    """Joint origins O (4, 3), world axes A (4, 3), ankle point r (3) and ankle rotation R (3, 3)."""
    R[:, :] = 0.0
    R[0, 0] = R[1, 1] = R[2, 2] = 1.0
    px = py = pz = 0.0
    qs = (q0, q1, q2, q3)
    for i in range(4):
        ox, oy, oz = geom_l[i, 0], geom_l[i, 1], geom_l[i, 2]
        px += R[0, 0] * ox + R[0, 1] * oy + R[0, 2] * oz
        py += R[1, 0] * ox + R[1, 1] * oy + R[1, 2] * oz
        pz += R[2, 0] * ox + R[2, 1] * oy + R[2, 2] * oz
        O[i, 0], O[i, 1], O[i, 2] = px, py, pz
        k = AXES[i]
        A[i, 0], A[i, 1], A[i, 2] = R[0, k], R[1, k], R[2, k]
        # R <- R Rot_k(q): columns (i1, i2) = the other two axes in cyclic order
        i1, i2 = (k + 1) % 3, (k + 2) % 3
        c, s = math.cos(qs[i]), math.sin(qs[i])
        for row in range(3):
            a, b = R[row, i1], R[row, i2]
            R[row, i1] = a * c + b * s
            R[row, i2] = -a * s + b * c
    ox, oy, oz = geom_l[4, 0], geom_l[4, 1], geom_l[4, 2]
    r[0] = px + R[0, 0] * ox + R[0, 1] * oy + R[0, 2] * oz
    r[1] = py + R[1, 0] * ox + R[1, 1] * oy + R[1, 2] * oz
    r[2] = pz + R[2, 0] * ox + R[2, 1] * oy + R[2, 2] * oz


@njit(cache=True)
def task_kinematics(q, geom, Jb, ankles, yaw, O, A):
    """Fill J_b (8, 8), ankles [r_L; r_R] (6), foot yaw (2) and the chains O, A (2, 4, 3) at q (12)."""
    r = np.empty(3)
    R = np.empty((3, 3))
    Jb[:, :] = 0.0
    for leg in range(2):
        _leg_chain(geom[leg], q[leg], q[2 + leg], q[4 + leg], q[6 + leg], O[leg], A[leg], r, R)
        ankles[3 * leg] = r[0]
        ankles[3 * leg + 1] = r[1]
        ankles[3 * leg + 2] = r[2]
        yaw[leg] = math.atan2(R[1, 0], R[0, 0])
        for c in range(4):
            col = 2 * c + leg
            a = A[leg, c]
            dx, dy, dz = r[0] - O[leg, c, 0], r[1] - O[leg, c, 1], r[2] - O[leg, c, 2]
            Jb[4 * leg, col] = a[1] * dz - a[2] * dy
            Jb[4 * leg + 1, col] = a[2] * dx - a[0] * dz
            Jb[4 * leg + 2, col] = a[0] * dy - a[1] * dx
            Jb[4 * leg + 3, col] = a[2]


@njit(cache=True)
def ankle_acceleration(O, A, ankles, qd, qdd, out):
    """Classical ankle accelerations out = [a_L (3), dw_Lz, a_R (3), dw_Rz] = J_b qddot_t +
    dJ_b/dt qdot_t at joint rates qd and accelerations qdd (12 each, paper order)."""
    for leg in range(2):
        rx, ry, rz = ankles[3 * leg], ankles[3 * leg + 1], ankles[3 * leg + 2]
        # ankle velocity v_r = sum_c a_c x (r - o_c) qdot_c
        vx = vy = vz = 0.0
        for c in range(4):
            a, w = A[leg, c], qd[2 * c + leg]
            dx, dy, dz = rx - O[leg, c, 0], ry - O[leg, c, 1], rz - O[leg, c, 2]
            vx += (a[1] * dz - a[2] * dy) * w
            vy += (a[2] * dx - a[0] * dz) * w
            vz += (a[0] * dy - a[1] * dx) * w
        ax_ = ay_ = az_ = alpha = 0.0
        wx = wy = wz = 0.0            # angular velocity of the body carrying joint c
        for c in range(4):
            a, w, wd = A[leg, c], qd[2 * c + leg], qdd[2 * c + leg]
            ox, oy, oz = O[leg, c, 0], O[leg, c, 1], O[leg, c, 2]
            # velocity of the joint origin o_c
            vox = voy = voz = 0.0
            for k in range(c):
                b, wk = A[leg, k], qd[2 * k + leg]
                ex, ey, ez = ox - O[leg, k, 0], oy - O[leg, k, 1], oz - O[leg, k, 2]
                vox += (b[1] * ez - b[2] * ey) * wk
                voy += (b[2] * ex - b[0] * ez) * wk
                voz += (b[0] * ey - b[1] * ex) * wk
            adx, ady, adz = wy * a[2] - wz * a[1], wz * a[0] - wx * a[2], wx * a[1] - wy * a[0]
            dx, dy, dz = rx - ox, ry - oy, rz - oz
            ux, uy, uz = vx - vox, vy - voy, vz - voz
            ax_ += w * ((ady * dz - adz * dy) + (a[1] * uz - a[2] * uy)) + wd * (a[1] * dz - a[2] * dy)
            ay_ += w * ((adz * dx - adx * dz) + (a[2] * ux - a[0] * uz)) + wd * (a[2] * dx - a[0] * dz)
            az_ += w * ((adx * dy - ady * dx) + (a[0] * uy - a[1] * ux)) + wd * (a[0] * dy - a[1] * dx)
            alpha += w * adz + wd * a[2]
            wx += a[0] * w
            wy += a[1] * w
            wz += a[2] * w
        out[4 * leg] = ax_
        out[4 * leg + 1] = ay_
        out[4 * leg + 2] = az_
        out[4 * leg + 3] = alpha


@njit(cache=True)
def solve_task(Jb, x, out):
    """out = J_b^{-1} x (8): one 4x4 block per leg; raises if a block is singular (Assumption II.B.1)."""
    for leg in range(2):
        cols = np.array([leg, 2 + leg, 4 + leg, 6 + leg])
        B = np.empty((4, 4))
        y = np.empty(4)
        for i in range(4):
            y[i] = x[4 * leg + i]
            for j in range(4):
                B[i, j] = Jb[4 * leg + i, cols[j]]
        # Gaussian elimination with partial pivoting
        for j in range(4):
            p = j
            for i in range(j + 1, 4):
                if abs(B[i, j]) > abs(B[p, j]):
                    p = i
            if not abs(B[p, j]) > 1e-12:
                raise np.linalg.LinAlgError("J_b is singular: posture outside the operating region (Assumption II.B.1)")
            if p != j:
                for k in range(4):
                    B[j, k], B[p, k] = B[p, k], B[j, k]
                y[j], y[p] = y[p], y[j]
            for i in range(j + 1, 4):
                f = B[i, j] / B[j, j]
                for k in range(j, 4):
                    B[i, k] -= f * B[j, k]
                y[i] -= f * y[j]
        for j in range(3, -1, -1):
            s = y[j]
            for k in range(j + 1, 4):
                s -= B[j, k] * y[k]
            y[j] = s / B[j, j]
        for j in range(4):
            out[cols[j]] = y[j]


@njit(cache=True)
def stance_weights(ankles, eps):
    """(w_L, w_R, dw_L/d(z_R - z_L)): the lower ankle is the stance foot, smooth switch of width eps."""
    wl = 0.5 * (1.0 + math.tanh(0.5 * (ankles[5] - ankles[2]) / eps))
    return wl, 1.0 - wl, wl * (1.0 - wl) / eps


@njit(cache=True)
def locomotion_map(phi, ankles, eps, G):
    """G(phi_R, q) of (16)/(20), 3x8: dX_R = G V_leg."""
    c, s = math.cos(phi), math.sin(phi)
    wl, wr, _ = stance_weights(ankles, eps)
    G[:, :] = 0.0
    for leg in range(2):
        w = wl if leg == 0 else wr
        x, y = ankles[3 * leg], ankles[3 * leg + 1]
        j = 4 * leg
        G[0, j], G[0, j + 1], G[0, j + 3] = -w * c, w * s, w * (-c * y - s * x)
        G[1, j], G[1, j + 1], G[1, j + 3] = -w * s, -w * c, w * (-s * y + c * x)
        G[2, j + 3] = -w


@njit(cache=True)
def flow_kinematics(q, Vh, geom, eps, phi, qdot, body_velocity, O, A, ankles):
    """qdot = J_E V_h (17) and dX_R/dt = G V_leg (16) at (q, phi_R, V_h); O, A, ankles filled."""
    Jb = np.empty((8, 8))
    yaw = np.empty(2)
    task_kinematics(q, geom, Jb, ankles, yaw, O, A)
    solve_task(Jb, Vh, qdot)
    for i in range(8, 12):
        qdot[i] = Vh[i]
    G = np.empty((3, 8))
    locomotion_map(phi, ankles, eps, G)
    for i in range(3):
        s = 0.0
        for j in range(8):
            s += G[i, j] * Vh[j]
        body_velocity[i] = s


@njit(cache=True)
def computed_torque_kinematics(q, Vh, a_d, geom, qdot, qdd):
    """Joint rates and accelerations of the computed torque (22): qdot = J_E V_h (17),
    qddot = J_E (dV_hd - dJ_E V_h) (18) for the hybrid acceleration a_d (12)."""
    Jb, ank, yaw = np.empty((8, 8)), np.empty(6), np.empty(2)
    O, A = np.empty((2, 4, 3)), np.empty((2, 4, 3))
    task_kinematics(q, geom, Jb, ank, yaw, O, A)
    solve_task(Jb, Vh, qdot)
    for i in range(8, 12):
        qdot[i] = Vh[i]
        qdd[i] = a_d[i]
    bias = np.empty(8)
    ankle_acceleration(O, A, ank, qdot, np.zeros(12), bias)
    for i in range(8):
        bias[i] = a_d[i] - bias[i]
    solve_task(Jb, bias, qdd)


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel once."""
    geom = leg_geometry({"L1": 0.1, "L2": 0.1, "L3": 0.1, "L4": 0.2, "L5": 0.2})
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.3, -0.3, 0.6, 0.6, -0.3, -0.3, 0.0, 0.0])
    O, A, ank = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6)
    flow_kinematics(q, np.zeros(12), geom, 0.005, 0.0, np.empty(12), np.empty(3), O, A, ank)
    ankle_acceleration(O, A, ank, np.zeros(12), np.zeros(12), np.empty(8))
    computed_torque_kinematics(q, np.zeros(12), np.zeros(12), geom, np.empty(12), np.empty(12))
