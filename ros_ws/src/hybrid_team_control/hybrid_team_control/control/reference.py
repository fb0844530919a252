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
* (29) adds d_{0,i} to the leader layout's positions only ([dx, dy, 0, ...]), as the paper does;
  headings, speed and rates are team 1's.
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

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline, make_interp_spline
from scipy.linalg import expm

from ..models.validation import as_vector, positive_scalar

N_R = 9
LEADER_LAYOUT = ("x1", "y1", "phi1", "phi0", "v0", "dphi0", "dphi1", "dv0", "ddphi0")
FOLLOWER_LAYOUT = ("x", "y", "phi", "dx", "dy", "dphi", "ddx", "ddy", "ddphi")
_J = np.array([[0.0, -1.0], [1.0, 0.0]])       # rotation by +90 deg


# --------------------------------------------------------------------------- config helpers
def _check_keys(m: Any, required: Sequence[str], optional: Sequence[str], where: str) -> None:
    """ValueError naming the first missing or unknown key of mapping m."""
    if not isinstance(m, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(m).__name__}")
    for k in required:
        if k not in m:
            raise ValueError(f"{where}.{k}: missing key")
    allowed = set(required) | set(optional)
    unknown = sorted(str(k) for k in m if k not in allowed)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key (allowed: {sorted(allowed)})")


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return x


def _list(where: str, value: Any) -> list:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{where}: expected a list, got {type(value).__name__}")
    return list(value)


def _matrix(name: str, value: Any, shape: tuple) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric matrix ({exc})") from None
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite entries (NaN/Inf)")
    return a


def smoothstep(tau):
    """Quintic smoothstep S(tau) on [0, 1] (clamped) with S', S'': C2, S'(0)=S'(1)=S''(0)=S''(1)=0."""
    x = np.clip(tau, 0.0, 1.0)
    return (x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2,
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x))


def _scalar_or_rows(t):
    t = np.asarray(t, dtype=np.float64)
    if t.ndim > 1:
        raise ValueError(f"t: expected a scalar or a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t: non-finite time")
    return t.ndim == 0, np.atleast_1d(t)


def _out(scalar: bool, a: np.ndarray) -> np.ndarray:
    return a[0] if scalar else a


def _rot_apply(phi, v):
    """R(phi) v row-wise (phi (N,), v (N, 2))."""
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])


