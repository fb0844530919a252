"""The leader-reference broadcaster as a pure class: samples of r_{0,1}(t) (team 1 leader's ideal
trajectory) and every agent's offset d(t) ((29)/(30), formation changes and detours included).

A sample for control step k (t_k = k dt) is published `lookahead` steps before it is due: the
plant simulator's /clock at t_k releases the sample of step k + lookahead (N24), so in lock-step
the controllers never wait for the reference, and a controller that joins late receives the
window from the transient-local history.
"""
from __future__ import annotations

import numpy as np

from ..control.reference import FormationPlan


class LeaderReference:
    def __init__(self, plan: FormationPlan, control_period: float, lookahead: int, n_steps: int):
        self.plan = plan
        self.dt = float(control_period)
        self.lookahead = int(lookahead)
        self.n_steps = int(n_steps)
        self.next_step = 0                     # first step not yet published
        self.agent_ids = plan.agent_ids()
        self._block = None                     # (first step, r01 rows, offsets rows) of one block

    BLOCK = 256            # steps evaluated together (the plan is vectorised in t)

    def sample(self, k: int) -> tuple:
        """(t_k, r_{0,1}(t_k), {agent id: offset}) of step k."""
        k = int(k)
        b0 = k - k % self.BLOCK
        if self._block is None or self._block[0] != b0:
            tt = np.arange(b0, b0 + self.BLOCK) * self.dt
            self._block = (b0, np.asarray(self.plan.leader_input(1, tt), float),
                           {a: np.asarray(v, float) for a, v in self.plan.offsets(tt).items()})
        _, r01, offsets = self._block
        i = k - b0
        return k * self.dt, r01[i].copy(), {a: v[i].copy() for a, v in offsets.items()}

    def due(self, t_clock: float | None) -> list:
        """Steps to publish now: up to (clock step + lookahead), at most the run's last step."""
        k_clock = -1 if t_clock is None else int(round(t_clock / self.dt))
        last = min(max(k_clock, 0) + self.lookahead, self.n_steps)
        steps = list(range(self.next_step, last + 1))
        self.next_step = max(self.next_step, last + 1)
        return steps
