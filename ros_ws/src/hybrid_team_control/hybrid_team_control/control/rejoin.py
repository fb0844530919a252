"""A bounded catch-up for a controller that joins a running formation (NOTES N41).

A controller that starts mid-run (respawned after a crash) or hears nothing for a while finds its
agent wherever the failure policy left it: a tractor-trailer braked to standstill, a biped standing
still, metres behind a formation that moved on. Starting the reference model (27)/(28) at the
steady state of the formation's r(t) (Remark 1) then asks for that whole error at once, far outside
the region the gains are certified for. Instead the reference input is r(t) + Δ(t), with Δ taking
the agent's measured pose to the formation's along a quintic smoothstep in finite time T:

    Δ(t) = δ0 σ(τ),  τ = (t - t0)/T,  σ(τ) = 1 - (10τ³ - 15τ⁴ + 6τ⁵),

δ0 = measured pose - r(t0) (heading differences wrapped); Δ, Δ̇, Δ̈ are continuous and vanish at τ = 1.
T is the shortest time whose peak catch-up speed 15|δ0|/(8T) stays within `speed` (positions) and
`yaw_rate` (headings), at least `min_time`. The reference model starts at the steady state of
r(t0) + Δ(t0), i.e. at the measured pose, and is integrated as always.

Follower layout [x, y, phi, dx, dy, dphi, ddx, ddy, ddphi]: Δ on the pose, Δ̇ and Δ̈ on its
derivatives. Leader layout [x1, y1, phi1, phi0, v0, dphi0, dphi1, dv0, ddphi0]: Δ on the trailer
point and both headings, and the catch-up's planar velocity and acceleration along the tractor's
heading on v0 and dv0 (the heading rates are left to the feedback).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..models.validation import positive_scalar
from .angles import wrap_angle


@dataclass(frozen=True)
class RejoinPolicy:
    """How a joining controller catches up (scenario `failure.rejoin_*`)."""
    speed: float = 0.1         # m/s, peak speed of the catch-up relative to the formation
    yaw_rate: float = 0.3      # rad/s, peak heading rate of the catch-up
    min_time: float = 1.0      # s, shortest catch-up
    after_gap: float = 0.5     # s of simulated time without a state: the controller rejoins

    def __post_init__(self):
        for name in ("speed", "yaw_rate", "min_time", "after_gap"):
            positive_scalar(f"rejoin {name}", getattr(self, name))


class CatchUp:
    """Δ(t) of one rejoin, for the reference input of a leader or a follower."""

    def __init__(self, follower: bool, X, r, t0: float, policy: RejoinPolicy):
        if follower:                                  # X_j = [q (12), X_R = (x, y, phi), V_h (12)]
            pose, ref = np.asarray(X[12:15], dtype=float), r[0:3]
            angles = [2]
        else:                                         # X_0 = [x1, y1, phi1, phi0, v, w]
            pose, ref = np.asarray(X[0:4], dtype=float), r[0:4]
            angles = [2, 3]
        d = pose - ref
        d[angles] = wrap_angle(d[angles])
        self.follower, self.delta0, self.t0 = follower, d, float(t0)
        ang = float(np.max(np.abs(d[angles])))
        self.T = max(policy.min_time, 15.0 * self.distance / (8.0 * policy.speed),
                     15.0 * ang / (8.0 * policy.yaw_rate))

    @property
    def distance(self) -> float:
        return float(np.hypot(self.delta0[0], self.delta0[1]))

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.T

    def offset(self, t: float, r) -> np.ndarray:
        """Δ(t) in the agent's reference layout (9), for the formation's reference input r(t);
        zero from t0 + T on."""
        out = np.zeros(9)
        tau = (t - self.t0) / self.T
        if tau >= 1.0:
            return out
        tau = max(tau, 0.0)
        sigma = 1.0 - tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
        d1 = -30.0 * tau * tau * (1.0 - tau) ** 2 / self.T                    # dσ/dt
        d2 = -60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / self.T ** 2      # d²σ/dt²
        d0 = self.delta0
        if self.follower:
            out[0:3], out[3:6], out[6:9] = d0 * sigma, d0 * d1, d0 * d2
        else:
            out[0:4] = d0 * sigma
            # the catch-up's planar velocity and acceleration along the tractor's heading phi0
            phi0 = r[3] + out[3]
            along = d0[0] * math.cos(phi0) + d0[1] * math.sin(phi0)
            out[4], out[7] = along * d1, along * d2
        return out