# --------------------------------------------------------------------------- (27)/(28)
class ReferenceModel:
    """Linear reference model (27)/(28): dX_r/dt = A_r X_r + B_r r, A_r Hurwitz (Remark 1).

    Defaults A_r = -10 I_n, B_r = 10 I_n (Section VI.A).  A_r, B_r may be full matrices or scalars
    (times I_n); `rate` sets A_r = -rate I, B_r = rate I; B_r defaults to -A_r (unit DC gain).
    """

    def __init__(self, A_r=None, B_r=None, n: int = N_R, rate=None):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n: expected a positive integer, got {n!r}")
        n = int(n)
        if rate is not None:
            if A_r is not None or B_r is not None:
                raise ValueError("rate: give either rate or A_r/B_r, not both")
            k = positive_scalar("rate", rate)
            A_r, B_r = -k, k
        if A_r is None:
            A_r = -10.0
            B_r = 10.0 if B_r is None else B_r
        A = self._as_matrix("A_r", A_r, n, None)
        B = -A if B_r is None else self._as_matrix("B_r", B_r, n, "any")
        eig = np.linalg.eigvals(A)
        if not np.max(eig.real) < 0.0:
            raise ValueError(f"A_r: not Hurwitz (max Re(eig) = {np.max(eig.real):.3g}); "
                             "the reference model must be asymptotically stable (Remark 1)")
        self.n, self.m = n, B.shape[1]
        self.A_r, self.B_r = A, B
        self._zoh: dict = {}

    @staticmethod
    def _as_matrix(name, value, n, cols):
        """Scalar -> value * I_n; else an n x n (cols None) or n x m (cols 'any') finite matrix."""
        if np.ndim(value) == 0:
            return _number(name, value) * np.eye(n)
        shape = np.shape(value)
        m = shape[1] if cols == "any" and len(shape) == 2 and shape[1] >= 1 else n
        return _matrix(name, value, (n, m))

    @classmethod
    def from_config(cls, cfg: Mapping, n: int = N_R, where: str = "reference_model") -> "ReferenceModel":
        """{rate: 10} or {A_r: ..., B_r: ...} (matrices or scalars)."""
        _check_keys(cfg, [], ["rate", "A_r", "B_r"], where)
        try:
            return cls(cfg.get("A_r"), cfg.get("B_r"), n=n, rate=cfg.get("rate"))
        except ValueError as exc:
            raise ValueError(f"{where}.{exc}") from None

    def derivative(self, X_r, r) -> np.ndarray:
        """Right-hand side of (27)/(28)."""
        return self.A_r @ as_vector("X_r", X_r, self.n) + self.B_r @ as_vector("r", r, self.m)

    def zoh(self, dt) -> tuple:
        """(A_d, B_d) = (e^{A_r dt}, int_0^dt e^{A_r s} ds B_r): the exact zero-order-hold
        discretisation of (27)/(28) over dt (cached; dt rounded to 1e-12 s)."""
        if type(dt) is float and dt > 0.0:
            dt = round(dt, 12)                           # k dt - (k-1) dt jitters in the last bits
        else:
            dt = round(positive_scalar("dt", dt), 12)
        ab = self._zoh.get(dt)
        if ab is None:
            n, m = self.n, self.m
            aug = np.zeros((n + m, n + m))
            aug[:n, :n], aug[:n, n:] = self.A_r, self.B_r
            E = expm(aug * dt)
            ab = (E[:n, :n].copy(), E[:n, n:].copy())
            if len(self._zoh) >= 32:
                self._zoh.clear()
            self._zoh[dt] = ab
        return ab

    def step(self, X_r, r, dt) -> np.ndarray:
        """Exact zero-order-hold step of (27)/(28) over dt with r held constant."""
        Ad, Bd = self.zoh(dt)
        return Ad @ as_vector("X_r", X_r, self.n) + Bd @ as_vector("r", r, self.m)

    @cached_property
    def steady_state_gain(self) -> np.ndarray:
        """S = -A_r^{-1} B_r: X_r = S r at rest (Remark 1)."""
        return np.ascontiguousarray(-np.linalg.solve(self.A_r, self.B_r))

    def steady_state(self, r) -> np.ndarray:
        """Remark 1: X_r = -A_r^{-1} B_r r (= r for the defaults)."""
        return -np.linalg.solve(self.A_r, self.B_r @ as_vector("r", r, self.m))


# --------------------------------------------------------------------------- layouts
def leader_layout_offset(d) -> np.ndarray:
    """(29): a planar offset d (2,) or (N, 2) in the leader layout, [dx, dy, 0, ..., 0]."""
    d = np.asarray(d, dtype=np.float64)
    out = np.zeros(d.shape[:-1] + (N_R,))
    out[..., 0:2] = d
    return out


def follower_layout_offset(d, dd, ddd) -> np.ndarray:
    """(30): offset and its derivatives in the follower layout, [dx, dy, 0, ddx, ddy, 0, d2dx, d2dy, 0]."""
    d = np.asarray(d, dtype=np.float64)
    out = np.zeros(d.shape[:-1] + (N_R,))
    out[..., 0:2], out[..., 3:5], out[..., 6:8] = d, dd, ddd
    return out


