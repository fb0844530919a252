"""12-joint biped (follower) model, Section II.B, eqs. (14)-(22), (24), (26).

Joint order is the paper's (Table 2 link i is moved by joint i; odd = left, even = right):

    q1,q2 hip yaw   q3,q4 hip roll   q5,q6 hip pitch   q7,q8 knee   q9,q10 ankle pitch   q11,q12 ankle roll

Task joints S_1 q = q1..q8 (hip yaw/roll/pitch and knee of both legs) place each ankle: they map
one-to-one onto the leg spatial velocity V_leg = [v_L (3), w_Lz, v_R (3), w_Rz] (15), the ankle
point's linear velocity and yaw rate in the body frame COM_0, so J_b is 8x8 and block diagonal
(one 4x4 block per leg).  The four ankle joints are the redundant joints of (39): they keep the
foot parallel to the torso (upright torso while the foot is flat):

    qtilde_red = [q3 + q11, q4 + q12, q5 + q7 + q9, q6 + q8 + q10]  -> 0.

The torso is the fixed base of (14) (the legs are two open chains rooted at COM_0); locomotion
enters through (16): the stance ankle does not slip, so with stance weights w_L + w_R = 1
(a smooth switch on the ankle-height difference, lower foot = stance)

    dX_R[0:2] = sum_l w_l R(phi_R) (-v_l,xy + w_l,z [-r_l,y, r_l,x]),   dphi_R = -sum_l w_l w_l,z

with r_l the ankle position in the body frame: exact rigid-body kinematics of a body standing on
a fixed foot.  G(phi_R, q) (3x8) is that linear map and G^dagger = G^T (G G^T)^{-1} (51).
Dynamics come from Pinocchio (CRBA, RNEA O(n), ABA); see design/NOTES.md for the choices.  The
run-time flow f_j + g_j U (`dynamics`, `f`) and the simulator's RK4 step (`rk4_step`) use the
compiled per-leg RNEA/CRBA/Cholesky of biped_kernels.py, whose constants are read from this
Pinocchio model; `forward_dynamics` (pin.aba) is the reference they are tested against.
"""
from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin

from . import biped_kernels as kern
from .params import BipedParams, fingerprint, load_biped
from .validation import as_vector, shaped_vector

N_Q = 12
N_TASK = 8
N_STATE = 27      # X_j = [q; X_R; V_h] (24)
N_U = 12

_CHAIN = [("hip_yaw", "z"), ("hip_roll", "x"), ("hip_pitch", "y"), ("knee", "y"),
          ("ankle_pitch", "y"), ("ankle_roll", "x")]
