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

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import numpy as np

from ..models.biped import S5, Biped, _solve
from ..models.validation import as_vector

# qdot_red that keeps qtilde_red constant (same as error_system.RED_FROM_TASK; no import cycle)
_RED_FROM_TASK = -np.linalg.solve(S5[8:, 8:], S5[8:, :8])
_RED_P = np.linalg.inv(S5[8:, 8:])


def _smoothstep(x: float):
    """Quintic smoothstep on [0, 1] (clamped) and its derivative."""
    if x <= 0.0:
        return 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0
    return x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2


def _window(p: float, ramp: float):
    """Smooth window 0 -> 1 -> 0 on [0, 1] (ramps of width `ramp`) and its derivative in p."""
    a, da = _smoothstep(p / ramp)
    b, db = _smoothstep((1.0 - p) / ramp)
    return a * b, (da * b - a * db) / ramp


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class GaitParams:
    """Gait parameters (SI units); the defaults are the ones measured in design/NOTES.md N22."""
    step_period: float = 0.4          # T_s: time between touchdowns [s] (cycle 2 T_s)
    swing_height: float = 0.02        # h: ankle lift at mid-swing [m] (4 x the stance switch width)
    max_step_length: float = 0.12     # |2 Delta| limit, body-frame foot travel per step [m]
    max_turn_step: float = 0.3        # |2 Delta_psi| limit, foot yaw travel per step [rad]
    double_support: float = 0.2       # d: fraction of T_s with both feet down
    lift_fraction: float = 0.15       # a: part of the swing at each end without horizontal motion
    swing_gain: float = 20.0          # k_sw: swing-foot feedback on x, y, yaw [1/s]
    height_gain: float = 20.0         # k_z: ankle-height feedback (swing and stance) [1/s]
    redundant_gain: float = 2.0       # k_red: qtilde_red -> 0 [1/s]
    feedback_ramp: float = 0.2        # width of the swing feedback window's ramps (fraction of p)
    fd_step: float = 1e-6             # central-difference step of dV_hd/dt [s]

    def __post_init__(self):
        def check(name, ok):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
                raise ValueError(f"gait.{name}: invalid value {v!r}")
        for name in ("step_period", "max_step_length", "max_turn_step", "fd_step"):
            check(name, lambda v: v > 0)
        for name in ("swing_height", "swing_gain", "height_gain", "redundant_gain"):
            check(name, lambda v: v >= 0)
        check("double_support", lambda v: 0 <= v < 1)
        check("lift_fraction", lambda v: 0 <= v < 0.5)
        check("feedback_ramp", lambda v: 0 < v <= 0.5)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None, where: str = "gait") -> "GaitParams":
        cfg = {} if cfg is None else cfg
        if not isinstance(cfg, Mapping):
            raise ValueError(f"{where}: expected a mapping")
        known = {f.name for f in fields(cls)}
        for k in cfg:
            if k not in known:
                raise ValueError(f"{where}.{k}: unknown key (allowed: {sorted(known)})")
        return cls(**{k: float(v) for k, v in cfg.items()})

    def as_dict(self) -> dict:
        return asdict(self)