def trailer_planar_from_leader(r0, hitch_length: float) -> np.ndarray:
    """Follower-layout motion of the trailer point P1 (heading phi_1) from a leader-layout r_0 (27).

    dP1 = v0 cos(delta) e1 (J_t, (7)), ddP1 = (dv0 cos - v0 sin ddelta) e1 + v0 cos dphi1 n1,
    ddphi1 = (dv0 sin delta + v0 cos delta ddelta) / d, delta = phi0 - phi1.
    """
    d = positive_scalar("hitch_length", hitch_length)
    r = np.asarray(r0, dtype=np.float64)
    scalar = r.ndim == 1
    if scalar and r.shape == (N_R,) and math.isfinite(r @ r):      # one sample: the control loop
        x1, y1, f1, f0, v, w0, w1, a, _ = r.tolist()
        c, s, ddl = math.cos(f0 - f1), math.sin(f0 - f1), w0 - w1
        ex, ey = math.cos(f1), math.sin(f1)
        at, an = a * c - v * s * ddl, v * c * w1          # along e1 and along n1 = (-ey, ex)
        return np.array([x1, y1, f1, v * c * ex, v * c * ey, w1, at * ex - an * ey, at * ey + an * ex,
                         (a * s + v * c * ddl) / d])
    r = np.atleast_2d(r)
    if r.shape[1] != N_R or not np.all(np.isfinite(r)):
        raise ValueError(f"r0: expected finite leader-layout rows of length {N_R}, got shape {np.shape(r0)}")
    x1, y1, f1, f0, v, w0, w1, a, _ = r.T
    dl = f0 - f1
    c, s = np.cos(dl), np.sin(dl)
    e1 = np.column_stack([np.cos(f1), np.sin(f1)])
    n1 = e1 @ _J.T
    ddl = w0 - w1
    out = np.empty_like(r)
    out[:, 0], out[:, 1], out[:, 2] = x1, y1, f1
    out[:, 3:5] = (v * c)[:, None] * e1
    out[:, 5] = w1
    out[:, 6:8] = (a * c - v * s * ddl)[:, None] * e1 + (v * c * w1)[:, None] * n1
    out[:, 8] = (a * s + v * c * ddl) / d
    return out[0] if scalar else out


# --------------------------------------------------------------------------- planar curves
class PlanarCurve:
    """A C3+ planar curve C(u), u in [0, u_end], with C' != 0."""
    u_end: float

    def derivatives(self, u: np.ndarray):
        """(C, C', C'', C''') at u (N,), each (N, 2)."""
        raise NotImplementedError

    def tangent(self, u: np.ndarray) -> np.ndarray:
        """C'(u), (N, 2)."""
        return self.derivatives(u)[1]

    def arc_length(self, n_intervals: int = 4000) -> float:
        """Composite 8-point Gauss-Legendre quadrature of |C'|."""
        x, w = np.polynomial.legendre.leggauss(8)
        edges = np.linspace(0.0, self.u_end, n_intervals + 1)
        h = np.diff(edges)
        u = (edges[:-1, None] + 0.5 * h[:, None] * (x[None, :] + 1.0)).ravel()
        g = np.linalg.norm(self.derivatives(u)[1], axis=1).reshape(n_intervals, 8)
        return float(np.sum(0.5 * h[:, None] * w[None, :] * g))

    def _check_regular(self, where: str) -> None:
        u = np.linspace(0.0, self.u_end, 20001)
        g = np.linalg.norm(self.derivatives(u)[1], axis=1)
        mean = self.arc_length(400) / self.u_end
        if g.min() < 0.05 * mean:
            raise ValueError(f"{where}: the curve has a cusp or near-stop near u = "
                             f"{u[np.argmin(g)]:.3g} (|C'| = {g.min():.3g}); spread the points")


class SplineCurve(PlanarCurve):
    """Quintic interpolating spline through waypoints in chord length, C'' = C''' = 0 at both ends (C4)."""

    def __init__(self, points, where: str = "points"):
        P = np.asarray(points, dtype=np.float64) if _is_numeric_table(points) else None
        if P is None or P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2:
            raise ValueError(f"{where}: expected a list of at least 2 [x, y] points")
        if not np.all(np.isfinite(P)):
            raise ValueError(f"{where}: non-finite coordinates (NaN/Inf)")
        chord = np.linalg.norm(np.diff(P, axis=0), axis=1)
        if np.any(chord <= 1e-9):
            raise ValueError(f"{where}[{int(np.argmax(chord <= 1e-9)) + 1}]: repeats the previous point")
        u = np.concatenate([[0.0], np.cumsum(chord)])
        bc = [(2, [0.0, 0.0]), (3, [0.0, 0.0])]
        self.points = P
        self.u_end = float(u[-1])
        self._spl = make_interp_spline(u, P, k=5, bc_type=(bc, bc))
        self._der = [self._spl.derivative(k) for k in (1, 2, 3)]
        self._check_regular(where)

    def derivatives(self, u):
        return (self._spl(u),) + tuple(s(u) for s in self._der)

    def tangent(self, u):
        return self._der[0](u)


def _is_numeric_table(value) -> bool:
    try:
        np.asarray(value, dtype=np.float64)
        return True
    except (TypeError, ValueError):
        return False


