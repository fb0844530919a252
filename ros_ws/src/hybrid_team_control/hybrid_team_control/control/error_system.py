"""Augmented tracking-error systems of Section IV, eqs. (31)-(52).

Leader (43):   e_0 = [X_r0 (9); Xe (4); Vt~ (2)] in R^15,  Xe = T(X_r0) (X_t - S3 X_r0) (34)-(36),
                                                          Vt~ = V_t - S4 X_r0 (33).
Follower (44): e_j = [X_rj (9); q~ (12); XR~ (3); V_h (12)] in R^36, q~ = S5 q (39), XR~ = X_R - S6 X_rj (40).

Both are written in the general form (45)/(52) for the nominal plant under the control split
(46)-(51) U = tau_inv + tau_fb, which makes the input matrix constant, g~_o = [0; I]:

    de/dt = f~_o(e) + g~_o u + D~(e) v~ + f~_-(e) X_-,        v~ = [r; v]

Split between f~_o and the exogenous channel (design/NOTES.md, N14): the reference model (27)/(28)
filters each component of r separately, so its position/heading components do not in general move
at the rate its own velocity components say.  f~_o contains the *consistent* part (the reference
state's own velocities/accelerations); the rest of the reference model's own motion is lumped into
the disturbance v (like the unmodelled term omega of (25)/(26)): `consistency_residual` returns it,
so the sum is exact; it is the rate mismatch of the reference model, which vanishes for a
consistent r (Remark 1).  Accordingly r enters D~ only through B_r on the reference-model states
(N17): printed, D~ also routes 10 r into the error rows (S7 = -T S3 B_r), cancelled in reality by
the -T S3 A_r X_r term of f~_o that we do not keep.  Written as
printed, f~_o would contain -T S3 A_r X_r = 10 T [x_d, y_d, ...]: the error dynamics would depend on
the absolute reference position and the H-infinity gain would feed absolute positions back.

Heading errors are wrapped to [-pi, pi).
"""
from __future__ import annotations

import math

import numpy as np

from ..models.biped import S5, Biped
from ..models.tractor_trailer import TractorTrailer
from ..models.validation import as_vector
from . import follower_kernels as fk
from .angles import wrap_angle
from . import leader_kernels as lk

N_REF = 9
N_E0 = 15
N_EJ = 36

S3 = np.hstack([np.eye(4), np.zeros((4, 5))])                       # (32)
S4 = np.hstack([np.zeros((2, 4)), np.eye(2), np.zeros((2, 3))])     # (33)
S6 = np.hstack([np.eye(3), np.zeros((3, 6))])                       # (40)
# q~_red = S5[8:, :8] q_task + S5[8:, 8:] q_red (rows 9..12 of S5); the redundant joints that keep
# q~_red constant move with  qdot_red = RED_FROM_TASK qdot_task  (S12 of (51))
RED_FROM_TASK = -np.linalg.solve(S5[8:, 8:], S5[8:, :8])


def default_reference_matrices(rate: float = 10.0):
    """A_r = -rate I_9, B_r = rate I_9 (Remark 1, Section VI)."""
    return -rate * np.eye(N_REF), rate * np.eye(N_REF)


