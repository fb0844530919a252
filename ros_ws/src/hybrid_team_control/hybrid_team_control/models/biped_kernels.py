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

Joint-space dynamics (14) of the plant simulator's hot path (Pinocchio's RNEA/CRBA/ABA remain the
reference, `Biped.forward_dynamics`): the base is fixed, so M_R is block diagonal and each leg is
a 6-joint serial chain, joint c of leg l = paper index 2 c + l.  Everything is expressed in the
base frame at its origin (Plücker coordinates, motion = [v; w], force = [f; n]), where the
composite inertias of the CRBA are plain sums and no frame transforms are needed:

* `leg_dynamics` (`joint_space_dynamics`: both legs, paper order): bias h = RNEA(q, qdot, 0) with
  gravity (base acceleration -g) and M by the CRBA; CRBA rather than RNEA columns with unit
  accelerations: one backward pass (21 products S_i . F_j) instead of six full RNEA passes, and M
  is exactly symmetric;
* `forward_dynamics`: qddot = M^{-1}(tau - h) by a 6x6 Cholesky solve per leg;
* `agent_flow`, `rk4_step`: dX_j/dt of (26) at held torque, and the simulator's classical RK4
  step with torque and exogenous term held (hybrid_team_sim.plant), in one call.

The model constants come from the Pinocchio model (`dynamics_constants`), so they cannot drift.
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
    _task_kinematics(q, geom, Jb, ankles, yaw, O, A, np.empty(3), np.empty((3, 3)))


@njit(cache=True)
def _task_kinematics(q, geom, Jb, ankles, yaw, O, A, r, R):
    """task_kinematics with scratch r (3), R (3, 3)."""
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
    _solve_task(Jb, x, out, np.empty((4, 4)), np.empty(4))


@njit(cache=True)
def _solve_task(Jb, x, out, B, y):
    """solve_task with scratch B (4, 4), y (4); the task columns of leg l are 2 j + l."""
    for leg in range(2):
        for i in range(4):
            y[i] = x[4 * leg + i]
            for j in range(4):
                B[i, j] = Jb[4 * leg + i, 2 * j + leg]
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
            out[2 * j + leg] = y[j]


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
def _kin_work():
    """Scratch of _flow_kinematics: (J_b, yaw, G, r, R, B, y).  Scratch is allocated once per
    top-level call and passed down (an allocation or a reshaped view costs ~40-60 ns each)."""
    return (np.empty((8, 8)), np.empty(2), np.empty((3, 8)), np.empty(3), np.empty((3, 3)),
            np.empty((4, 4)), np.empty(4))


@njit(cache=True)
def flow_kinematics(q, Vh, geom, eps, phi, qdot, body_velocity, O, A, ankles):
    """qdot = J_E V_h (17) and dX_R/dt = G V_leg (16) at (q, phi_R, V_h); O, A, ankles filled."""
    _flow_kinematics(q, Vh, geom, eps, phi, qdot, body_velocity, O, A, ankles, _kin_work())


@njit(cache=True)
def _flow_kinematics(q, Vh, geom, eps, phi, qdot, body_velocity, O, A, ankles, work):
    """flow_kinematics with the scratch of _kin_work."""
    Jb, yaw, G, r, R, B, y = work
    _task_kinematics(q, geom, Jb, ankles, yaw, O, A, r, R)
    _solve_task(Jb, Vh, qdot, B, y)
    for i in range(8, 12):
        qdot[i] = Vh[i]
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