class Gait:
    """Periodic stepping gait of the biped follower (see the module docstring)."""

    def __init__(self, model: Biped | None = None, params: GaitParams | None = None, **overrides):
        self.model = model if model is not None else Biped()
        if params is None:
            params = GaitParams(**overrides)
        elif overrides:
            params = GaitParams(**{**params.as_dict(), **overrides})
        self.params = params
        self.q_star = self.model.params.standing_posture.copy()
        self.r0 = self.model.ankle_positions(self.q_star).copy()        # (2, 3) nominal ankles
        self.psi0 = np.array([self._foot_yaw(leg) for leg in (0, 1)])   # after that FK
        self._perp0 = np.array([[-r[1], r[0]] for r in self.r0])         # z x r0 (xy)

    # ------------------------------------------------------------------ phase
    def phase(self, t: float, branch=None):
        """(swing leg or None, swing progress p, half-cycle phase sigma in [0, 1)).

        Leg 0 = left, 1 = right; None during double support.  `branch` = (k, swinging) pins the
        half cycle k and the sub-phase, so that the derivative is taken within one piece of the
        piecewise plan (p may then leave [0, 1] by the finite-difference step; the profiles clamp)."""
        p = self.params
        s = float(t) / p.step_period
        if branch is None:
            k = math.floor(s)
            swinging = s - k >= p.double_support
        else:
            k, swinging = branch
        sigma = s - k
        if not swinging:
            return None, 0.0, sigma
        return int(k % 2), (sigma - p.double_support) / (1.0 - p.double_support), sigma

    def branch(self, t: float):
        """(half cycle k, swinging) at t: the piece of the plan that is active."""
        s = float(t) / self.params.step_period
        k = math.floor(s)
        return k, s - k >= self.params.double_support

    # ------------------------------------------------------------------ plan
    def _foot_yaw(self, leg: int) -> float:
        R = self.model.data.oMf[self.model.ankle_frames[leg]].rotation
        return math.atan2(R[1, 0], R[0, 0])

    def _steps(self, phi: float, xd_dot):
        """Body-frame command v_b, w; per leg the sweep velocity u_l and half step Delta_l; Delta_psi."""
        p = self.params
        c, s = math.cos(phi), math.sin(phi)
        vx, vy, w = c * xd_dot[0] + s * xd_dot[1], -s * xd_dot[0] + c * xd_dot[1], float(xd_dot[2])
        half_stance = 0.5 * (1.0 + p.double_support) * p.step_period
        half_max = 0.5 * p.max_step_length
        u, delta = [], []
        for leg in (0, 1):
            ux, uy = vx + w * self._perp0[leg, 0], vy + w * self._perp0[leg, 1]
            dx, dy = half_stance * ux, half_stance * uy
            n = math.hypot(dx, dy)
            if n > half_max:
                dx, dy = dx * half_max / n, dy * half_max / n
            u.append((ux, uy))
            delta.append((dx, dy))
        half_turn = 0.5 * p.max_turn_step
        dpsi = min(max(half_stance * w, -half_turn), half_turn)
        return vx, vy, w, u, delta, dpsi

    def swing_plan(self, t: float, phi: float, xd_dot, branch=None) -> dict | None:
        """Planned body-frame pose of the swing ankle at t: position (3), yaw, their rates, the
        sweep velocity u, the feedback window W and the leg; None during double support."""
        leg, prog, _ = self.phase(t, branch)
        if leg is None:
            return None
        return self._swing(leg, prog, self._steps(float(phi), xd_dot))

    def _swing(self, leg: int, prog: float, steps) -> dict:
        p = self.params
        _, _, w, u, delta, dpsi = steps
        (ux, uy), (dx, dy) = u[leg], delta[leg]
        T_sw = (1.0 - p.double_support) * p.step_period
        tau = prog * T_sw
        a = p.lift_fraction
        S, dS = _smoothstep((prog - a) / (1.0 - 2.0 * a))
        dS_dt = dS / ((1.0 - 2.0 * a) * T_sw)
        sx, sy = 2.0 * dx + ux * T_sw, 2.0 * dy + uy * T_sw
        Z, dZ = self._lift(prog)
        r0 = self.r0[leg]
        pos = (r0[0] - dx - ux * tau + sx * S, r0[1] - dy - uy * tau + sy * S, r0[2] + p.swing_height * Z)
        vel = (-ux + sx * dS_dt, -uy + sy * dS_dt, p.swing_height * dZ / T_sw)
        span_psi = 2.0 * dpsi + w * T_sw
        yaw = self.psi0[leg] - dpsi - w * tau + span_psi * S
        yaw_rate = -w + span_psi * dS_dt
        W, _ = _window(prog, p.feedback_ramp)
        return {"leg": leg, "progress": prog, "position": np.array(pos), "velocity": np.array(vel),
                "sweep": np.array(u[leg]), "yaw": yaw, "yaw_rate": yaw_rate, "window": W}

    @staticmethod
    def _lift(prog: float):
        """Plateau lift profile Z(p) in [0, 1]: rise on [0, 0.3], hold, fall on [0.7, 1]; dZ/dp."""
        up, dup = _smoothstep(prog / 0.3)
        down, ddown = _smoothstep((1.0 - prog) / 0.3)
        return up * down, (dup * down - up * ddown) / 0.3

    def hybrid_velocity(self, t: float, q: np.ndarray, phi: float, xd_dot: np.ndarray, branch=None) -> np.ndarray:
        """V_hd(t, q, phi_R, xdot_d) (12): the gait's desired hybrid velocity."""
        m, p = self.model, self.params
        Jb = m._kinematics(m.to_pin(q))                   # also places the frames (data.oMf)
        ank = m._ankles()
        G = m._G(phi, ank)
        steps = self._steps(phi, xd_dot)
        vx, vy, w = steps[:3]
        swing, prog, _ = self.phase(t, branch)
        V = np.empty(8)
        for leg in (0, 1):
            rx, ry, rz = ank[3 * leg], ank[3 * leg + 1], ank[3 * leg + 2]
            # rigid stance sweep at the actual ankle: the foot stays put in the world (16)
            sweep_x, sweep_y = -(vx - w * ry), -(vy + w * rx)
            if leg == swing:
                plan = self._swing(leg, prog, steps)
                k = p.swing_gain * plan["window"]
                pos, vel, u = plan["position"], plan["velocity"], plan["sweep"]
                # feed-forward: the plan's swing motion relative to its nominal sweep -u, on top of
                # the actual rigid sweep (as for a stance foot): V_hd is continuous at lift-off and
                # touchdown; the feedback takes up the difference between r and r0
                V[4 * leg:4 * leg + 4] = (
                    sweep_x + vel[0] + u[0] + k * (pos[0] - rx),
                    sweep_y + vel[1] + u[1] + k * (pos[1] - ry),
                    vel[2] + p.height_gain * (pos[2] - rz),
                    plan["yaw_rate"] + k * _wrap(plan["yaw"] - self._foot_yaw(leg)))
            else:
                V[4 * leg:4 * leg + 4] = (sweep_x, sweep_y, p.height_gain * (self.r0[leg, 2] - rz), -w)
        # through the null space of G: G V_leg,d = xdot_d exactly (16)
        V_leg = V + G.T @ _solve(G @ G.T, xd_dot - G @ V)
        qt_dot = _solve(Jb, V_leg)
        q_red = S5[8:] @ (q - self.q_star)
        out = np.empty(12)
        out[:8] = V_leg
        out[8:] = _RED_FROM_TASK @ qt_dot - p.redundant_gain * (_RED_P @ q_red)
        return out

    def desired_hybrid_velocity(self, t: float, q, phi_R: float, V_h, X_r):
        """(V_hd, dV_hd/dt) at time t and state (q, phi_R, V_h), reference-model state X_r (28).

        dV_hd/dt is the derivative along the current motion: qdot = J_E V_h, phidot_R from G V_leg,
        xddot_d = X_r[6:9] (the reference state's consistent acceleration, N14/N16)."""
        q = as_vector("q", q, 12)
        V_h = as_vector("V_h", V_h, 12)
        X_r = as_vector("X_r", X_r, 9)
        phi = float(phi_R)
        t = float(t)
        m = self.model
        qdot = m.joint_velocity(q, V_h)
        phidot = float((m.locomotion_map(phi, q) @ V_h[:8])[2])
        xd, xdd = X_r[3:6], X_r[6:9]
        br = self.branch(t)
        Vhd = self.hybrid_velocity(t, q, phi, xd, br)
        h = self.params.fd_step
        Vp = self.hybrid_velocity(t + h, q + h * qdot, phi + h * phidot, xd + h * xdd, br)
        Vm = self.hybrid_velocity(t - h, q - h * qdot, phi - h * phidot, xd - h * xdd, br)
        return Vhd, (Vp - Vm) / (2.0 * h)
