"""Follower locomotion layer: a periodic gait that generates the desired hybrid velocity (50)-(51).

Without a gait the desired hybrid velocity V_hd = [G^dagger Xdot_d; redundant joints] asks both
ankles to move opposite to the body for as long as the body advances: the legs drift until J_b is
singular (design/NOTES.md, N11, N22).  The gait keeps them bounded: one foot at a time leaves the
ground, swings forward in the body frame and lands where the body will carry it back under the hip.

Everything is a pure function of time and state (no memory): the controller stays restartable and
deterministic.

* Phase.  The gait cycle has period 2 T_s (T_s = `step_period`, the time between touchdowns).  Half
  cycle k = floor(t / T_s) swings the left leg for even k and the right leg for odd k; within a half
  cycle sigma = t / T_s - k, both feet stand for sigma < `double_support` (= d), then the swing leg
  moves with swing progress p = (sigma - d) / (1 - d) in [0, 1) over T_sw = (1 - d) T_s.  Each foot
  is on the ground for (1 + d) T_s per cycle.
* Stance feet.  A foot on the ground moves, in the body frame, opposite to the commanded body
  motion: V_l = [-(v_b + w z x r_l); k_z (z_0 - z_l); -w] with v_b = Gamma(phi_R) xdot_d, w = phidot_d
  and r_l the ankle's current body-frame position (exact rigid-body stance, (16)); the vertical
  component (not seen by G) holds the ankle at its standing height z_0.
* Swing foot.  With u_l = v_b + w z x r0_l the sweep velocity of a stance foot at its nominal
  position r0_l (the standing posture q*), a steady stance lasts (1 + d) T_s and sweeps the foot by
  2 Delta_l, Delta_l = u_l (1 + d) T_s / 2 (Raibert-like: land Delta_l ahead of the hip so the body
  carries the foot symmetrically under it), clipped to |2 Delta_l| <= `max_step_length`.  The swing
  trajectory in the body frame is

      r_xy(tau) = r0 - Delta - u tau + (2 Delta + u T_sw) S(p_h),     z(tau) = z_0 + h Z(p),
      psi(tau)  = -Delta_psi - w tau + (2 Delta_psi + w T_sw) S(p_h),   Delta_psi = w (1 + d) T_s / 2,

  S the quintic smoothstep, p_h = (p - a) / (1 - 2a) (a = `lift_fraction`: lift first, then move,
  then land), Z a plateau profile (rise on [0, 0.3], fall on [0.7, 1]).  It starts and ends with the
  stance sweep velocity -u (the foot does not move in the world at lift-off and touchdown) and at the
  nominal lift-off / touchdown points.  Its velocity is the feed-forward; a feedback term
  k_sw W(p) (plan - actual) on x, y and the foot yaw psi (W: smooth 0 -> 1 -> 0 window, so V_hd is
  continuous at lift-off and touchdown) and k_z (z_plan - z) pull the foot onto the plan.
* Body motion.  The planned leg velocities V_plan of both feet go through the null space of G:

      V_leg,d = V_plan + G^dagger (Xdot_d - G V_plan) = G^dagger Xdot_d + (I - G^dagger G) V_plan,

  with the model's own G(phi_R, q) (smooth stance weights on the actual ankle heights), so
  G V_leg,d = Xdot_d exactly whatever the weights are: the swing motion does not disturb the body.
* Commanded body motion.  The body is walked at xdot_c = xdot_d - k_x (X_R - X_d) (heading error
  wrapped, k_x = `position_gain`), not at xdot_d alone: the stepping realises a velocity, and
  without the correction the position error under a constant load (the true plant's +-10 %
  masses, friction) is left to the PDC law's weak position feedback (N29).  Xdot_d above means
  xdot_c.
* Redundant joints keep the soles parallel to the torso: qdot_red = RED_FROM_TASK J_b^{-1} V_leg,d
  - k_red P qtilde_red (d/dt qtilde_red = -k_red qtilde_red), P = S5[8:, 8:]^{-1}.
* Standing still (xdot_d = 0): the gait steps in place (u = 0, Delta = 0); that keeps re-centring the
  feet under the hips and needs no mode switch.
* dV_hd/dt is the directional derivative of V_hd(t, q, phi_R, xdot_d) along the current motion
  (1, qdot = J_E V_h, phidot_R = (G V_leg)_3, xddot_d = X_r[6:9]), by a central difference: it is
  consistent with V_hd by construction (tested by finite differences along a simulated motion).
  The difference is taken within the active piece of the plan (`branch`), and V_hd is exactly
  continuous where the pieces meet (the swing feed-forward rides on the actual rigid sweep; W, S'
  and Z' vanish at the ends): a jump differenced over 2e-6 s would be a torque spike.
* The feedback must act on V_h - V_hd, not on V_h (FollowerErrorSystem.feedback_state, N22): the
  gain's -25..-54 1/s on V_leg would otherwise stop the swing.
"""
from __future__ import annotations