# ---------------------------------------------------------------------------- joint-space dynamics (14)
_AXIS_OF_JOINT = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def dynamics_constants(model) -> tuple:
    """(axis (2, 6) int64, offset (2, 6, 3), mass (2, 6), lever (2, 6, 3), inertia (2, 6, 3, 3),
    gravity (3)) from the biped's Pinocchio model: per leg and chain position c the joint axis
    (0, 1, 2 = x, y, z), the joint placement in the parent joint frame (`model.jointPlacements`)
    and link c's mass, COM lever and rotational inertia at the COM in its joint frame
    (`model.inertias`), and `model.gravity`.  ValueError if the model is not what the kernels
    assume: two 6-joint revolute chains on the fixed base, placements pure translations."""
    if model.njoints != 13 or model.nq != 12 or model.nv != 12:
        raise ValueError(f"biped model: expected 12 revolute joints, got njoints={model.njoints}, nv={model.nv}")
    if np.any(np.asarray(model.gravity.angular) != 0.0):
        raise ValueError("biped model: gravity must be a pure linear acceleration")
    axis = np.empty((2, 6), dtype=np.int64)
    offset, lever = np.empty((2, 6, 3)), np.empty((2, 6, 3))
    mass, inertia = np.empty((2, 6)), np.empty((2, 6, 3, 3))
    for leg in range(2):
        for c in range(6):
            j = 1 + 6 * leg + c
            kind = model.joints[j].shortname()
            placement = model.jointPlacements[j]
            if (kind not in _AXIS_OF_JOINT or model.parents[j] != (0 if c == 0 else j - 1)
                    or model.idx_vs[j] != j - 1 or np.any(placement.rotation != np.eye(3))):
                raise ValueError(f"biped model: joint {model.names[j]} is not a revolute joint of a serial leg "
                                 "chain with a pure-translation placement")
            axis[leg, c] = _AXIS_OF_JOINT[kind]
            offset[leg, c] = placement.translation
            Y = model.inertias[j]
            mass[leg, c] = Y.mass
            lever[leg, c] = Y.lever
            inertia[leg, c] = Y.inertia
    return axis, offset, mass, lever, inertia, np.array(model.gravity.linear, dtype=np.float64)


@njit(cache=True)
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True)
def _inertia_times(m, sx, sy, sz, Jc, lx, ly, lz, ax, ay, az):
    """Spatial inertia (mass m, first moment s = m c, rotational inertia Jc about the base origin)
    times the motion (linear l, angular a): [m l - s x a; Jc a + s x l]."""
    u = _cross(sx, sy, sz, ax, ay, az)
    w = _cross(sx, sy, sz, lx, ly, lz)
    return (m * lx - u[0], m * ly - u[1], m * lz - u[2],
            Jc[0, 0] * ax + Jc[0, 1] * ay + Jc[0, 2] * az + w[0],
            Jc[1, 0] * ax + Jc[1, 1] * ay + Jc[1, 2] * az + w[1],
            Jc[2, 0] * ax + Jc[2, 1] * ay + Jc[2, 2] * az + w[2])


