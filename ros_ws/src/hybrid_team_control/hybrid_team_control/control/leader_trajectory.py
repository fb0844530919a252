"""The ideal trajectory r_{0,1}(t) of team 1's leader in the leader layout (27): a planar curve
travelled with a C2 speed profile, the trailer heading integrated along it (J_t, (7)), and the
parsing of its `leader_path` config (see reference.py for the decisions)."""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from ..models.validation import positive_scalar
from .curves import PlanarCurve, SineCurve, SplineCurve
from .plan_utils import _J, _check_keys, _out, _scalar_or_rows, smoothstep


class LeaderTrajectory:
    """Ideal trajectory r_{0,1}(t) of team 1's leader (27), kinematically consistent with (6)/(7).

    The tractor axle midpoint P0 travels the curve with speed v0(t): a quintic-smoothstep ramp
    0 -> speed over ramp_time, cruise, and a mirror ramp to rest at t_end = min(path end,
    duration).  u(t) (du/dt = v0/|C'(u)|) and phi1(t) are integrated together and interpolated
    on a grid of step `grid_step`; t outside [0, t_end] holds the end pose at rest.
    Methods accept a scalar t (-> (9,)) or a 1-D array (-> (N, 9)).
    """

    def __init__(self, curve: PlanarCurve, speed, ramp_time, duration, hitch_length,
                 grid_step: float = 0.01, where: str = "leader_path"):
        self.curve = curve
        self.speed = positive_scalar(f"{where}.speed", speed)
        self.ramp_time = positive_scalar(f"{where}.ramp_time", ramp_time)
        self.duration = positive_scalar(f"{where}.duration", duration)
        self.d = positive_scalar("hitch_length", hitch_length)
        grid_step = positive_scalar("grid_step", grid_step)
        self.path_length = curve.arc_length()
        v, Tr = self.speed, self.ramp_time
        if self.path_length < v * Tr:
            raise ValueError(f"{where}: path length {self.path_length:.4g} m is shorter than "
                             f"speed * ramp_time = {v * Tr:.4g} m (no room to speed up and stop)")
        if self.duration < 2.0 * Tr:
            raise ValueError(f"{where}.duration: {self.duration} s is shorter than 2 * ramp_time")
        s_total = min(self.path_length, v * (self.duration - Tr))
        self.t_end = s_total / v + Tr
        n = max(int(math.ceil(self.t_end / grid_step)), 4)
        self.t_grid = np.linspace(0.0, self.t_end, n + 1)
        self._integrate(where)

    # ---- speed profile
    def speed_profile(self, t):
        """(v0, dv0, ddv0) at t (arrays), C2, zero outside [0, t_end]."""
        t = np.asarray(t, dtype=np.float64)
        v, Tr, te = self.speed, self.ramp_time, self.t_end
        su, su1, su2 = smoothstep(t / Tr)
        sd, sd1, sd2 = smoothstep((te - t) / Tr)
        # product of the two ramps: exact in each ramp (they never overlap since t_end >= 2 Tr)
        return (v * su * sd, v * (su1 * sd - su * sd1) / Tr,
                v * (su2 * sd - 2.0 * su1 * sd1 + su * sd2) / Tr ** 2)

    def _integrate(self, where: str) -> None:
        d, curve = self.d, self.curve

        def rhs(t, y):
            tg = curve.tangent(np.array([y[0]]))[0]
            g = math.hypot(tg[0], tg[1])
            sig = float(self.speed_profile(t)[0])
            f0 = math.atan2(tg[1], tg[0])
            return [sig / g, sig * math.sin(f0 - y[1]) / d]

        tg0 = curve.tangent(np.array([0.0]))[0]
        y = np.array([0.0, math.atan2(tg0[1], tg0[0])])
        Tr, te, grid = self.ramp_time, self.t_end, self.t_grid
        breaks = sorted({0.0, Tr, te - Tr, te})
        Y = np.empty((grid.size, 2))
        for a, b in zip(breaks[:-1], breaks[1:]):
            if b - a <= 1e-12:
                continue
            sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)
            if not sol.success:
                raise RuntimeError(f"{where}: trailer integration failed ({sol.message})")
            mask = (grid >= a) & (grid <= b)
            Y[mask] = sol.sol(grid[mask]).T
            y = sol.y[:, -1]
        u, f1 = Y[:, 0], Y[:, 1]
        _, C1, _, _ = curve.derivatives(u)
        g = np.linalg.norm(C1, axis=1)
        sig = self.speed_profile(grid)[0]
        f0 = np.unwrap(np.arctan2(C1[:, 1], C1[:, 0]))
        f1 = f0[0] + np.unwrap(f1 - f0[0])          # no-op unless the solver wrapped
        self._u = CubicHermiteSpline(grid, u, sig / g)
        self._f1 = CubicHermiteSpline(grid, f1, sig * np.sin(f0 - f1) / d)
        self._f0_grid = f0
        delta = f0 - f1
        if np.max(np.abs(delta)) >= 0.5 * math.pi:
            k = int(np.argmax(np.abs(delta)))
            raise ValueError(f"{where}: the trailer articulation reaches {delta[k]:.3g} rad at "
                             f"t = {grid[k]:.3g} s (|phi0 - phi1| >= pi/2): path too tight for d = {d}")

    @classmethod
    def from_config(cls, cfg: Mapping, hitch_length, duration=None, where: str = "leader_path",
                    grid_step: float = 0.01) -> "LeaderTrajectory":
        """{type: waypoints, points, speed, ramp_time, duration} or
        {type: sine, length, amplitude, wavelength, speed, ramp_time, duration, [origin, heading]};
        `duration` may instead be passed in (then it must not be in cfg)."""
        curve, speed, ramp, dur = _parse_leader_path(cfg, duration, where)
        return cls(curve, speed, ramp, dur, hitch_length, grid_step=grid_step, where=where)

    # ---- evaluation
    def _eval(self, t: np.ndarray) -> dict:
        tc = np.clip(t, 0.0, self.t_end)
        u = self._u(tc)
        f1 = self._f1(tc)
        C, C1, C2, C3 = self.curve.derivatives(u)
        sig, dsig, _ = self.speed_profile(tc)
        g2 = np.einsum("ij,ij->i", C1, C1)
        g = np.sqrt(g2)
        cr12 = C1[:, 0] * C2[:, 1] - C1[:, 1] * C2[:, 0]
        cr13 = C1[:, 0] * C3[:, 1] - C1[:, 1] * C3[:, 0]
        dot12 = np.einsum("ij,ij->i", C1, C2)
        th_u = cr12 / g2
        th_uu = cr13 / g2 - 2.0 * cr12 * dot12 / (g2 * g2)
        ud = sig / g
        udd = dsig / g - sig * dot12 / (g2 * g) * ud
        w0 = th_u * ud
        a0 = th_uu * ud * ud + th_u * udd
        raw = np.arctan2(C1[:, 1], C1[:, 0])
        ref = np.interp(tc, self.t_grid, self._f0_grid)
        f0 = raw + 2.0 * math.pi * np.round((ref - raw) / (2.0 * math.pi))
        e0 = C1 / g[:, None]
        n0 = e0 @ _J.T
        d = self.d
        dl = f0 - f1
        c, s = np.cos(dl), np.sin(dl)
        w1 = sig * s / d
        ddl = w0 - w1
        e1 = np.column_stack([np.cos(f1), np.sin(f1)])
        n1 = e1 @ _J.T
        return dict(
            P0=C, dP0=sig[:, None] * e0, ddP0=dsig[:, None] * e0 + (sig * w0)[:, None] * n0,
            phi0=f0, dphi0=w0, ddphi0=a0, v0=sig, dv0=dsig,
            P1=C - d * e1, dP1=(sig * c)[:, None] * e1,
            ddP1=(dsig * c - sig * s * ddl)[:, None] * e1 + (sig * c * w1)[:, None] * n1,
            phi1=f1, dphi1=w1, ddphi1=(dsig * s + sig * c * ddl) / d)

    def leader_input(self, t) -> np.ndarray:
        """r_{0,1}(t) in the leader layout (27)."""
        scalar, tt = _scalar_or_rows(t)
        e = self._eval(tt)
        out = np.column_stack([e["P1"], e["phi1"], e["phi0"], e["v0"], e["dphi0"], e["dphi1"],
                               e["dv0"], e["ddphi0"]])
        return _out(scalar, out)

    def trailer_planar(self, t) -> np.ndarray:
        """Follower-layout motion of the trailer point P1 with heading phi1 (what followers track, (30))."""
        scalar, tt = _scalar_or_rows(t)
        e = self._eval(tt)
        out = np.column_stack([e["P1"], e["phi1"], e["dP1"], e["dphi1"], e["ddP1"], e["ddphi1"]])
        return _out(scalar, out)

    def tractor_planar(self, t) -> np.ndarray:
        """Follower-layout motion of the tractor point P0 with heading phi0 (for checks and plots)."""
        scalar, tt = _scalar_or_rows(t)
        e = self._eval(tt)
        out = np.column_stack([e["P0"], e["phi0"], e["dP0"], e["dphi0"], e["ddP0"], e["ddphi0"]])
        return _out(scalar, out)


