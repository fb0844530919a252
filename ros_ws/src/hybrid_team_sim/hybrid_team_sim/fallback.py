"""The safe input an agent gets once its controller is lost (failure.fallback: safe_input; NOTES N39).

What a robot's own low-level firmware would do when its formation controller stops answering,
computed from the agent's measured state with the nominal models (not the true plant the
simulator integrates):

* leader (tractor-trailer): brake to standstill, V_dot_d = -brake_rate * V_t, through the inverse
  dynamics ID_t of (13);
* follower (biped): hold the standing posture q* (N15), qddot_d = wn^2 (q* - q) - 2 zeta wn qdot,
  through tau = M_R qddot_d + H_R of (14) (qdot = J_E V_h, (17)); wn = 12 rad/s leaves 0.03 rad
  of posture error against the true plant's +-10 % masses (0 with the true model; 0.13 at 6 rad/s).
"""
from __future__ import annotations

import numpy as np

from hybrid_team_control.models.roles import LEADER


class SafeInput:
    def __init__(self, brake_rate: float = 2.0, posture_frequency: float = 12.0, damping_ratio: float = 1.0):
        self.brake_rate = float(brake_rate)                 # 1/s
        self.wn, self.zeta = float(posture_frequency), float(damping_ratio)   # rad/s, -
        self._leader = self._follower = None                 # built on first use

    def _models(self):
        if self._leader is None:
            from hybrid_team_control.models.biped import Biped
            from hybrid_team_control.models.params import load_biped, load_tractor_trailer
            from hybrid_team_control.models.tractor_trailer import TractorTrailer
            self._leader = TractorTrailer(load_tractor_trailer(true_plant=False))
            self._follower = Biped(load_biped(true_plant=False))
        return self._leader, self._follower

    def torque(self, role: str, X) -> np.ndarray:
        """The safe torque for an agent of `role` in state X (finite: a state the models cannot
        evaluate gives zero torque)."""
        leader, follower = self._models()
        X = np.asarray(X, float)
        try:
            if role == LEADER:
                V = X[4:6]
                tau = leader.inverse_dynamics(-self.brake_rate * V, V, X[:4])
            else:
                q, Vh = X[:12], X[15:27]
                qdot = follower.joint_velocity(q, Vh)
                q_star = follower.params.standing_posture
                qdd = self.wn ** 2 * (q_star - q) - 2.0 * self.zeta * self.wn * qdot
                tau = follower.joint_torque(q, qdot, qdd)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError):
            return np.zeros(2 if role == LEADER else 12)
        tau = np.asarray(tau, float)
        return tau if np.all(np.isfinite(tau)) else np.zeros_like(tau)