@njit(cache=True)
def _leg_bodies(q, leg, dyn, S, s, J, R):
    """Per joint c of `leg` in base coordinates at q: motion subspace S[c] = [o_c x a_c; a_c]
    (joint origin o_c, axis a_c), and link c's first moment s[c] = m_c p_c (COM p_c) and
    rotational inertia J[c] about the base origin."""
    axis, offset, mass, lever, inertia, _ = dyn
    R[:, :] = 0.0
    R[0, 0] = R[1, 1] = R[2, 2] = 1.0
    px = py = pz = 0.0
    for c in range(6):
        ox, oy, oz = offset[leg, c, 0], offset[leg, c, 1], offset[leg, c, 2]
        px += R[0, 0] * ox + R[0, 1] * oy + R[0, 2] * oz
        py += R[1, 0] * ox + R[1, 1] * oy + R[1, 2] * oz
        pz += R[2, 0] * ox + R[2, 1] * oy + R[2, 2] * oz
        k = axis[leg, c]
        ax, ay, az = R[0, k], R[1, k], R[2, k]
        S[c, 0], S[c, 1], S[c, 2] = _cross(px, py, pz, ax, ay, az)
        S[c, 3], S[c, 4], S[c, 5] = ax, ay, az
        # R <- R Rot_k(q_c), as _leg_chain
        i1, i2 = (k + 1) % 3, (k + 2) % 3
        cq, sq = math.cos(q[2 * c + leg]), math.sin(q[2 * c + leg])
        for row in range(3):
            a, b = R[row, i1], R[row, i2]
            R[row, i1] = a * cq + b * sq
            R[row, i2] = -a * sq + b * cq
        lx, ly, lz = lever[leg, c, 0], lever[leg, c, 1], lever[leg, c, 2]
        cx = px + R[0, 0] * lx + R[0, 1] * ly + R[0, 2] * lz
        cy = py + R[1, 0] * lx + R[1, 1] * ly + R[1, 2] * lz
        cz = pz + R[2, 0] * lx + R[2, 1] * ly + R[2, 2] * lz
        m = mass[leg, c]
        # J = R I_c R^T + m (|p|^2 E - p p^T)  (parallel axes)
        s[c, 0], s[c, 1], s[c, 2] = m * cx, m * cy, m * cz
        sq_norm = cx * cx + cy * cy + cz * cz
        for i in range(3):
            for j in range(i, 3):
                acc = 0.0
                for u in range(3):
                    acc += R[i, u] * (inertia[leg, c, u, 0] * R[j, 0] + inertia[leg, c, u, 1] * R[j, 1]
                                      + inertia[leg, c, u, 2] * R[j, 2])
                acc -= s[c, i] * (cx if j == 0 else cy if j == 1 else cz)
                if i == j:
                    acc += m * sq_norm
                J[c, i, j] = acc
                J[c, j, i] = acc


@njit(cache=True)
def _leg_work():
    """Scratch of leg_dynamics: (S, s, J, f, R, composite J)."""
    return (np.empty((6, 6)), np.empty((6, 3)), np.empty((6, 3, 3)), np.empty((6, 6)), np.empty((3, 3)),
            np.empty((3, 3)))