class SineCurve(PlanarCurve):
    """C(u) = origin + R(heading) [u, A sin(2 pi u / lambda)], u in [0, length]."""

    def __init__(self, length, amplitude, wavelength, origin=(0.0, 0.0), heading=0.0, where="sine"):
        self.u_end = positive_scalar(f"{where}.length", length)
        self.amplitude = _number(f"{where}.amplitude", amplitude)
        self.k = 2.0 * math.pi / positive_scalar(f"{where}.wavelength", wavelength)
        self.origin = as_vector(f"{where}.origin", origin, 2)
        self.heading = _number(f"{where}.heading", heading)
        self._check_regular(where)

    def derivatives(self, u):
        u = np.asarray(u, dtype=np.float64)
        A, k = self.amplitude, self.k
        s, c = np.sin(k * u), np.cos(k * u)
        z, one = np.zeros_like(u), np.ones_like(u)
        local = [np.column_stack([u, A * s]), np.column_stack([one, A * k * c]),
                 np.column_stack([z, -A * k * k * s]), np.column_stack([z, -A * k ** 3 * c])]
        R = np.array([[math.cos(self.heading), -math.sin(self.heading)],
                      [math.sin(self.heading), math.cos(self.heading)]])
        out = [p @ R.T for p in local]
        out[0] = out[0] + self.origin
        return tuple(out)


# --------------------------------------------------------------------------- r_{0,1}(t)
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


# --------------------------------------------------------------------------- d(t) of (29)/(30)
class OffsetSchedule:
    """Time-varying formation offset d(t) (29)/(30) from keyframes [(t_k, [dx, dy]), ...].

    d = d_0 before t_1; at each t_k (k >= 1) a quintic smoothstep of length transition_time moves
    d from d_{k-1} to d_k (overlapping transitions superpose), so d is C2.  frame 'world' (the
    paper's additive offsets) or 'leader' (rotated by the leader's trailer heading phi_1).
    """

    def __init__(self, keyframes, transition_time=5.0, frame: str = "world", where: str = "keyframes"):
        self.transition_time = positive_scalar("transition_time", transition_time)
        if frame not in ("world", "leader"):
            raise ValueError(f"frame: expected 'world' or 'leader', got {frame!r}")
        self.frame = frame
        kf = _list(where, keyframes)
        if not kf:
            raise ValueError(f"{where}: expected at least one keyframe")
        times, values = [], []
        for k, entry in enumerate(kf):
            w = f"{where}[{k}]"
            if not isinstance(entry, (list, tuple)) or len(entry) != 2:
                raise ValueError(f"{w}: expected [t, [dx, dy]]")
            tk = _number(f"{w}[0]", entry[0])
            if times and not tk > times[-1]:
                raise ValueError(f"{w}[0]: keyframe times must increase strictly ({tk} after {times[-1]})")
            times.append(tk)
            values.append(as_vector(f"{w}[1]", entry[1], 2))
        self.times = np.array(times)
        self.values = np.array(values)
        self._jumps = np.diff(self.values, axis=0)

    @classmethod
    def constant(cls, d=(0.0, 0.0), frame: str = "world") -> "OffsetSchedule":
        return cls([(0.0, d)], frame=frame)

    @classmethod
    def from_config(cls, spec, transition_time=5.0, where: str = "offset") -> "OffsetSchedule":
        """[dx, dy] | [[t, [dx, dy]], ...] | {keyframes: <either>, frame: world|leader, transition_time}."""
        frame, kw = "world", where
        if isinstance(spec, Mapping):
            _check_keys(spec, ["keyframes"], ["frame", "transition_time"], where)
            frame = spec.get("frame", "world")
            if frame not in ("world", "leader"):
                raise ValueError(f"{where}.frame: expected 'world' or 'leader', got {frame!r}")
            transition_time = positive_scalar(f"{where}.transition_time",
                                              spec.get("transition_time", transition_time))
            spec, kw = spec["keyframes"], f"{where}.keyframes"
        kf = _list(kw, spec)
        if len(kf) == 2 and not any(isinstance(x, (list, tuple, Mapping)) for x in kf):
            kf = [(0.0, as_vector(kw, kf, 2))]              # a constant offset
        return cls(kf, transition_time, frame, where=kw)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.values)

    def evaluate(self, t):
        """(d, dd/dt, d2d/dt2) in the schedule's own frame; each (2,) or (N, 2)."""
        scalar, tt = _scalar_or_rows(t)
        T = self.transition_time
        n = tt.size
        d = np.repeat(self.values[:1], n, axis=0)
        dd, ddd = np.zeros((n, 2)), np.zeros((n, 2))
        if self._jumps.size:
            S, S1, S2 = smoothstep((tt[:, None] - self.times[None, 1:]) / T)
            d = d + S @ self._jumps
            dd = (S1 @ self._jumps) / T
            ddd = (S2 @ self._jumps) / T ** 2
        return _out(scalar, d), _out(scalar, dd), _out(scalar, ddd)

    def world(self, t, phi=None, dphi=None, ddphi=None):
        """(d, dd, ddd) in the world frame; frame 'leader' needs the heading phi and its derivatives."""
        d, dd, ddd = self.evaluate(t)
        if self.frame == "world":
            return d, dd, ddd
        if phi is None or dphi is None or ddphi is None:
            raise ValueError("phi: a leader-frame offset needs the leader heading and its derivatives")
        scalar = np.ndim(d) == 1
        d, dd, ddd = np.atleast_2d(d), np.atleast_2d(dd), np.atleast_2d(ddd)
        f, w, a = (np.broadcast_to(np.atleast_1d(np.asarray(x, dtype=float)), (d.shape[0],))
                   for x in (phi, dphi, ddphi))
        Jd, Jdd = d @ _J.T, dd @ _J.T
        o = _rot_apply(f, d)
        do = _rot_apply(f, dd + w[:, None] * Jd)
        ddo = _rot_apply(f, ddd + 2.0 * w[:, None] * Jdd + a[:, None] * Jd - (w * w)[:, None] * d)
        return (o[0], do[0], ddo[0]) if scalar else (o, do, ddo)