_LEGS = ("left", "right")
# paper index k (0-based) -> Pinocchio (depth-first: left leg then right leg) velocity index
PIN_OF_PAPER = np.array([(k % 2) * 6 + k // 2 for k in range(N_Q)])
PAPER_OF_PIN = np.argsort(PIN_OF_PAPER)
TASK_COLS = (np.array([0, 2, 4, 6]), np.array([1, 3, 5, 7]))   # paper task columns of each leg

_PIN_TASK = PIN_OF_PAPER[:8]  # pin indices of the task joints q1..q8
_ROWS = [0, 1, 2, 5]   # vx, vy, vz, wz of a 6D LOCAL_WORLD_ALIGNED frame velocity
# flat-index maps: J_b[4 leg + r, TASK_COLS[leg][c]] = J_frame[_ROWS[r], 6 leg + c]
_JB_DST = [np.array([(4 * leg + r) * 8 + TASK_COLS[leg][c] for r in range(4) for c in range(4)]) for leg in (0, 1)]
_JB_SRC = [np.array([_ROWS[r] * 12 + 6 * leg + c for r in range(4) for c in range(4)]) for leg in (0, 1)]


def _shaped(name: str, value, size: int = 12) -> np.ndarray:
    """shaped_vector, 12 entries unless said; finiteness is checked on the result (_finite_or_raise)."""
    return shaped_vector(name, value, size)


def _finite_or_raise(result: np.ndarray, named) -> np.ndarray:
    """NaN/Inf in any input reaches the result; only then find and name the offending input."""
    if math.isfinite(result @ result):
        return result
    for name, value in named:
        as_vector(name, value, value.shape[0])
    raise FloatingPointError("non-finite result from finite inputs (posture outside the operating region?)")


# S_5 of (39) as used here (design/NOTES.md): qtilde = S5 q
S5 = np.zeros((N_Q, N_Q))
S5[:8, :8] = np.eye(8)
for row, cols in zip(range(8, 12), ([2, 10], [3, 11], [4, 6, 8], [5, 7, 9])):
    S5[row, cols] = 1.0
S5_INV = np.linalg.inv(S5)


def _joint_offsets(L: dict, side: float):
    """Placement of each chain joint relative to its parent joint (all axes body-aligned at q = 0)."""
    return [np.array([0.0, side * L["L1"], -L["L2"]]), np.array([0.0, 0.0, -L["L3"]]),
            np.zeros(3), np.array([0.0, 0.0, -L["L4"]]), np.array([0.0, 0.0, -L["L5"]]), np.zeros(3)]


class Biped:
    """Nominal or true biped. Public arrays are in the paper's joint order."""

    def __init__(self, params: BipedParams | None = None):
        self.params = params if params is not None else load_biped()
        self.model = self._build()
        self.data = self.model.createData()
        self.ankle_frames = [self.model.getFrameId(f"{leg}_ankle") for leg in _LEGS]
        self.sole_frames = [self.model.getFrameId(f"{leg}_sole") for leg in _LEGS]
        self.friction = float(self.params.joint_viscous_friction)
        self.model_hash = fingerprint(self.params)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._zeros = np.zeros(N_Q)
        self.leg_geometry = kern.leg_geometry(self.params.lengths)
        self.leg_dynamics = kern.dynamics_constants(self.model)     # compiled (14), from the Pinocchio model
        self.stops = self._stop_constants()

    def _stop_constants(self) -> np.ndarray:
        """[lower; upper; stiffness; damping] (4x12) of the mechanical stops (N53): a spring-damper
        of the configured natural frequency and damping ratio on each joint's own inertia M_ii at
        the standing posture, so that the stiffest stop still leaves the simulator's RK4 well
        inside its stability range (w h = 0.4 at w = 80 rad/s, h = 5 ms)."""
        p = self.params
        inertia = np.diag(self.mass_matrix(p.standing_posture))
        w, z = p.stop_frequency, p.stop_damping_ratio
        return np.ascontiguousarray(np.vstack((p.joint_lower, p.joint_upper, inertia * w * w,
                                               2.0 * z * w * inertia)))

    def stop_torques(self, q, qdot) -> np.ndarray:
        """The stops' joint torques at (q, qdot) (12, zero inside the limits; N53)."""
        q, qdot = _shaped("q", q), _shaped("qdot", qdot)
        return np.array([kern.stop_torque(q[i], qdot[i], self.stops, i) for i in range(N_Q)])

    # ------------------------------------------------------------------ model construction
    def _build(self) -> pin.Model:
        p = self.params
        model = pin.Model()
        model.name = "biped"
        model.gravity = pin.Motion(np.asarray(p.gravity, dtype=float).copy(), np.zeros(3))
        axes = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}
        for leg_index, leg in enumerate(_LEGS):
            side = 1.0 if leg_index == 0 else -1.0
            parent = 0
            origin = np.zeros(3)
            for chain_pos, ((name, axis), offset) in enumerate(zip(_CHAIN, _joint_offsets(p.lengths, side))):
                link = 2 * chain_pos + leg_index + 1          # Table 2 link / paper joint number
                origin = origin + offset
                jid = model.addJoint(parent, axes[axis](), pin.SE3(np.eye(3), offset), f"{leg}_{name}")
                inertia = pin.Inertia(float(p.masses[link]), p.coms[link - 1] - origin, p.inertias[link])
                model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
                model.addJointFrame(jid, -1)
                model.addBodyFrame(f"{leg}_link{link}", jid, pin.SE3.Identity(), model.getFrameId(f"{leg}_{name}"))
                if name == "knee":
                    model.addFrame(pin.Frame(f"{leg}_ankle", jid, model.getFrameId(f"{leg}_{name}"),
                                             pin.SE3(np.eye(3), np.array([0.0, 0.0, -p.lengths["L5"]])),
                                             pin.FrameType.OP_FRAME))
                if name == "ankle_roll":
                    model.addFrame(pin.Frame(f"{leg}_sole", jid, model.getFrameId(f"{leg}_{name}"),
                                             pin.SE3(np.eye(3), np.array([0.0, 0.0, -p.lengths["L6"]])),
                                             pin.FrameType.OP_FRAME))
                parent = jid
        return model

    def urdf(self) -> str:
        """The same model as URDF text (torso = fixed root link), for RViz / robot_state_publisher."""
        p = self.params

        def inertial(mass, com, I):
            return (f'    <inertial>\n      <origin xyz="{com[0]:.6g} {com[1]:.6g} {com[2]:.6g}" rpy="0 0 0"/>\n'
                    f'      <mass value="{mass:.6g}"/>\n'
                    f'      <inertia ixx="{I[0, 0]:.6g}" ixy="{I[0, 1]:.6g}" ixz="{I[0, 2]:.6g}" '
                    f'iyy="{I[1, 1]:.6g}" iyz="{I[1, 2]:.6g}" izz="{I[2, 2]:.6g}"/>\n    </inertial>\n')

        def geometry(length):
            if length <= 0:
                return ""
            return (f'    <visual>\n      <origin xyz="0 0 {-length / 2:.6g}" rpy="0 0 0"/>\n'
                    f'      <geometry><cylinder radius="0.012" length="{length:.6g}"/></geometry>\n'
                    f'    </visual>\n')

        out = ['<?xml version="1.0"?>',
               '<!-- Generated by hybrid_team_control.models.biped.Biped.urdf() from biped.yaml (Table 2).',
               '     Do not edit: `hybrid-team export-urdf` rewrites it; a test checks it matches. -->',
               '<robot name="biped">',
               '  <link name="torso">', inertial(p.masses[0], np.zeros(3), p.inertias[0]).rstrip("\n"),
               '    <visual><geometry><box size="0.12 0.16 0.2"/></geometry></visual>', '  </link>']
        next_len = {"hip_yaw": p.lengths["L3"], "hip_roll": 0.0, "hip_pitch": p.lengths["L4"],
                    "knee": p.lengths["L5"], "ankle_pitch": 0.0, "ankle_roll": p.lengths["L6"]}
        for leg_index, leg in enumerate(_LEGS):
            side = 1.0 if leg_index == 0 else -1.0
            parent, origin = "torso", np.zeros(3)
            for chain_pos, ((name, axis), offset) in enumerate(zip(_CHAIN, _joint_offsets(p.lengths, side))):
                link = 2 * chain_pos + leg_index + 1
                origin = origin + offset
                child = f"{leg}_link{link}"
                ax = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}[axis]
                out.append(f'  <joint name={quoteattr(f"{leg}_{name}")} type="revolute">')
                out.append(f'    <parent link="{parent}"/>\n    <child link="{child}"/>')
                out.append(f'    <origin xyz="{offset[0]:.6g} {offset[1]:.6g} {offset[2]:.6g}" rpy="0 0 0"/>')
                lo, hi = p.joint_lower[link - 1], p.joint_upper[link - 1]
                out.append(f'    <axis xyz="{ax}"/>\n    <limit lower="{lo:.6g}" upper="{hi:.6g}" effort="200" velocity="20"/>')
                out.append('  </joint>')
                out.append(f'  <link name="{child}">')
                out.append((inertial(p.masses[link], p.coms[link - 1] - origin, p.inertias[link])
                            + geometry(next_len[name])).rstrip("\n"))
                out.append('  </link>')
                parent = child
            out.append(f'  <joint name="{leg}_sole_joint" type="fixed">\n    <parent link="{parent}"/>\n'
                       f'    <child link="{leg}_sole"/>\n    <origin xyz="0 0 {-p.lengths["L6"]:.6g}" rpy="0 0 0"/>\n'
                       f'  </joint>\n  <link name="{leg}_sole"/>')
        out.append('</robot>')
        return "\n".join(out) + "\n"

    def write_urdf(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(self.urdf())
        return path

    # ------------------------------------------------------------------ joint-space dynamics (14)
    @staticmethod
    def to_pin(x_paper: np.ndarray) -> np.ndarray:
        return x_paper[PAPER_OF_PIN]

    @staticmethod
    def to_paper(x_pin: np.ndarray) -> np.ndarray:
        return x_pin[PIN_OF_PAPER]

    @staticmethod
    def matrix_to_paper(m_pin: np.ndarray) -> np.ndarray:
        return m_pin[np.ix_(PIN_OF_PAPER, PIN_OF_PAPER)]

    def mass_matrix(self, q) -> np.ndarray:
        """M_R(q) of (14), 12x12 symmetric positive definite (CRBA)."""
        qp = self.to_pin(as_vector("q", q, N_Q))
        M = pin.crba(self.model, self.data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        return self.matrix_to_paper(M)

    def bias(self, q, qdot) -> np.ndarray:
        """H_R(q, qdot) of (14): Coriolis, centripetal, gravity (and this parameter set's friction)."""
        qp = self.to_pin(as_vector("q", q, N_Q))
        vp = self.to_pin(as_vector("qdot", qdot, N_Q))
        h = pin.nonLinearEffects(self.model, self.data, qp, vp) + self.friction * vp
        return self.to_paper(h)

    def rnea(self, q, qdot, qddot) -> np.ndarray:
        """tau = M_R qddot + H_R by the recursive Newton-Euler algorithm, O(n)."""
        qp = self.to_pin(as_vector("q", q, N_Q))
        vp = self.to_pin(as_vector("qdot", qdot, N_Q))
        ap = self.to_pin(as_vector("qddot", qddot, N_Q))
        return self.to_paper(pin.rnea(self.model, self.data, qp, vp, ap) + self.friction * vp)

    def forward_dynamics(self, q, qdot, tau) -> np.ndarray:
        """qddot from (14) by the articulated-body algorithm, tau = tau_R + tau_R,ext."""
        qp = self.to_pin(as_vector("q", q, N_Q))
        vp = self.to_pin(as_vector("qdot", qdot, N_Q))
        tp = self.to_pin(as_vector("tau", tau, N_U))
        return self.to_paper(pin.aba(self.model, self.data, qp, vp, tp - self.friction * vp))

    # ------------------------------------------------------------------ task kinematics (15)-(18)
    # The run-time quantities come from the compiled kernels (biped_kernels.py, checked against
    # Pinocchio in tests/test_biped.py); `_kinematics` places Pinocchio's frames for the design-time
    # derivatives (jacobian_f, g).
    def _kinematics(self, qp: np.ndarray) -> np.ndarray:
        """Frame Jacobians of both ankles at qp (pin order) by Pinocchio, returns J_b in paper task order."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, qp)
        pin.updateFramePlacements(model, data)
        Jb = np.zeros(64)
        for leg, fid in enumerate(self.ankle_frames):
            Jb[_JB_DST[leg]] = pin.getFrameJacobian(model, data, fid, self._lwa).ravel()[_JB_SRC[leg]]
        return Jb.reshape(8, 8)

    def _ankles(self) -> np.ndarray:
        oMf = self.data.oMf
        return np.concatenate([oMf[self.ankle_frames[0]].translation, oMf[self.ankle_frames[1]].translation])

    def task_kinematics(self, q):
        """(J_b (8x8), ankles [r_L; r_R] (6), foot yaw (2)) at q, by the compiled kernel."""
        q = _shaped("q", q)
        Jb, ank, yaw = np.empty((8, 8)), np.empty(6), np.empty(2)
        kern.task_kinematics(q, self.leg_geometry, Jb, ank, yaw, np.empty((2, 4, 3)), np.empty((2, 4, 3)))
        return Jb, ank, yaw

    def task_jacobian(self, q) -> np.ndarray:
        """J_b(S_1 q) of (15), 8x8: V_leg = J_b S_1 qdot."""
        return self.task_kinematics(q)[0]

    def ankle_positions(self, q) -> np.ndarray:
        """Ankle points in the body frame, rows = (left, right)."""
        return self.task_kinematics(q)[1].reshape(2, 3)

    def foot_yaw(self, q) -> np.ndarray:
        """Yaw of each ankle frame in the body frame (left, right)."""
        return self.task_kinematics(q)[2]

    def sole_rotations(self, q) -> np.ndarray:
        qp = self.to_pin(as_vector("q", q, N_Q))
        pin.framesForwardKinematics(self.model, self.data, qp)
        return np.array([self.data.oMf[f].rotation.copy() for f in self.sole_frames])

    def extended_inverse_jacobian(self, q) -> np.ndarray:
        """J_E(q) = diag(J_b^{-1}, I_4) of (17)."""
        JE = np.eye(N_Q)
        JE[:8, :8] = np.linalg.inv(self.task_jacobian(q))
        return JE

    def joint_velocity(self, q, Vh) -> np.ndarray:
        """qdot = J_E(q) V_h (17)."""
        Jb = self.task_jacobian(q)
        Vh = _shaped("V_h", Vh)
        out = np.empty(N_Q)
        kern.solve_task(Jb, Vh, out)
        out[8:] = Vh[8:]
        return out

    def hybrid_velocity(self, q, qdot) -> np.ndarray:
        """V_h = J_E^{-1} qdot = [J_b S_1 qdot; qdot_red]."""
        qdot = as_vector("qdot", qdot, N_Q)
        return np.concatenate([self.task_jacobian(q) @ qdot[:8], qdot[8:]])

    def _bias_accel(self, qp, vp, ap) -> np.ndarray:
        """Classical ankle accelerations [a_L (3), dw_Lz, a_R (3), dw_Rz] by Pinocchio (pin order)."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, qp, vp, ap)
        aL = pin.getFrameClassicalAcceleration(model, data, self.ankle_frames[0], self._lwa).vector
        aR = pin.getFrameClassicalAcceleration(model, data, self.ankle_frames[1], self._lwa).vector
        return np.concatenate([aL[:3], aL[5:], aR[:3], aR[5:]])

    def ankle_acceleration(self, q, qdot, qddot) -> np.ndarray:
        """[a_L (3), dw_Lz, a_R (3), dw_Rz] = J_b qddot_t + dJ_b/dt qdot_t (compiled kernel)."""
        q, qdot, qddot = _shaped("q", q), _shaped("qdot", qdot), _shaped("qddot", qddot)
        O, A, ank, yaw = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6), np.empty(2)
        kern.task_kinematics(q, self.leg_geometry, np.empty((8, 8)), ank, yaw, O, A)
        out = np.empty(8)
        kern.ankle_acceleration(O, A, ank, qdot, qddot, out)
        return out

    def jacobian_dot_times(self, q, qdot) -> np.ndarray:
        """dJ_b/dt S_1 qdot (the velocity-product part of dV_leg/dt)."""
        return self.ankle_acceleration(q, qdot, self._zeros)

    # ------------------------------------------------------------------ locomotion map (16), (51)
    def stance_weights(self, ankles: np.ndarray):
        """(w_L, w_R) and dw_L/d(z_R - z_L): lower ankle = stance, smooth switch of width eps.

        `ankles` = [p_L (3), p_R (3)] in the body frame."""
        return kern.stance_weights(_shaped("ankles", ankles, 6), self.params.stance_switch_width)

    def locomotion_map(self, phi: float, q) -> np.ndarray:
        """G(S_2 X_R, q) of (16)/(20), 3x8: dX_R = G V_leg."""
        return self._G(float(phi), self.task_kinematics(q)[1])

    def _G(self, phi: float, ankles: np.ndarray) -> np.ndarray:
        G = np.empty((3, 8))
        kern.locomotion_map(float(phi), _shaped("ankles", ankles, 6), self.params.stance_switch_width, G)
        return G

    def locomotion_right_inverse(self, phi: float, q) -> np.ndarray:
        """G^dagger = G^T (G G^T)^{-1} (51): G G^dagger = I_3."""
        G = self.locomotion_map(phi, q)
        return G.T @ np.linalg.inv(G @ G.T)

    # ------------------------------------------------------------------ agent form (24), (26)
    def _split(self, X):
        x = as_vector("X_j", X, N_STATE)
        return x, x[0:12], x[12:15], x[15:27]

    def f(self, X) -> np.ndarray:
        """f_j(X_j) of (26): [J_E V_h; G S_1 V_h; J_E^{-1}(-M^{-1} H - dJ_E V_h)]."""
        return self._flow(as_vector("X_j", X, N_STATE), None)

    def _flow(self, x: np.ndarray, U) -> np.ndarray:
        """f_j + g_j U at checked x, U (None = zero torque): one compiled call (kinematics (16)-(18),
        qddot = M^{-1}(U - friction qdot + stop torques (N53) - H) by the per-leg CRBA/RNEA, ankle
        accelerations)."""
        out = np.empty(N_STATE)
        kern.agent_flow(x, self._zeros if U is None else U, self.friction, self.stops, self.leg_geometry,
                        self.params.stance_switch_width, self.leg_dynamics, out)
        return out

    def g(self, X) -> np.ndarray:
        """g_j(X_j) of (26), 27x12: [0; 0; J_E^{-1} M_R^{-1}]."""
        _, q, _, _ = self._split(X)
        qp = self.to_pin(q)
        Jb = self._kinematics(qp)
        Minv = pin.computeMinverse(self.model, self.data, qp)
        Minv = self.matrix_to_paper(np.triu(Minv) + np.triu(Minv, 1).T)
        out = np.zeros((N_STATE, N_U))
        out[15:23] = Jb @ Minv[:8]
        out[23:27] = Minv[8:]
        return out

    def dynamics(self, X, U, v=None) -> np.ndarray:
        """dX_j/dt = f_j + g_j U + v (26), without coupling (added by the simulator)."""
        xd = self._flow(as_vector("X_j", X, N_STATE), as_vector("U", U, N_U))
        if v is not None:
            xd += as_vector("v", v, N_STATE)
        return xd

    def rk4_step(self, X, U, w, h: float, substeps: int) -> np.ndarray:
        """The plant simulator's integration of (26) over one control period: `substeps` classical
        RK4 steps of size h of dX_j/dt = f_j + g_j U + w with torque U and exogenous term w (27)
        held, in one compiled call; the same as RK4 over `dynamics`.  A non-finite input or state
        raises ValueError / FloatingPointError, J_b singular LinAlgError (PlantSimulator.advance
        marks the agent failed)."""
        X, U, w = _shaped("X_j", X, N_STATE), _shaped("U", U, N_U), _shaped("w", w, N_STATE)
        out = np.empty(N_STATE)
        if kern.rk4_step(X, U, w, float(h), int(substeps), self.friction, self.stops, self.leg_geometry,
                         self.params.stance_switch_width, self.leg_dynamics, out):
            return out
        for name, value in (("X_j", X), ("U", U), ("w", w)):
            as_vector(name, value, value.shape[0])
        raise FloatingPointError("state became non-finite")

    def inverse_dynamics(self, Vh_dot_d, Vh, q) -> np.ndarray:
        """ID_R of (22): M (dJ_E V_h + J_E dV_hd) + H(q, J_E V_h), evaluated by RNEA."""
        a_d, Vh, q = _shaped("Vdot_hd", Vh_dot_d), _shaped("V_h", Vh), _shaped("q", q)
        qdot, qdd = np.empty(N_Q), np.empty(N_Q)
        kern.computed_torque_kinematics(q, Vh, a_d, self.leg_geometry, qdot, qdd)   # (17), (18)
        return _finite_or_raise(self.joint_torque(q, qdot, qdd), (("Vdot_hd", a_d), ("V_h", Vh), ("q", q)))

    def joint_torque(self, q, qdot, qddot) -> np.ndarray:
        """tau = M_R qddot + H_R(q, qdot) (14) by RNEA, this parameter set's friction included;
        arguments already checked (the control loop's path)."""
        vp = qdot[PAPER_OF_PIN]
        tau = pin.rnea(self.model, self.data, q[PAPER_OF_PIN], vp, qddot[PAPER_OF_PIN])
        if self.friction:
            tau += self.friction * vp
        return tau[PIN_OF_PAPER]

    # ------------------------------------------------------------------ analytic Jacobian of f_j
    def jacobian_f(self, X) -> np.ndarray:
        """d f_j / d X_j (27x27) from Pinocchio's analytic kinematics and ABA derivatives."""
        _, q, XR, Vh = self._split(X)
        model, data = self.model, self.data
        qp = self.to_pin(q)
        Jb = self._kinematics(qp)
        Jb_inv = np.linalg.inv(Jb)
        Jframes = [pin.getFrameJacobian(model, data, fid, self._lwa).copy() for fid in self.ankle_frames]
        ankles = self._ankles()
        qdot = np.r_[Jb_inv @ Vh[:8], Vh[8:]]
        vp = self.to_pin(qdot)
        tau = -self.friction * vp
        pin.computeABADerivatives(model, data, qp, vp, tau)
        ddq_dq = self.matrix_to_paper(data.ddq_dq.copy())
        Minv = data.Minv.copy()
        Minv = self.matrix_to_paper(np.triu(Minv) + np.triu(Minv, 1).T)
        ddq_dv = self.matrix_to_paper(data.ddq_dv.copy()) - self.friction * Minv
        ap = pin.aba(model, data, qp, vp, tau)
        pin.computeForwardKinematicsDerivatives(model, data, qp, vp, ap)
        N, Aq, Av, Aa = self._ankle_frame_derivatives(Jframes)
        JE = np.eye(N_Q)
        JE[:8, :8] = Jb_inv
        Dq = np.zeros((N_Q, N_Q))
        Dq[:8] = -Jb_inv @ N                       # d qdot / d q at fixed V_h
        qdd_q = ddq_dq + ddq_dv @ Dq               # total d qddot / d q
        qdd_V = ddq_dv @ JE                        # d qddot / d V_h
        A = np.zeros((N_STATE, N_STATE))
        A[0:12, 0:12] = Dq
        A[0:12, 15:27] = JE
        # locomotion rows
        phi = XR[2]
        G = self._G(phi, ankles)
        Vleg = Vh[:8]
        c, s = math.cos(phi), math.sin(phi)
        R, dR = np.array([[c, -s], [s, c]]), np.array([[-s, -c], [c, -s]])
        wl, wr, dwl = self.stance_weights(ankles)
        w = (wl, wr)
        dG_dphi = np.zeros(3)
        dX_dq = np.zeros((3, N_Q))
        dz = np.zeros(N_Q)                          # d(z_R - z_L)/dq
        dz[TASK_COLS[1]] += Jb[6, TASK_COLS[1]]
        dz[TASK_COLS[0]] -= Jb[2, TASK_COLS[0]]
        for leg in range(2):
            v_l, wz = Vleg[4 * leg:4 * leg + 2], Vleg[4 * leg + 3]
            r = ankles[3 * leg:3 * leg + 3]
            perp = np.array([-r[1], r[0]])
            u = np.r_[R @ (-v_l + wz * perp), -wz]
            sign = 1.0 if leg == 0 else -1.0
            dX_dq += np.outer(u, sign * dwl * dz)
            dr = np.zeros((2, N_Q))                 # d r_xy / dq
            dr[:, TASK_COLS[leg]] = Jb[4 * leg:4 * leg + 2, TASK_COLS[leg]]
            dX_dq[0:2] += w[leg] * wz * (R @ np.vstack([-dr[1], dr[0]]))
            dG_dphi[0:2] += w[leg] * (dR @ (-v_l + wz * perp))
        A[12:15, 0:12] = dX_dq
        A[12:15, 14] = dG_dphi
        A[12:15, 15:23] = G
        # acceleration rows
        A[15:23, 0:12] = Aq + Av @ Dq + Aa @ qdd_q
        A[15:23, 15:27] = Av @ JE + Aa @ qdd_V
        A[23:27, 0:12] = qdd_q[8:]
        A[23:27, 15:27] = qdd_V[8:]
        return A

    def _ankle_frame_derivatives(self, Jframes) -> tuple:
        """(N, Aq, Av, Aa), each (8, N_Q) in paper columns, of the ankle task rows (J_b of (15)):
        d(J_b qdot)/dq at fixed qdot and d(classical ankle acceleration)/d(q, qdot, qddot), from the
        kinematics derivatives Pinocchio holds in self.data (computeForwardKinematicsDerivatives).

        Pinocchio's LOCAL_WORLD_ALIGNED partials omit the rotation of the expression frame about the
        moving point: d v_lin/dq = v_dq + [w]x J_lin, and for the classical acceleration
        a_c = a_lin + w x v_lin the terms below (checked against central differences in
        tests/test_biped.py).
        """
        model, data = self.model, self.data
        N = np.zeros((8, N_Q))          # d(J_b qdot_t)/dq at fixed qdot
        Aq = np.zeros((8, N_Q))         # d(classical accel)/dq  (fixed qdot, qddot)
        Av = np.zeros((8, N_Q))         # d/dqdot
        Aa = np.zeros((8, N_Q))         # d/dqddot
        for leg, fid in enumerate(self.ankle_frames):
            v_dq, a_dq, a_dv, a_da = pin.getFrameAccelerationDerivatives(model, data, fid, self._lwa)
            vel = pin.getFrameVelocity(model, data, fid, self._lwa)
            acc = pin.getFrameAcceleration(model, data, fid, self._lwa)
            J = Jframes[leg]
            skew_w, skew_v = pin.skew(vel.angular), pin.skew(vel.linear)
            vlin_dq = v_dq[:3] + skew_w @ J[:3]
            cl_dq = a_dq[:3] + pin.skew(acc.angular) @ J[:3] + skew_w @ vlin_dq - skew_v @ v_dq[3:]
            cl_dv = a_dv[:3] + skew_w @ J[:3] - skew_v @ J[3:]
            rows = slice(4 * leg, 4 * leg + 4)
            N[rows] = np.vstack([vlin_dq, v_dq[5:6]])[:, PIN_OF_PAPER]
            Aq[rows] = np.vstack([cl_dq, a_dq[5:6]])[:, PIN_OF_PAPER]
            Av[rows] = np.vstack([cl_dv, a_dv[5:6]])[:, PIN_OF_PAPER]
            Aa[rows] = a_da[_ROWS][:, PIN_OF_PAPER]
        return N, Aq, Av, Aa
