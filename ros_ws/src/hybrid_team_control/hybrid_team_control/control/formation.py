"""The formation plan (29)/(30): r_{0,1}(t), the offsets d_{0,i}(t), d_{j,i}(t) and the followers'
obstacle detours, giving every agent's reference input (see reference.py for the decisions)."""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..models.validation import positive_scalar
from .detours import Detour, Obstacle, plan_detour
from .layouts import follower_layout_offset, leader_layout_offset
from .leader_trajectory import LeaderTrajectory, _parse_leader_path
from .offsets import OffsetSchedule
from .plan_utils import _check_keys, _list, _out, _scalar_or_rows, smoothstep

_FORMATION_REQ = ["leader_path", "teams"]
_FORMATION_OPT = ["obstacles", "detour_margin", "offset_transition_time", "detour_ramp_time", "duration"]


class FormationPlan:
    """The whole formation: r_{0,1}(t), offsets d_{0,i}(t), d_{j,i}(t) and followers' detours.

    Teams i and followers j are 1-based as in the paper.  Agent ids "team{i}/leader",
    "team{i}/follower{j}".
    """

    def __init__(self, leader: LeaderTrajectory, leader_offsets: Sequence[OffsetSchedule],
                 follower_offsets: Sequence[Sequence[OffsetSchedule]], obstacles=(),
                 detour_margin: float = 0.0, detour_ramp_time: float = 5.0, detour_grid_step: float = 0.05,
                 where: str = ""):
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
        self._check_leader_references(f"{where}." if where else "")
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

    MIN_LEADER_SPEED = 0.02      # m/s: slowest shifted trailer point a consistent reference is built for

    def _check_leader_references(self, prefix: str = "", step: float = 0.05) -> None:
        """Refuse a leader offset whose consistent reference (N54) does not exist: wherever
        d_{0,i} moves, the shifted trailer point P1 + d_{0,i} must keep moving forwards (along
        team 1's phi_1, at >= MIN_LEADER_SPEED) and its hitch angle must stay below pi/2."""
        for i, sched in enumerate(self.leader_offsets[1:], start=2):
            if sched.is_zero or (sched.frame == "world" and len(sched.times) == 1):
                continue
            t_hi = max(self.leader.t_end, float(sched.times[-1]) + sched.transition_time)
            tt = np.linspace(0.0, t_hi, int(math.ceil(t_hi / step)) + 1)
            tp = self._base(tt)[3]
            o, do, ddo = self._world(sched, tt, tp)
            moving = (np.abs(do).sum(axis=1) + np.abs(ddo).sum(axis=1)) > 0.0
            p1 = tp[:, 3:5] + do
            e1 = np.column_stack([np.cos(tp[:, 2]), np.sin(tp[:, 2])])
            ahead = np.einsum("ij,ij->i", p1, e1)
            # the offset itself moves (not only a leader-frame offset near rest) but P1 + d does not advance
            stuck = moving & (ahead < self.MIN_LEADER_SPEED) & (np.hypot(do[:, 0], do[:, 1]) >= 0.5 * self.MIN_LEADER_SPEED)
            where = f"{prefix}teams[{i - 1}].leader_offset"
            if np.any(stuck):
                k = int(np.flatnonzero(stuck)[np.argmin(ahead[stuck])])
                raise ValueError(
                    f"{where}: while it changes, team {i}'s reference point P1 + d would move at "
                    f"{ahead[k]:.3g} m/s along the path at t = {tt[k]:.3g} s (reversing or "
                    f"stopping; at least {self.MIN_LEADER_SPEED} m/s needed for a tractor-trailer "
                    f"reference, N54): change it more slowly (offset_transition_time) or while the "
                    f"formation moves")
            used = moving & (np.hypot(p1[:, 0], p1[:, 1]) > self.MIN_LEADER_SPEED)
            if not np.any(used):
                continue
            r = self._consistent(i, tt[used])
            dl = np.abs(r[:, 3] - r[:, 2])
            k = int(np.argmax(dl))
            if not np.all(np.isfinite(r)) or dl[k] >= 0.5 * math.pi:
                raise ValueError(f"{where}: team {i}'s consistent reference reaches a hitch angle of "
                                 f"{dl[k]:.3g} rad at t = {tt[used][k]:.3g} s (>= pi/2): the offset "
                                 f"turns the leader too sharply; change it more slowly (N54)")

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
            lo = OffsetSchedule.from_config(team.get("leader_offset", [0.0, 0.0]), T, f"{tw}.leader_offset",
                                            profile="c4")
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
        return cls(leader, lead, foll, obstacles, margin, ramp, detour_grid_step, where=where)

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

    # ---- the consistent leader reference (N54)
    _FD_STEP = 1e-3          # s: the third and fourth derivatives of P1 + d by differences of the second

    def _leader_offset(self, i, tt, tp, r0=None) -> np.ndarray:
        """Leader i's broadcast offset r_{0,i}(t) - r_{0,1}(t) in the leader layout.

        (29) as the paper writes it shifts the positions only. Wherever d_{0,i} moves in the world
        frame (a formation change, or a leader-frame offset while team 1 turns) that reference is
        not a motion of a tractor-trailer, and a nonholonomic leader cannot follow it (N51 (c)).
        There the reference is instead the tractor-trailer motion whose trailer point P1 + d_{0,i}
        is the flat output: phi_1 its direction of travel, dphi_1 = (p' x p'')/|p'|^2, the hitch
        angle delta = atan(d dphi_1 / |p'|), phi_0 = phi_1 + delta, v_0 = sqrt(|p'|^2 + d^2 dphi_1^2)
        (J_t, (7)), with their derivatives (N54). Elsewhere it is (29) exactly."""
        o, do, ddo = self._world(self.leader_offsets[i - 1], tt, tp)
        off = leader_layout_offset(o)
        speed = np.hypot(tp[:, 3] + do[:, 0], tp[:, 4] + do[:, 1])
        used = ((np.abs(do).sum(axis=1) + np.abs(ddo).sum(axis=1)) > 0.0) & (speed > self.MIN_LEADER_SPEED)
        if not np.any(used):
            return off
        if r0 is None:
            r0 = self._base(tt)[2]
        cons = self._consistent(i, tt[used]) - r0[used]
        cons[:, 2:4] = (cons[:, 2:4] + math.pi) % (2.0 * math.pi) - math.pi
        # near rest (a leader-frame offset while the formation starts or stops) no tractor-trailer
        # moves sideways: blend into (29) between 2x and 1x MIN_LEADER_SPEED
        beta = smoothstep(speed[used] / self.MIN_LEADER_SPEED - 1.0)[0]
        off[used] += beta[:, None] * (cons - off[used])
        return off

    def _team1_derivatives(self, t) -> tuple:
        """Team 1's trailer point P1 and heading phi1 with their derivatives 0..4 (rows): 0..2
        analytic, 3 and 4 by central differences of the analytic second derivatives (step _FD_STEP;
        r_{0,1} is smooth there, N54)."""
        h = self._FD_STEP
        e, em, ep = self.leader._eval(t), self.leader._eval(t - h), self.leader._eval(t + h)
        P = [e["P1"], e["dP1"], e["ddP1"], (ep["ddP1"] - em["ddP1"]) / (2 * h),
             (ep["ddP1"] - 2 * e["ddP1"] + em["ddP1"]) / (h * h)]
        F = [e["phi1"], e["dphi1"], e["ddphi1"], (ep["ddphi1"] - em["ddphi1"]) / (2 * h),
             (ep["ddphi1"] - 2 * e["ddphi1"] + em["ddphi1"]) / (h * h)]
        return P, F

    def _consistent(self, i, t) -> np.ndarray:
        """r_{0,i}(t) (leader layout) of the tractor-trailer whose trailer point is P1 + d_{0,i}:
        the derivatives of p = P1 + d_{0,i} up to the fourth (the offset's analytic, C4 profile)
        through jets (f, f', f'') of dphi_1, the hitch angle and v_0."""
        P, F = self._team1_derivatives(t)
        o = self.leader_offsets[i - 1].world_derivatives(t, F)
        p0, p1, p2, p3, p4 = (P[k] + o[k] for k in range(5))
        X, Y = _jet(p1[:, 0], p2[:, 0], p3[:, 0]), _jet(p1[:, 1], p2[:, 1], p3[:, 1])
        X2, Y2 = _jet(p2[:, 0], p3[:, 0], p4[:, 0]), _jet(p2[:, 1], p3[:, 1], p4[:, 1])
        v2 = _jadd(_jmul(X, X), _jmul(Y, Y))                         # |p'|^2
        v1 = _jsqrt(v2)
        w1 = _jmul(_jadd(_jmul(X, Y2), _jmul(Y, X2), -1.0), _jinv(v2))   # dphi_1 = (p' x p'')/|p'|^2
        dh = self.leader.d
        delta = _jatan(_jmul(_jscale(w1, dh), _jinv(v1)))             # hitch angle phi_0 - phi_1
        v0 = _jsqrt(_jadd(v2, _jscale(_jmul(w1, w1), dh * dh)))
        f1 = F[0]
        phi1 = f1 + ((np.arctan2(p1[:, 1], p1[:, 0]) - f1 + math.pi) % (2.0 * math.pi) - math.pi)
        return np.column_stack([p0, phi1, phi1 + delta[0], v0[0], w1[0] + delta[1], w1[0], v0[1],
                                w1[1] + delta[2]])

    def _follower_offset(self, i, j, tt, tp, detour=True) -> np.ndarray:
        """d_{0,i} (with its rates) + d_{j,i} (+ detour) on team 1's trailer-point motion: a
        follower's formation frame is team 1's also while its leader's consistent reference turns
        away from it during a change (N54: followers in their own leader's frame were tried)."""
        off = follower_layout_offset(*self._world(self.leader_offsets[i - 1], tt, tp))
        off += follower_layout_offset(*self._world(self.follower_offsets[i - 1][j - 1], tt, tp))
        if detour and not self.detours[i - 1][j - 1].is_zero:
            off += self.detours[i - 1][j - 1].follower_offset(tt)
        return off

    def _nominal_follower(self, i, j, t):
        _, tt, _, tp = self._base(t)
        return tp + self._follower_offset(i, j, tt, tp, detour=False)

    def leader_input(self, i, t) -> np.ndarray:
        """(29): r_{0,i}(t) = r_{0,1}(t) + d_{0,i}(t), leader layout; where d_{0,i} moves, the
        kinematically consistent motion of P1 + d_{0,i} (N54, _leader_offset)."""
        i = self._team(i)
        scalar, tt, r0, tp = self._base(t)
        return _out(scalar, r0 + self._leader_offset(i, tt, tp, r0))

    def follower_input(self, i, j, t) -> np.ndarray:
        """(30): r_{j,i}(t) = trailer point of r_{0,1}(t) + d_{0,i}(t) + d_{j,i}(t) (+ detour),
        follower layout; a leader-frame d_{j,i} turns with team 1's trailer heading (N54)."""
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
        scalar, tt, r0, tp = self._base(t)
        out = {}
        for i in range(1, self.n_teams + 1):
            out[f"team{i}/leader"] = _out(scalar, self._leader_offset(i, tt, tp, r0))
            for j in range(1, len(self.follower_offsets[i - 1]) + 1):
                out[f"team{i}/follower{j}"] = _out(scalar, self._follower_offset(i, j, tt, tp))
        return out


# ---- truncated Taylor arithmetic: a jet (f, f', f'') of arrays, for the consistent reference (N54)
def _jet(a, b, c):
    return (np.asarray(a, float), np.asarray(b, float), np.asarray(c, float))


def _jadd(u, v, sv=1.0):
    return (u[0] + sv * v[0], u[1] + sv * v[1], u[2] + sv * v[2])


def _jscale(u, k):
    return (k * u[0], k * u[1], k * u[2])


def _jmul(u, v):
    return (u[0] * v[0], u[1] * v[0] + u[0] * v[1], u[2] * v[0] + 2.0 * u[1] * v[1] + u[0] * v[2])


def _jinv(v):
    r = 1.0 / v[0]
    return (r, -v[1] * r * r, (2.0 * v[1] * v[1] - v[0] * v[2]) * r * r * r)


def _jsqrt(v):
    s = np.sqrt(v[0])
    s1 = v[1] / (2.0 * s)
    return (s, s1, (v[2] - 2.0 * s1 * s1) / (2.0 * s))


def _jatan(u):
    g = 1.0 / (1.0 + u[0] * u[0])
    return (np.arctan(u[0]), u[1] * g, u[2] * g - 2.0 * u[0] * u[1] * u[1] * g * g)