# --------------------------------------------------------------------------- obstacle detours
@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle in the plane."""
    center: np.ndarray
    radius: float

    @classmethod
    def from_config(cls, cfg, where: str = "obstacle") -> "Obstacle":
        if isinstance(cfg, Obstacle):
            return cfg
        _check_keys(cfg, ["center", "radius"], [], where)
        return cls(as_vector(f"{where}.center", cfg["center"], 2), positive_scalar(f"{where}.radius", cfg["radius"]))


@dataclass(frozen=True)
class _Bump:
    t_a: float          # full strength on [t_a, t_b] (may be -inf / +inf)
    t_b: float
    ramp: float
    vec: np.ndarray     # 2-vector


class Detour:
    """Sum of smooth bumps a_k n_k b_k(t): C2, exactly zero outside [t_a - ramp, t_b + ramp]."""

    def __init__(self, bumps: Sequence[_Bump] = ()):
        self.bumps = list(bumps)

    @property
    def is_zero(self) -> bool:
        return not self.bumps

    def support(self) -> list:
        """[(start, end)] of each bump's support."""
        return [(b.t_a - b.ramp, b.t_b + b.ramp) for b in self.bumps]

    def evaluate(self, t):
        """(o, do/dt, d2o/dt2), each (2,) or (N, 2)."""
        scalar, tt = _scalar_or_rows(t)
        o, do, ddo = (np.zeros((tt.size, 2)) for _ in range(3))
        for b in self.bumps:
            T = b.ramp
            r, r1, r2 = smoothstep((tt - b.t_a + T) / T)
            f, f1, f2 = smoothstep((b.t_b + T - tt) / T)
            o += np.outer(r * f, b.vec)
            do += np.outer((r1 * f - r * f1) / T, b.vec)
            ddo += np.outer((r2 * f - 2.0 * r1 * f1 + r * f2) / T ** 2, b.vec)
        return _out(scalar, o), _out(scalar, do), _out(scalar, ddo)

    def follower_offset(self, t) -> np.ndarray:
        """The detour in the follower layout (28)."""
        return follower_layout_offset(*self.evaluate(t))


def _runs(mask: np.ndarray) -> list:
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(idx[0::2], idx[1::2] - 1))