# ================================================================================== leader
class LeaderErrorSystem:
    """Error system of the tractor-trailer (31)-(37), (43), (45), (48)-(49), (52)."""

    n = N_E0
    n_u = 2

    def __init__(self, model: TractorTrailer | None = None, A_r=None, B_r=None, n_other: int = 0):
        self.model = model if model is not None else TractorTrailer()
        A0, B0 = default_reference_matrices()
        self.A_r = A0 if A_r is None else np.asarray(A_r, float)
        self.B_r = B0 if B_r is None else np.asarray(B_r, float)
        self.n_other = n_other            # number of coupled leaders N_T - 1
        self.g = np.zeros((N_E0, 2))
        self.g[13:15] = np.eye(2)
        self._consts = lk.constants(self.model)      # the model's constants for the compiled step

    # ---------------------------------------------------------------- T(X_r) (35)-(36)
    @staticmethod
    def transform(X_r) -> np.ndarray:
        """T(X_r0) = diag(Gamma(phi_d1), I_2)."""
        c, s = math.cos(X_r[2]), math.sin(X_r[2])
        T = np.eye(4)
        T[:2, :2] = [[c, s], [-s, c]]
        return T

    # ---------------------------------------------------------------- state maps
    def error_state(self, X0, X_r) -> np.ndarray:
        """e_0 of (43) from the leader state X_0 (23) and its reference-model state X_r0 (27)."""
        X0 = as_vector("X_0", X0, 6)
        X_r = as_vector("X_r0", X_r, N_REF)
        Xt_err = X0[:4] - X_r[:4]
        Xt_err[2:4] = wrap_angle(Xt_err[2:4])
        return np.concatenate([X_r, self.transform(X_r) @ Xt_err, X0[4:6] - X_r[4:6]])

    def plant_state(self, e) -> np.ndarray:
        """Inverse of `error_state`: X_0 from e_0."""
        e = as_vector("e_0", e, N_E0)
        X_r = e[:9]
        Xt = X_r[:4] + self.transform(X_r).T @ e[9:13]
        return np.concatenate([Xt, X_r[4:6] + e[13:15]])

    # ---------------------------------------------------------------- control split (46)-(49)
    def torque(self, e, u) -> np.ndarray:
        """U_0 = tau_inv (48) + tau_fb (49): ID_t(Vdot_td, V_t, X_t) + Bbar^{-1} Mbar u, Vdot_td = X_r0[7:9]."""
        e = as_vector("e_0", e, N_E0)
        u = as_vector("u_0", u, 2)
        X0 = self.plant_state(e)
        m = self.model
        tau_inv = m.inverse_dynamics(e[7:9], X0[4:6], X0[:4])
        return tau_inv + m.Bbar_inv @ (m.reduced_mass(X0[:4]) @ u)

    def control_step(self, X0, X_r, K: np.ndarray):
        """(e, u, U) of one control step with one PDC gain K (PDCLaw.single): error_state -> K ->
        torque in one compiled call (design/leader_kernels.py). X0, X_r must be checked already."""
        e, u, U = np.empty(N_E0), np.empty(2), np.empty(2)
        if not lk.control(X0, X_r, K, self._consts, e, u, U):
            raise FloatingPointError("non-finite computed torque")
        return e, u, U

    # ---------------------------------------------------------------- general form (45)/(52)
    def f(self, e) -> np.ndarray:
        """f~_o,0(e): consistent nominal error dynamics under the control split, u = 0."""
        e = as_vector("e_0", e, N_E0)
        X_r, Xe = e[:9], e[9:13]
        m = self.model
        Xd, Vd = X_r[:4], X_r[4:6]
        T = self.transform(X_r)
        Xt = Xd + T.T @ Xe
        V = Vd + e[13:15]
        rate_d = m.jacobian(Xd) @ Vd                    # consistent desired pose rate J_t(X_d) V_d
        out = np.zeros(N_E0)
        out[:9] = self.A_r @ X_r
        out[9:13] = self._tdot_tinv(X_r, rate_d[2]) @ Xe + T @ (m.jacobian(Xt) @ V - rate_d)
        return out

    @staticmethod
    def _tdot_tinv(X_r, dphi_d1: float) -> np.ndarray:
        """dT/dt T^{-1} = dphi_d1 [[0, 1], [-1, 0]] on the position block."""
        M = np.zeros((4, 4))
        M[0, 1], M[1, 0] = dphi_d1, -dphi_d1
        return M

    def input_matrix(self) -> np.ndarray:
        """g~_o = [0; 0; I_2] (constant, from (49))."""
        return self.g

    def disturbance_matrix(self, e) -> np.ndarray:
        """D~_0(e) = [[B_r, 0], [0, S8]], S8 = diag(T, I_2); v~ = [r; v_x (4); v_v (2)] (N14, N17).

        r drives the reference model; its effect on the errors is the consistent reference motion
        (in f~_o) plus the reference model's rate mismatch, carried by v (`consistency_residual`)."""
        e = as_vector("e_0", e, N_E0)
        D = np.zeros((N_E0, N_REF + 6))
        D[:9, :9] = self.B_r
        D[9:13, 9:13] = self.transform(e[:9])
        D[13:15, 13:15] = np.eye(2)
        return D

    def coupling_matrix(self, e, coupling_gain: float = 0.01) -> np.ndarray:
        """f~_-0(e) = [0; S8 f_-0(X_0)], f_-0 = [f_0,k(X_0)]_k, f_0,k(X) = gain diag(X) (Section VI)."""
        X0 = self.plant_state(e)
        e = np.asarray(e, float)
        blk = np.zeros((N_E0, 6))
        S8 = np.eye(6)
        S8[:4, :4] = self.transform(e[:9])
        blk[9:15] = S8 @ (coupling_gain * np.diag(X0))
        return np.tile(blk, (1, self.n_other))

    def consistency_residual(self, e, r) -> np.ndarray:
        """Rate mismatch of the reference model in the v coordinates of D~ (N14): with it,
        f~ + g~ u + D~ [r; v + residual] + f~_- X_- is the exact error dynamics; it vanishes when the
        reference state moves consistently (pose rate J_t(X_d) V_d, velocity rate X_r[7:9])."""
        e = as_vector("e_0", e, N_E0)
        r = as_vector("r_0", r, N_REF)
        X_r = e[:9]
        Xr_dot = self.A_r @ X_r + self.B_r @ r
        rate_d = self.model.jacobian(X_r[:4]) @ X_r[4:6]
        T = self.transform(X_r)
        # exact dT/dt uses d phi_d1/dt = Xr_dot[2]; f~ used the consistent rate_d[2]
        tdot_err = self._tdot_tinv(X_r, Xr_dot[2] - rate_d[2]) @ e[9:13]
        res_x = (rate_d - S3 @ Xr_dot) + T.T @ tdot_err       # in v_x coordinates (S8 = T there)
        res_v = X_r[7:9] - S4 @ Xr_dot
        return np.concatenate([res_x, res_v])

    # ---------------------------------------------------------------- raw dynamics (for checks)
    def exact_derivative(self, e, u, r, plant: TractorTrailer | None = None, v=None, coupling=None):
        """de_0/dt from the raw agent dynamics (25) of `plant` (default: the nominal model) under
        U = torque(e, u), the reference model (27) driven by r, disturbance v and coupling term."""
        plant = plant if plant is not None else self.model
        e = as_vector("e_0", e, N_E0)
        X_r = e[:9]
        X0 = self.plant_state(e)
        X0dot = plant.dynamics(X0, self.torque(e, u))
        if v is not None:
            X0dot = X0dot + as_vector("v_0", v, 6)
        if coupling is not None:
            X0dot = X0dot + as_vector("coupling", coupling, 6)
        Xr_dot = self.A_r @ X_r + self.B_r @ as_vector("r_0", r, N_REF)
        T = self.transform(X_r)
        Xt_err = X0[:4] - X_r[:4]
        out = np.empty(N_E0)
        out[:9] = Xr_dot
        out[9:13] = self._tdot_tinv(X_r, Xr_dot[2]) @ (T @ Xt_err) + T @ (X0dot[:4] - Xr_dot[:4])
        out[13:15] = X0dot[4:6] - Xr_dot[4:6]
        return out


