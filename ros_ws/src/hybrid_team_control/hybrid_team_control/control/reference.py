"""Reference models (27)/(28), ideal trajectories (29)/(30) and obstacle detours, Section IV.

Layouts (both in R^9):

    leader   (27)  [x_1, y_1, phi_1, phi_0, v_0, dphi_0, dphi_1, dv_0, ddphi_0]
                   trailer point P1, trailer heading, tractor heading, tractor speed, tractor yaw
                   rate, trailer yaw rate, tractor acceleration, tractor yaw acceleration
    follower (28)  [x, y, phi, dx, dy, dphi, ddx, ddy, ddphi]   planar pose and two derivatives

Decisions (the paper leaves them open):

* r_{0,1}(t) is built from a smooth tractor path P0(t) (axle midpoint): a C4 curve C(u) (quintic
  spline through waypoints, or a sine) travelled with a C2 speed profile v_0(t) that starts and
  ends at rest (quintic smoothstep ramps).  phi_0 is the tangent direction of C, so it is defined
  at rest too; the trailer heading integrates dphi_1/dt = v_0 sin(phi_0 - phi_1)/d (the third row
  of J_t (7)) from phi_1(0) = phi_0(0).  Everything else (rates, accelerations, P1 = P0 - d e_1
  and its derivatives) is analytic in u(t), phi_1(t), which are integrated once (DOP853,
  rtol 1e-10) and interpolated by cubic Hermite splines with their exact derivatives.
* Mission time: the tractor stops smoothly at the end of the path or at `duration`, whichever
  comes first (t_end).  Before 0 and after t_end the pose is held with zero velocity (exactly
  consistent: speed and its first two derivatives vanish at both ends).
* (29) adds d_{0,i} to the leader layout's positions only ([dx, dy, 0, ...]), as the paper does,
  while d_{0,i} is constant in the world frame.  Where it moves, leader i's reference is the
  tractor-trailer motion of the shifted trailer point P1 + d_{0,i} (headings, speed and rates from
  J_t (7); leader offsets change along a C4 profile; a change that would reverse it is refused;
  design/NOTES.md N54).
* (30) r_{j,i} = r_{0,i} + d_{j,i} mixes the two layouts; we read r_{0,i} for a follower as the
  planar motion of leader i's trailer point P1 with heading phi_1 (follower layout, velocity and
  acceleration included, leader offset d_{0,i} with its derivatives).  P1 is where the leader's
  tracking error (32) is measured, it is the point whose motion is smooth along the whole
  trajectory (the trailer filters the tractor's turns), and followers walking behind/beside a
  tractor-trailer should keep their distance to the trailer, not the tractor.
* Offsets are world-frame and additive as in (29)/(30); `frame: leader` rotates them by phi_1.
* Obstacles are avoided by followers only ("followers plan their trajectories beforehand"): a
  smooth radial bump offset (plan_detour) is added to the follower's r_{j,i}.
* Every broadcast offset (FormationPlan.offsets) is a 9-vector in the recipient's layout: leaders
  add theirs to r_{0,1}, followers to the trailer-point motion of r_{0,1} (d_{0,i} + d_{j,i} +
  detour), so a follower needs only r_{0,1} and its offset (trailer_planar_from_leader).
* Config errors are ValueErrors naming the key path (list indices 0-based); times, lengths in SI.
"""
from __future__ import annotations

# The implementation is split along these seams; this module keeps the names callers import:
#   plan_utils         config checks naming the key path, smoothstep, time-argument helpers
#   layouts            N_R, the layouts (27)/(28), offsets in them (29)/(30), trailer_planar_from_leader
#   reference_model    ReferenceModel (27)/(28)
#   curves             PlanarCurve, SplineCurve, SineCurve (the path of P0)
#   leader_trajectory  LeaderTrajectory r_{0,1}(t) (27) and its leader_path config
#   offsets            OffsetSchedule d(t) of (29)/(30) from keyframes
#   detours            Obstacle, Detour, plan_detour (followers' obstacle avoidance)
#   formation          FormationPlan (29)/(30)
from .curves import PlanarCurve, SineCurve, SplineCurve
from .detours import Detour, Obstacle, plan_detour
from .formation import FormationPlan
from .layouts import (FOLLOWER_LAYOUT, LEADER_LAYOUT, N_R, follower_layout_offset, leader_layout_offset,
                      trailer_planar_from_leader)
from .leader_trajectory import LeaderTrajectory
from .offsets import OffsetSchedule
from .plan_utils import smoothstep
from .reference_model import ReferenceModel

__all__ = ["N_R", "LEADER_LAYOUT", "FOLLOWER_LAYOUT", "smoothstep", "ReferenceModel", "leader_layout_offset",
           "follower_layout_offset", "trailer_planar_from_leader", "PlanarCurve", "SplineCurve", "SineCurve",
           "LeaderTrajectory", "OffsetSchedule", "Obstacle", "Detour", "plan_detour", "FormationPlan"]