def plan_detour(path_fn: Callable, obstacles, margin, t_grid, ramp_time=5.0,
                vectorized: bool = False, max_iter: int = 20) -> Detour:
    """Smooth offset that keeps a follower's nominal path (t -> follower layout (28)) out of every
    obstacle disc of radius + margin at the times t_grid (Section IV: planned beforehand).

    Each window where the path comes too close gets a bump: full strength over the window (padded
    by one sample), quintic ramps of ramp_time on either side, along the direction from the
    obstacle centre to the closest point, with the smallest magnitude that restores the distance
    at every sample of the window (radius inflated by the chord sag between samples, so the path
    also clears between samples).  Repeated on the corrected path until clear (max_iter).
    """
    margin = positive_scalar("margin", margin, allow_zero=True)
    ramp_time = positive_scalar("ramp_time", ramp_time)
    t = np.asarray(t_grid, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t_grid: expected a strictly increasing finite 1-D array of >= 2 times")
    obs = [Obstacle.from_config(o, f"obstacles[{k}]") for k, o in enumerate(_list("obstacles", obstacles))]
    detour = Detour()
    if not obs:
        return detour
    X = np.asarray(path_fn(t) if vectorized else [path_fn(tk) for tk in t], dtype=np.float64)
    if X.shape != (t.size, N_R) or not np.all(np.isfinite(X)):
        raise ValueError(f"path_fn: expected finite follower-layout rows (N, {N_R}), got {X.shape}")
    P, V = X[:, 0:2], X[:, 3:5]
    for _ in range(max_iter):
        o, do, _ = detour.evaluate(t)
        Q, W = P + o, V + do
        clear = True
        step = np.linalg.norm(np.diff(Q, axis=0), axis=1)
        chord = np.maximum(np.concatenate([[0.0], step]), np.concatenate([step, [0.0]]))
        for k, ob in enumerate(obs):
            # a chord of length L between two samples at distance >= sqrt(R^2 + L^2/4) stays >= R
            R = np.sqrt((ob.radius + margin) ** 2 + 0.25 * chord ** 2)
            rel = Q - ob.center
            dist = np.linalg.norm(rel, axis=1)
            for k0, k1 in _runs(dist < R * (1.0 - 1e-12)):
                clear = False
                km = k0 + int(np.argmin(dist[k0:k1 + 1]))
                if dist[km] > 1e-9 * R[km]:
                    n = rel[km] / dist[km]
                else:                                   # through the centre: go left of the motion
                    v = W[km]
                    nv = np.linalg.norm(v)
                    n = np.array([-v[1], v[0]]) / nv if nv > 0 else np.array([1.0, 0.0])
                q = rel[k0:k1 + 1]
                qn = q @ n
                Rw = R[k0:k1 + 1]
                disc = np.maximum(qn * qn - np.einsum("ij,ij->i", q, q) + Rw * Rw, 0.0)
                a = float(np.max(-qn + np.sqrt(disc))) * (1.0 + 1e-9) + 1e-12 * float(Rw.max())
                t_a = t[k0 - 1] if k0 > 0 else -math.inf
                t_b = t[k1 + 1] if k1 < t.size - 1 else math.inf
                detour.bumps.append(_Bump(float(t_a), float(t_b), ramp_time, a * n))
        if clear:
            return detour
    raise ValueError(f"obstacles: no detour found within {max_iter} passes (obstacles too close "
                     "together for this margin?)")


# --------------------------------------------------------------------------- (29)/(30)
_FORMATION_REQ = ["leader_path", "teams"]
_FORMATION_OPT = ["obstacles", "detour_margin", "offset_transition_time", "detour_ramp_time", "duration"]


class FormationPlan:
    """The whole formation: r_{0,1}(t), offsets d_{0,i}(t), d_{j,i}(t) and followers' detours.

    Teams i and followers j are 1-based as in the paper.  Agent ids "team{i}/leader",
    "team{i}/follower{j}".
    """

    def __init__(self, leader: LeaderTrajectory, leader_offsets: Sequence[OffsetSchedule],
                 follower_offsets: Sequence[Sequence[OffsetSchedule]], obstacles=(),
                 detour_margin: float = 0.0, detour_ramp_time: float = 5.0, detour_grid_step: float = 0.05):
        if len(leader_offsets) != len(follower_offsets) or not leader_offsets:
            raise ValueError("teams: need one leader offset and one follower list per team (>= 1 team)")
        if not leader_offsets[0].is_zero:
            raise ValueError("teams[0].leader_offset: team 1's leader offset must be zero (29)")
        self.leader = leader
        self.leader_offsets = list(leader_offsets)
        self.follower_offsets = [list(f) for f in follower_offsets]
        self.obstacles = [Obstacle.from_config(o, f"obstacles[{k}]") for k, o in enumerate(obstacles)]
        self.detour_margin = positive_scalar("detour_margin", detour_margin, allow_zero=True)
        self._cache_t, self._cache = None, None
        self.detours = [[Detour() for _ in team] for team in self.follower_offsets]
        if self.obstacles:
            step = positive_scalar("detour_grid_step", detour_grid_step)
            sched = self.leader_offsets + [s for team in self.follower_offsets for s in team]
            t_lo = min([0.0] + [float(s.times[0]) for s in sched])
            t_hi = max([leader.t_end] + [float(s.times[-1]) + s.transition_time for s in sched])
            grid = np.linspace(t_lo, t_hi, int(math.ceil((t_hi - t_lo) / step)) + 1)
            for i, team in enumerate(self.follower_offsets, start=1):
                for j in range(1, len(team) + 1):
                    self.detours[i - 1][j - 1] = plan_detour(
                        lambda t, i=i, j=j: self._nominal_follower(i, j, t), self.obstacles,
                        self.detour_margin, grid, ramp_time=detour_ramp_time, vectorized=True)

    @classmethod
    def from_config(cls, cfg: Mapping, hitch_length, where: str = "formation",
                    grid_step: float = 0.01, detour_grid_step: float = 0.05) -> "FormationPlan":
        """Mapping: leader_path, teams: [{leader_offset, followers: [{offset}, ...]}, ...],
        [obstacles: [{center, radius}], detour_margin (0.1), offset_transition_time (5.0),
        detour_ramp_time (= offset_transition_time), duration (or in leader_path)]."""
        _check_keys(cfg, _FORMATION_REQ, _FORMATION_OPT, where)
        T = positive_scalar(f"{where}.offset_transition_time", cfg.get("offset_transition_time", 5.0))
        ramp = positive_scalar(f"{where}.detour_ramp_time", cfg.get("detour_ramp_time", T))
        margin = positive_scalar(f"{where}.detour_margin", cfg.get("detour_margin", 0.1), allow_zero=True)
        duration = None
        if "duration" in cfg:
            duration = positive_scalar(f"{where}.duration", cfg["duration"])
        lwhere = f"{where}.leader_path"
        _parse_leader_path(cfg["leader_path"], duration, lwhere)          # validate before building
        teams = _list(f"{where}.teams", cfg["teams"])
        if not teams:
            raise ValueError(f"{where}.teams: expected at least one team")
        lead, foll = [], []
        for i, team in enumerate(teams):
            tw = f"{where}.teams[{i}]"
            if i == 0:
                _check_keys(team, ["followers"], ["leader_offset"], tw)
            else:
                _check_keys(team, ["leader_offset", "followers"], [], tw)
            lo = OffsetSchedule.from_config(team.get("leader_offset", [0.0, 0.0]), T, f"{tw}.leader_offset")
            if i == 0 and not lo.is_zero:
                raise ValueError(f"{tw}.leader_offset: team 1's leader offset must be zero (29)")
            lead.append(lo)
            fl = []
            for j, f in enumerate(_list(f"{tw}.followers", team["followers"])):
                fw = f"{tw}.followers[{j}]"
                _check_keys(f, ["offset"], [], fw)
                fl.append(OffsetSchedule.from_config(f["offset"], T, f"{fw}.offset"))
            foll.append(fl)
        obstacles = [Obstacle.from_config(o, f"{where}.obstacles[{k}]")
                     for k, o in enumerate(_list(f"{where}.obstacles", cfg.get("obstacles", [])))]
        leader = LeaderTrajectory.from_config(cfg["leader_path"], hitch_length, duration, lwhere, grid_step)
        return cls(leader, lead, foll, obstacles, margin, ramp, detour_grid_step)

    # ---- indices
    @property
    def n_teams(self) -> int:
        return len(self.leader_offsets)

    def n_followers(self, i: int) -> int:
        return len(self.follower_offsets[self._team(i) - 1])

    def agent_ids(self) -> list:
        ids = []
        for i in range(1, self.n_teams + 1):
            ids.append(f"team{i}/leader")
            ids += [f"team{i}/follower{j}" for j in range(1, self.n_followers(i) + 1)]
        return ids

    def _team(self, i) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 1 <= i <= self.n_teams:
            raise ValueError(f"i: team index must be an integer in 1..{self.n_teams}, got {i!r}")
        return int(i)

    def _follower(self, i, j) -> tuple:
        i = self._team(i)
        nf = len(self.follower_offsets[i - 1])
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 1 <= j <= nf:
            raise ValueError(f"j: follower index of team {i} must be an integer in 1..{nf}, got {j!r}")
        return i, int(j)

    # ---- evaluation
    def _base(self, t):
        """(scalar, t rows, leader-layout r_{0,1}, trailer-point planar) with a one-entry cache."""
        scalar, tt = _scalar_or_rows(t)
        if scalar and self._cache_t == float(tt[0]):
            return self._cache
        e = self.leader._eval(tt)
        r0 = np.column_stack([e["P1"], e["phi1"], e["phi0"], e["v0"], e["dphi0"], e["dphi1"],
                              e["dv0"], e["ddphi0"]])
        tp = np.column_stack([e["P1"], e["phi1"], e["dP1"], e["dphi1"], e["ddP1"], e["ddphi1"]])
        out = (scalar, tt, r0, tp)
        if scalar:
            self._cache_t, self._cache = float(tt[0]), out
        return out

    @staticmethod
    def _world(sched: OffsetSchedule, tt, tp):
        return sched.world(tt, tp[:, 2], tp[:, 5], tp[:, 8])

    def _leader_offset(self, i, tt, tp) -> np.ndarray:
        return leader_layout_offset(self._world(self.leader_offsets[i - 1], tt, tp)[0])

    def _follower_offset(self, i, j, tt, tp, detour=True) -> np.ndarray:
        off = follower_layout_offset(*self._world(self.leader_offsets[i - 1], tt, tp))
        off += follower_layout_offset(*self._world(self.follower_offsets[i - 1][j - 1], tt, tp))
        if detour and not self.detours[i - 1][j - 1].is_zero:
            off += self.detours[i - 1][j - 1].follower_offset(tt)
        return off

    def _nominal_follower(self, i, j, t):
        _, tt, _, tp = self._base(t)
        return tp + self._follower_offset(i, j, tt, tp, detour=False)

    def leader_input(self, i, t) -> np.ndarray:
        """(29): r_{0,i}(t) = r_{0,1}(t) + d_{0,i}(t) (positions only), leader layout."""
        i = self._team(i)
        scalar, tt, r0, tp = self._base(t)
        return _out(scalar, r0 + self._leader_offset(i, tt, tp))

    def follower_input(self, i, j, t) -> np.ndarray:
        """(30): r_{j,i}(t) = trailer point of r_{0,i}(t) + d_{j,i}(t) (+ detour), follower layout."""
        i, j = self._follower(i, j)
        scalar, tt, _, tp = self._base(t)
        return _out(scalar, tp + self._follower_offset(i, j, tt, tp))

    def trailer_planar(self, t) -> np.ndarray:
        """Trailer-point motion of r_{0,1}(t) (follower layout), the base of every follower's input."""
        scalar, _, _, tp = self._base(t)
        return _out(scalar, tp).copy()

    def detour(self, i, j) -> Detour:
        i, j = self._follower(i, j)
        return self.detours[i - 1][j - 1]

    def offsets(self, t) -> dict:
        """agent id -> 9-vector offset in the agent's layout, relative to r_{0,1}(t) for leaders and
        to trailer_planar(t) for followers (d_{0,i} + d_{j,i} + detour)."""
        scalar, tt, _, tp = self._base(t)
        out = {}
        for i in range(1, self.n_teams + 1):
            out[f"team{i}/leader"] = _out(scalar, self._leader_offset(i, tt, tp))
            for j in range(1, len(self.follower_offsets[i - 1]) + 1):
                out[f"team{i}/follower{j}"] = _out(scalar, self._follower_offset(i, j, tt, tp))
        return out