_PATH_KEYS = {
    "waypoints": (["type", "points", "speed", "ramp_time"], []),
    "sine": (["type", "length", "amplitude", "wavelength", "speed", "ramp_time"], ["origin", "heading"]),
}


def _parse_leader_path(cfg, duration, where):
    if not isinstance(cfg, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(cfg).__name__}")
    if "type" not in cfg:
        raise ValueError(f"{where}.type: missing key (one of {sorted(_PATH_KEYS)})")
    kind = cfg["type"]
    if kind not in _PATH_KEYS:
        raise ValueError(f"{where}.type: unknown path type {kind!r} (one of {sorted(_PATH_KEYS)})")
    req, opt = _PATH_KEYS[kind]
    if duration is None:
        req = req + ["duration"]
        _check_keys(cfg, req, opt, where)
        duration = cfg["duration"]
        dwhere = f"{where}.duration"
    else:
        if "duration" in cfg:
            raise ValueError(f"{where}.duration: given twice (also at the top level)")
        _check_keys(cfg, req, opt, where)
        dwhere = "duration"
    speed = positive_scalar(f"{where}.speed", cfg["speed"])
    ramp = positive_scalar(f"{where}.ramp_time", cfg["ramp_time"])
    dur = positive_scalar(dwhere, duration)
    if kind == "waypoints":
        curve = SplineCurve(cfg["points"], where=f"{where}.points")
    else:
        curve = SineCurve(cfg["length"], cfg["amplitude"], cfg["wavelength"],
                          cfg.get("origin", (0.0, 0.0)), cfg.get("heading", 0.0), where=where)
    return curve, speed, ramp, dur