@njit(cache=True)
def leg_dynamics(q, qd, leg, dyn, M6, h6, work):
    """M (6x6, chain order) of one leg by the CRBA and its bias h = RNEA(q, qdot, 0) (6) with
    gravity: M_R qddot + H_R = tau of (14) without friction; `work` from _leg_work."""
    mass, gravity = dyn[2], dyn[5]
    S, s, J, f, R, Jc = work
    _leg_bodies(q, leg, dyn, S, s, J, R)
    # RNEA forward pass, base coordinates: v_c = v + S_c qd_c, a_c = a + v_c x S_c qd_c (qdd = 0),
    # a_0 = [-g; 0]; f_c = I_c a_c + v_c x* I_c v_c with I [l; w] = [m l - s x w; J w + s x l]
    vx = vy = vz = wx = wy = wz = 0.0
    alx, aly, alz = -gravity[0], -gravity[1], -gravity[2]
    awx = awy = awz = 0.0
    for c in range(6):
        qdc = qd[2 * c + leg]
        slx, sly, slz = S[c, 0] * qdc, S[c, 1] * qdc, S[c, 2] * qdc
        sax, say, saz = S[c, 3] * qdc, S[c, 4] * qdc, S[c, 5] * qdc
        vx, vy, vz, wx, wy, wz = vx + slx, vy + sly, vz + slz, wx + sax, wy + say, wz + saz
        t1 = _cross(wx, wy, wz, slx, sly, slz)
        t2 = _cross(vx, vy, vz, sax, say, saz)
        t3 = _cross(wx, wy, wz, sax, say, saz)
        alx, aly, alz = alx + t1[0] + t2[0], aly + t1[1] + t2[1], alz + t1[2] + t2[2]
        awx, awy, awz = awx + t3[0], awy + t3[1], awz + t3[2]
        m, sx, sy, sz = mass[leg, c], s[c, 0], s[c, 1], s[c, 2]
        # momentum p = I v and I a
        plx, ply, plz, pnx, pny, pnz = _inertia_times(m, sx, sy, sz, J[c], vx, vy, vz, wx, wy, wz)
        flx, fly, flz, fnx, fny, fnz = _inertia_times(m, sx, sy, sz, J[c], alx, aly, alz, awx, awy, awz)
        # v x* p = [w x p_l; w x p_n + v x p_l]
        t1 = _cross(wx, wy, wz, plx, ply, plz)
        t2 = _cross(wx, wy, wz, pnx, pny, pnz)
        t3 = _cross(vx, vy, vz, plx, ply, plz)
        f[c, 0], f[c, 1], f[c, 2] = flx + t1[0], fly + t1[1], flz + t1[2]
        f[c, 3], f[c, 4], f[c, 5] = fnx + t2[0] + t3[0], fny + t2[1] + t3[1], fnz + t2[2] + t3[2]
    # backward pass: h_c = S_c . (sum of the forces of links c..5)
    for c in range(5, -1, -1):
        if c < 5:
            for i in range(6):
                f[c, i] += f[c + 1, i]
        h6[c] = (S[c, 0] * f[c, 0] + S[c, 1] * f[c, 1] + S[c, 2] * f[c, 2]
                 + S[c, 3] * f[c, 3] + S[c, 4] * f[c, 4] + S[c, 5] * f[c, 5])
    # CRBA: composite inertia of links j..5 (mass mc, first moment sc, Jc about the origin: plain
    # sums in base coordinates), F_j = I^c_j S_j, M[i, j] = S_i . F_j for i <= j
    Jc[:, :] = 0.0
    mc = scx = scy = scz = 0.0
    for j in range(5, -1, -1):
        mc += mass[leg, j]
        scx, scy, scz = scx + s[j, 0], scy + s[j, 1], scz + s[j, 2]
        for a in range(3):
            for b in range(3):
                Jc[a, b] += J[j, a, b]
        slx, sly, slz, sax, say, saz = S[j, 0], S[j, 1], S[j, 2], S[j, 3], S[j, 4], S[j, 5]
        u = _cross(scx, scy, scz, sax, say, saz)
        Flx, Fly, Flz = mc * slx - u[0], mc * sly - u[1], mc * slz - u[2]
        u = _cross(scx, scy, scz, slx, sly, slz)
        Fnx = Jc[0, 0] * sax + Jc[0, 1] * say + Jc[0, 2] * saz + u[0]
        Fny = Jc[1, 0] * sax + Jc[1, 1] * say + Jc[1, 2] * saz + u[1]
        Fnz = Jc[2, 0] * sax + Jc[2, 1] * say + Jc[2, 2] * saz + u[2]
        for i in range(j + 1):
            Mij = (S[i, 0] * Flx + S[i, 1] * Fly + S[i, 2] * Flz
                   + S[i, 3] * Fnx + S[i, 4] * Fny + S[i, 5] * Fnz)
            M6[i, j] = Mij
            M6[j, i] = Mij


@njit(cache=True)
def _cholesky_solve(M6, b):
    """b <- M6^{-1} b for symmetric positive definite M6 (6x6); M6's lower triangle becomes L."""
    for j in range(6):
        d = M6[j, j]
        for k in range(j):
            d -= M6[j, k] * M6[j, k]
        if not d > 0.0:
            raise np.linalg.LinAlgError("mass matrix not positive definite")
        d = math.sqrt(d)
        M6[j, j] = d
        for i in range(j + 1, 6):
            x = M6[i, j]
            for k in range(j):
                x -= M6[i, k] * M6[j, k]
            M6[i, j] = x / d
    for i in range(6):                   # L y = b
        x = b[i]
        for k in range(i):
            x -= M6[i, k] * b[k]
        b[i] = x / M6[i, i]
    for i in range(5, -1, -1):           # L^T x = y
        x = b[i]
        for k in range(i + 1, 6):
            x -= M6[k, i] * b[k]
        b[i] = x / M6[i, i]