# ================================================================================== follower
class FollowerErrorSystem:
    """Error system of the biped (38)-(40), (44), (45), (50)-(51), (52).

    Desired hybrid velocity (51): V_hd = [G^dagger(phi_R, q) Xdot_d; RED_FROM_TASK J_b^{-1} V_leg,d], the
    redundant joints moving so that d/dt q~_red = 0 (S11, S12 of (51), N10); Xdot_d = X_rj[3:6] and
    Xddot_d = X_rj[6:9].  Its time derivative is the feed-forward acceleration dV_hd of (50).
    """

    n = N_EJ
    n_u = 12

    def __init__(self, model: Biped | None = None, A_r=None, B_r=None, n_other: int = 0, gait=None):
        self.model = model if model is not None else Biped()
        A0, B0 = default_reference_matrices()
        self.A_r = A0 if A_r is None else np.asarray(A_r, float)
        self.B_r = B0 if B_r is None else np.asarray(B_r, float)
        self.n_other = n_other            # followers coupled with this one, N_i - 1
        # optional locomotion layer (design/gait.py, N22): with a gait and a time t, V_hd and dV_hd
        # come from the gait; without (default) from G^dagger Xdot_d as below
        self.gait = gait
        self._gait_cache = None
        self.g = np.zeros((N_EJ, 12))
        self.g[24:36] = np.eye(12)
        self.S5_inv = np.linalg.inv(S5)
        self.q_star = self.model.params.standing_posture.copy()

    # ---------------------------------------------------------------- state maps
    @staticmethod
    def transform(X_r) -> np.ndarray:
        """T_R(X_rj) = diag(Gamma(phi_d), 1): the planar error in the reference body frame, as (34)-(36)
        does for the leader (N19)."""
        c, s = math.cos(X_r[2]), math.sin(X_r[2])
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    @staticmethod
    def _tdot_tinv(dphi: float) -> np.ndarray:
        M = np.zeros((3, 3))
        M[0, 1], M[1, 0] = dphi, -dphi
        return M

    def error_state(self, Xj, X_r) -> np.ndarray:
        """e_j of (44); q~ = S5 (q - q*) is measured from the standing posture q* (N15), XR~ in the
        reference body frame (N19)."""
        e = np.empty(N_EJ)
        fk.error_state(as_vector("X_j", Xj, 27), as_vector("X_rj", X_r, N_REF), S5, self.q_star, e)
        return e

    def control_step(self, X, X_r, t: float, K: np.ndarray):
        """(e, feedback state, u, U) of one control step with the gait and one PDC gain K
        (FollowerGains.single): the compiled path of error_state -> feedback_state -> K ->
        torque (design/follower_kernels.py), then RNEA.  X, X_r must be checked already."""
        e, fb, u, qdot, qdd = np.empty(N_EJ), np.empty(N_EJ), np.empty(12), np.empty(12), np.empty(12)
        fk.control(float(t), X, X_r, self.gait.constants, S5, K, e, fb, u, qdot, qdd)
        U = self.model.joint_torque(X[:12], qdot, qdd)
        if not math.isfinite(U @ U):
            raise FloatingPointError("non-finite computed torque (posture outside the operating region?)")
        return e, fb, u, U

    def plant_state(self, e) -> np.ndarray:
        e = as_vector("e_j", e, N_EJ)
        return np.concatenate([self.S5_inv @ e[9:21] + self.q_star, self._body_pose(e), e[24:36]])

    def _body_pose(self, e) -> np.ndarray:
        """X_R = [x_R, y_R, phi_R] behind e (44): X_r[:3] + T_R^T X~_R."""
        return e[:3] + self.transform(e[:9]).T @ e[21:24]

    def _joint_state(self, e):
        """(q, phi_R, V_h) of the plant state behind e, without the full plant_state: the heading
        row of T_R is the identity, so phi_R = phi_d + phi~."""
        return self.S5_inv @ e[9:21] + self.q_star, float(e[2] + e[23]), e[24:36]

    # ---------------------------------------------------------------- desired hybrid velocity
    def desired_hybrid_velocity(self, e, t=None):
        """(V_hd, dV_hd/dt) along the nominal motion (51), at the current state.

        With a gait (self.gait) and the time t: the gait's stepping V_hd(t, q, X_R, V_h, X_r) (N22, N29)."""
        e = as_vector("e_j", e, N_EJ)
        m = self.model
        q, phi, Vh = self._joint_state(e)
        X_r = e[:9]
        if self.gait is not None and t is not None:
            key = (id(self.gait), float(t), e.tobytes())
            if self._gait_cache is None or self._gait_cache[0] != key:   # one control step: 1 evaluation
                self._gait_cache = (key, self.gait.desired_hybrid_velocity(t, q, self._body_pose(e), Vh, X_r))
            return tuple(a.copy() for a in self._gait_cache[1])
        xd_dot, xd_ddot = X_r[3:6], X_r[6:9]
        Gd = m.locomotion_right_inverse(phi, q)
        Vleg_d = Gd @ xd_dot
        # dG^dagger/dt along the current motion (q, phi move with the current V_h)
        qdot = m.joint_velocity(q, Vh)
        phidot = (m.locomotion_map(phi, q) @ Vh[:8])[2]
        h = 1e-6
        Gd_p = m.locomotion_right_inverse(phi + h * phidot, q + h * qdot)
        Gd_m = m.locomotion_right_inverse(phi - h * phidot, q - h * qdot)
        Vleg_d_dot = Gd @ xd_ddot + (Gd_p - Gd_m) / (2 * h) @ xd_dot
        Jb = m.task_jacobian(q)
        qt_dot_d = np.linalg.solve(Jb, Vleg_d)
        # task-joint acceleration implied by Vleg_d_dot at the current joint velocity; the
        # redundant joints follow it so that d^2/dt^2 q~_red = 0 (S12 of (51))
        qt_ddot_d = np.linalg.solve(Jb, Vleg_d_dot - m.jacobian_dot_times(q, qdot))
        Vhd = np.concatenate([Vleg_d, RED_FROM_TASK @ qt_dot_d])
        Vhd_dot = np.concatenate([Vleg_d_dot, RED_FROM_TASK @ qt_ddot_d])
        return Vhd, Vhd_dot

    def feedback_state(self, e, t=None) -> np.ndarray:
        """The state the PDC law (69) is evaluated on: e itself, or with a gait (and t) e with its
        V_h block replaced by the hybrid-velocity tracking error V_h - V_hd (N22).

        Under the control split dV_h/dt = dV_hd/dt + u, so d/dt (V_h - V_hd) = u: the designed input
        channel g~_o = [0; I].  The gait's V_hd satisfies G V_leg,d = Xdot_d exactly, so
        dXR~/dt = T_R G (V_leg - V_leg,d) + frame rotation: the designed (XR~, V_h) block at V_leg = 0,
        with the reference motion removed from it.  Fed with V_h itself, K (about -25..-54 1/s on
        V_leg) would pull the legs back to rest against the gait's swing motion (measured: the
        stepping collapses and J_b turns singular within 5 s)."""
        e = as_vector("e_j", e, N_EJ)
        if self.gait is None or t is None:
            return e
        out = e.copy()
        out[24:36] -= self.desired_hybrid_velocity(e, t)[0]
        return out

    # ---------------------------------------------------------------- control split (47), (50)-(51)
    def torque(self, e, u, t=None) -> np.ndarray:
        """U_j = ID_R(dV_hd, V_h, q) (50) + M_R J_E u (51); dV_hd from the gait when set and t given."""
        e = as_vector("e_j", e, N_EJ)
        u = as_vector("u_j", u, 12)
        m = self.model
        q, _, Vh = self._joint_state(e)
        _, Vhd_dot = self.desired_hybrid_velocity(e, t)
        # ID_R is linear in the acceleration: tau_inv + tau_fb = ID_R(dV_hd + u)
        return m.inverse_dynamics(Vhd_dot + u, Vh, q)

    # ---------------------------------------------------------------- general form (45)/(52)
    def f(self, e) -> np.ndarray:
        """f~_o,j(e): consistent nominal error dynamics under the control split, u = 0."""
        e = as_vector("e_j", e, N_EJ)
        m = self.model
        X = self.plant_state(e)
        q, phi, Vh = X[:12], X[14], X[15:27]
        X_r = e[:9]
        out = np.zeros(N_EJ)
        out[:9] = self.A_r @ X_r
        out[9:21] = S5 @ m.joint_velocity(q, Vh)
        out[21:24] = (self._tdot_tinv(X_r[5]) @ e[21:24]
                      + self.transform(X_r) @ (m.locomotion_map(phi, q) @ Vh[:8] - X_r[3:6]))
        # V_h rows: dV_h/dt = dV_hd/dt + u; the feed-forward acceleration dV_hd is reference-driven
        # and goes to the exogenous channel with the rest of the reference motion (N14, N16)
        return out

    def input_matrix(self) -> np.ndarray:
        return self.g

    def disturbance_matrix(self, e=None) -> np.ndarray:
        """D~_j = [[B_r, 0], [0, S10]], S10 = diag(S5, T_R, I_12); v~ = [r; v (27)] (N14, N17, N19)."""
        D = np.zeros((N_EJ, N_REF + 27))
        D[:9, :9] = self.B_r
        D[9:21, 9:21] = S5
        D[21:24, 21:24] = self.transform(np.zeros(9) if e is None else as_vector("e_j", e, N_EJ)[:9])
        D[24:36, 24:36] = np.eye(12)
        return D

    def coupling_matrix(self, e, coupling_gain: float = 0.01) -> np.ndarray:
        """f~_-j(e) = [0; S10 f_-j(X_j)], f_j,k(X) = gain diag(X) (Section VI)."""
        X = self.plant_state(e)
        S10 = np.eye(27)
        S10[:12, :12] = S5
        S10[12:15, 12:15] = self.transform(np.asarray(e, float)[:9])
        blk = np.zeros((N_EJ, 27))
        blk[9:36] = S10 @ (coupling_gain * np.diag(X))
        return np.tile(blk, (1, self.n_other))

    def consistency_residual(self, e, r) -> np.ndarray:
        """Rate mismatch of the reference model (and the feed-forward acceleration) in the v
        coordinates of D~ (N14, N16)."""
        e = as_vector("e_j", e, N_EJ)
        X_r = e[:9]
        res = np.zeros(27)
        Xr_dot = self.A_r @ X_r + self.B_r @ as_vector("r_j", r, N_REF)
        T = self.transform(X_r)
        tdot_err = self._tdot_tinv(Xr_dot[2] - X_r[5]) @ e[21:24]   # exact vs consistent frame rate
        res[12:15] = (X_r[3:6] - S6 @ Xr_dot) + T.T @ tdot_err
        res[15:27] = self.desired_hybrid_velocity(e)[1]   # feed-forward acceleration (N16)
        return res

    def exact_derivative(self, e, u, r, plant: Biped | None = None, v=None, coupling=None):
        """de_j/dt from the raw agent dynamics (26) of `plant` under U = torque(e, u)."""
        plant = plant if plant is not None else self.model
        e = as_vector("e_j", e, N_EJ)
        X = self.plant_state(e)
        Xdot = plant.dynamics(X, self.torque(e, u))
        if v is not None:
            Xdot = Xdot + as_vector("v_j", v, 27)
        if coupling is not None:
            Xdot = Xdot + as_vector("coupling", coupling, 27)
        Xr_dot = self.A_r @ e[:9] + self.B_r @ as_vector("r_j", r, N_REF)
        T = self.transform(e[:9])
        XR_err = T.T @ e[21:24]
        dXR = self._tdot_tinv(Xr_dot[2]) @ (T @ XR_err) + T @ (Xdot[12:15] - Xr_dot[:3])
        return np.concatenate([Xr_dot, S5 @ Xdot[:12], dXR, Xdot[15:27]])
