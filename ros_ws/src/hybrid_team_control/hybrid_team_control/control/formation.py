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
from .plan_utils import _check_keys, _list, _out, _scalar_or_rows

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