@njit(cache=True)
def joint_space_dynamics(q, qd, dyn, M, h):
    """M_R (12x12, block diagonal) and the bias h = RNEA(q, qdot, 0) (12, gravity, no friction)
    of (14), paper order."""
    M6, h6, work = np.empty((6, 6)), np.empty(6), _leg_work()
    M[:, :] = 0.0
    for leg in range(2):
        leg_dynamics(q, qd, leg, dyn, M6, h6, work)
        for i in range(6):
            h[2 * i + leg] = h6[i]
            for j in range(6):
                M[2 * i + leg, 2 * j + leg] = M6[i, j]


@njit(cache=True)
def _dyn_work():
    """Scratch of _forward_dynamics: (M6, h6, leg_dynamics scratch)."""
    return np.empty((6, 6)), np.empty(6), _leg_work()


@njit(cache=True)
def forward_dynamics(q, qd, tau, dyn, qdd):
    """qddot = M_R^{-1}(tau - h(q, qdot)) of (14) (12, paper order; friction, if any, is in tau):
    CRBA + RNEA bias + 6x6 Cholesky solve per leg."""
    _forward_dynamics(q, qd, tau, dyn, qdd, _dyn_work())


@njit(cache=True)
def _forward_dynamics(q, qd, tau, dyn, qdd, work):
    """forward_dynamics with the scratch of _dyn_work."""
    M6, h6, leg_work = work
    for leg in range(2):
        leg_dynamics(q, qd, leg, dyn, M6, h6, leg_work)
        for i in range(6):
            h6[i] = tau[2 * i + leg] - h6[i]
        _cholesky_solve(M6, h6)
        for i in range(6):
            qdd[2 * i + leg] = h6[i]


@njit(cache=True)
def _flow_work():
    """Scratch of _agent_flow: (O, A, ankles, tau, qddot, kinematics scratch, dynamics scratch)."""
    return (np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6), np.empty(12), np.empty(12),
            _kin_work(), _dyn_work())


@njit(cache=True)
def stop_torque(q, qd, stops, i):
    """Torque of joint i's mechanical stop (NOTES N53): zero inside [lower, upper] = stops[0:2, i];
    beyond a limit a spring-damper k p + d dp/dt (k = stops[2, i], d = stops[3, i], p the
    penetration) that only pushes back into the range (never pulls: clipped at zero)."""
    lo, hi = stops[0, i], stops[1, i]
    if q < lo:
        t = stops[2, i] * (lo - q) - stops[3, i] * qd
        return t if t > 0.0 else 0.0
    if q > hi:
        t = stops[2, i] * (q - hi) + stops[3, i] * qd
        return -t if t > 0.0 else 0.0
    return 0.0


@njit(cache=True)
def agent_flow(x, U, friction, stops, geom, eps, dyn, out):
    """dX_j/dt = f_j + g_j U of (26) at X_j = x (27) with torque U (12): [qdot = J_E V_h (17);
    G V_leg (16); J_b qddot_t + dJ_b qdot_t; qddot_red], qddot = M^{-1}(U - friction qdot
    + stop torques - H)."""
    _agent_flow(x, U, friction, stops, geom, eps, dyn, out, _flow_work())


@njit(cache=True)
def _agent_flow(x, U, friction, stops, geom, eps, dyn, out, work):
    """agent_flow with the scratch of _flow_work."""
    O, A, ank, tau, qdd, kin_work, dyn_work = work
    qdot = out[0:12]
    _flow_kinematics(x[0:12], x[15:27], geom, eps, x[14], qdot, out[12:15], O, A, ank, kin_work)
    for i in range(12):
        tau[i] = U[i] - friction * qdot[i] + stop_torque(x[i], qdot[i], stops, i)
    _forward_dynamics(x[0:12], qdot, tau, dyn, qdd, dyn_work)
    ankle_acceleration(O, A, ank, qdot, qdd, out[15:23])
    for i in range(8, 12):
        out[15 + i] = qdd[i]