import numpy as np

from ..models.biped import S5, Biped
from ..models.validation import as_vector
from . import gait_kernels as gk
from .gait_params import GaitParams  # noqa: F401  (re-exported: the scenario reads it without the gait)

# qdot_red that keeps qtilde_red constant (same as error_system.RED_FROM_TASK; no import cycle)
_RED_FROM_TASK = -np.linalg.solve(S5[8:, 8:], S5[8:, :8])
_RED_P = np.linalg.inv(S5[8:, 8:])


class Gait:
    """Periodic stepping gait of the biped follower (see the module docstring); the computation is
    compiled (design/gait_kernels.py)."""

    def __init__(self, model: Biped | None = None, params: GaitParams | None = None, **overrides):
        self.model = model if model is not None else Biped()
        if params is None:
            params = GaitParams(**overrides)
        elif overrides:
            params = GaitParams(**{**params.as_dict(), **overrides})
        self.params = params
        m = self.model
        self.q_star = m.params.standing_posture.copy()
        self.r0 = m.ankle_positions(self.q_star).copy()                 # (2, 3) nominal ankles
        self.psi0 = m.foot_yaw(self.q_star)                              # nominal foot yaw (2)
        self._perp0 = np.array([[-r[1], r[0]] for r in self.r0])         # z x r0 (xy)
        gp = np.array([getattr(params, f) for f in gk.GP_FIELDS], dtype=float)
        # the constants tuple every kernel takes (gait_kernels.hybrid_velocity)
        self.constants = (gp, m.leg_geometry, float(m.params.stance_switch_width), self.r0, self.psi0,
                          self._perp0, self.q_star, np.ascontiguousarray(S5[8:]), _RED_FROM_TASK, _RED_P)

    # ------------------------------------------------------------------ phase
    def phase(self, t: float, branch=None):
        """(swing leg or None, swing progress p, half-cycle phase sigma in [0, 1)).

        Leg 0 = left, 1 = right; None during double support.  `branch` = (k, swinging) pins the
        half cycle k and the sub-phase, so that the derivative is taken within one piece of the
        piecewise plan (p may then leave [0, 1] by the finite-difference step; the profiles clamp)."""
        k, swinging = self.branch(t) if branch is None else branch
        leg, prog = gk.phase(float(t), int(k), bool(swinging), self.constants[0])
        sigma = float(t) / self.params.step_period - k
        return (None if leg < 0 else leg), prog, sigma

    def branch(self, t: float):
        """(half cycle k, swinging) at t: the piece of the plan that is active."""
        k, swinging = gk.branch(float(t), self.constants[0])
        return int(k), bool(swinging)

    # ------------------------------------------------------------------ plan
    def swing_plan(self, t: float, phi: float, xd_dot) -> dict | None:
        """Planned body-frame pose of the swing ankle at t: position (3), yaw, their rates, the
        sweep velocity u, the feedback window W and the leg; None during double support."""
        plan = np.empty(gk.PLAN_SIZE)
        leg = gk.swing_plan(float(t), float(phi), as_vector("xd_dot", xd_dot, 3), self.constants, plan)
        if leg < 0:
            return None
        return {"leg": leg, "progress": self.phase(t)[1], "position": plan[0:3].copy(),
                "velocity": plan[3:6].copy(), "sweep": plan[6:8].copy(), "yaw": float(plan[8]),
                "yaw_rate": float(plan[9]), "window": float(plan[10])}

    def hybrid_velocity(self, t: float, q: np.ndarray, phi: float, xd_dot: np.ndarray, branch=None) -> np.ndarray:
        """V_hd(t, q, phi_R, xdot_d) (12): the gait's desired hybrid velocity."""
        k, swinging = self.branch(t) if branch is None else branch
        out = np.empty(12)
        gk.hybrid_velocity(float(t), as_vector("q", q, 12), float(phi), as_vector("xd_dot", xd_dot, 3),
                           int(k), bool(swinging), self.constants, out)
        return out

    def desired_hybrid_velocity(self, t: float, q, pose, V_h, X_r):
        """(V_hd, dV_hd/dt) at time t and state (q, X_R = pose = [x_R, y_R, phi_R], V_h),
        reference-model state X_r (28).

        The body is walked at xdot_d - k_x (X_R - X_d) (position_gain, N29). dV_hd/dt is the
        derivative along the current motion: qdot = J_E V_h, dX_R/dt = G V_leg, xddot_d = X_r[6:9]
        (the reference state's consistent acceleration, N14/N16)."""
        Vhd, dVhd = np.empty(12), np.empty(12)
        gk.desired_hybrid_velocity(float(t), as_vector("q", q, 12), as_vector("pose", pose, 3),
                                   as_vector("V_h", V_h, 12), as_vector("X_r", X_r, 9), self.constants, Vhd, dVhd)
        return Vhd, dVhd