@njit(cache=True)
def _all_finite(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def _rk4_stage(x, k_prev, c, xs, U, w, friction, stops, geom, eps, dyn, k, work):
    """k = flow(x + c k_prev) + w (c = 0: at x itself); False if the stage state is non-finite."""
    for i in range(27):
        xs[i] = x[i] + c * k_prev[i] if c != 0.0 else x[i]
    if not _all_finite(xs):
        return False
    _agent_flow(xs, U, friction, stops, geom, eps, dyn, k, work)
    for i in range(27):
        k[i] += w[i]
    return True


@njit(cache=True)
def rk4_step(X, U, w, h, n, friction, stops, geom, eps, dyn, out):
    """n classical RK4 steps of size h of dX_j/dt = f_j + g_j U + w (26), torque U and exogenous
    term w held (zero-order hold, hybrid_team_sim.plant), from X into out.  Returns False (out
    undefined) as soon as a stage state or the result is non-finite; J_b singular or M not
    positive definite raise LinAlgError."""
    x = X.copy()
    xs = np.empty(27)
    k1, k2, k3, k4 = np.empty(27), np.empty(27), np.empty(27), np.empty(27)
    work = _flow_work()
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(n):
        if not (_rk4_stage(x, x, 0.0, xs, U, w, friction, stops, geom, eps, dyn, k1, work)
                and _rk4_stage(x, k1, hh, xs, U, w, friction, stops, geom, eps, dyn, k2, work)
                and _rk4_stage(x, k2, hh, xs, U, w, friction, stops, geom, eps, dyn, k3, work)
                and _rk4_stage(x, k3, h, xs, U, w, friction, stops, geom, eps, dyn, k4, work)):
            return False
        for i in range(27):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if not _all_finite(x):
        return False
    for i in range(27):
        out[i] = x[i]
    return True


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel once."""
    geom = leg_geometry({"L1": 0.1, "L2": 0.1, "L3": 0.1, "L4": 0.2, "L5": 0.2})
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.3, -0.3, 0.6, 0.6, -0.3, -0.3, 0.0, 0.0])
    O, A, ank = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6)
    flow_kinematics(q, np.zeros(12), geom, 0.005, 0.0, np.empty(12), np.empty(3), O, A, ank)
    ankle_acceleration(O, A, ank, np.zeros(12), np.zeros(12), np.empty(8))
    computed_torque_kinematics(q, np.zeros(12), np.zeros(12), geom, np.empty(12), np.empty(12))
    # joint-space dynamics: constants of a unit-mass toy chain (types are what matter)
    offset = np.zeros((2, 6, 3))
    offset[:, :, 2] = -0.1
    inertia = np.zeros((2, 6, 3, 3))
    inertia[:, :, 0, 0] = inertia[:, :, 1, 1] = inertia[:, :, 2, 2] = 0.01
    dyn = (np.array([[2, 0, 1, 1, 1, 0]] * 2, dtype=np.int64), offset, np.ones((2, 6)), np.zeros((2, 6, 3)),
           inertia, np.array([0.0, 0.0, -9.81]))
    joint_space_dynamics(q, np.zeros(12), dyn, np.empty((12, 12)), np.empty(12))
    X = np.concatenate((q, np.zeros(15)))
    stops = np.vstack((np.full(12, -1.0), np.full(12, 1.0), np.ones(12), np.ones(12)))
    agent_flow(X, np.zeros(12), 0.0, stops, geom, 0.005, dyn, np.empty(27))
    rk4_step(X, np.zeros(12), np.zeros(27), 0.005, 1, 0.0, stops, geom, 0.005, dyn, np.empty(27))
