"""The plant simulator's physics as a pure class: every agent's true plant (25)/(26) under
zero-order-hold torques, the external disturbance v and the co-channel coupling
sum_k f_{j,k,i}(X_j) X_k among agents that communicate (Assumption III.A.3: leaders across teams,
followers within a team), f(X) = gain diag(X) (Section VI).

Per control step [t_k, t_k+1): the torque, the disturbance sample and the coupling term (from the
states at t_k) are held; each plant is integrated with classical RK4 at `integration_step` (N23):
the bipeds by one compiled call per control period (`Biped.rk4_step`, the same RK4 over the
same flow), the leaders by the RK4 loop below over `TractorTrailer.dynamics`.
Random numbers come from one generator per agent seeded by (seed, team, index), so a run split
over several simulator processes draws exactly what the single simulator draws.
"""
from __future__ import annotations

import math

import numpy as np

from hybrid_team_control.models import biped_kernels
from hybrid_team_control.models.biped import Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer
from hybrid_team_control.runtime.scenario import CHANNELS, STATE_SIZE, Scenario

TORQUE_SIZE = {"leader": 2, "follower": 12}


def coupled_with(agent, other) -> bool:
    """Assumption III.A.3: leaders of different teams; followers of the same team."""
    if agent.agent_id == other.agent_id or agent.role != other.role:
        return False
    return agent.role == "leader" or agent.team == other.team


class PlantSimulator:
    def __init__(self, scenario: Scenario, agent_ids=None):
        self.sc = scenario
        cfg = scenario.cfg
        true = bool(cfg["plant"]["model_mismatch"])
        self.models = {"leader": TractorTrailer(load_tractor_trailer(true_plant=true)),
                       "follower": Biped(load_biped(true_plant=true))}
        ids = scenario.agent_ids if agent_ids is None else list(agent_ids)
        self.agents = [scenario.agent(a) for a in ids]            # simulated here
        plan = scenario.plan()
        self.X = {a.agent_id: scenario.initial_state(a, plan) for a in self.agents}
        self.U = {a.agent_id: np.zeros(TORQUE_SIZE[a.role]) for a in self.agents}
        self.rng = {a.agent_id: np.random.default_rng([int(cfg["seed"]), a.team, a.index]) for a in self.agents}
        self.dt = scenario.control_period
        self.h = float(cfg["rates"]["integration_step"])
        self.substeps = int(round(self.dt / self.h))
        # a state entry beyond this (m, rad, m/s, rad/s) means the agent has diverged: it is frozen
        # at its last state inside the range and reported, instead of integrating towards overflow
        self.bound = float(cfg["plant"]["divergence_bound"])
        self.k = 0
        self.failed = {}                      # agent id -> reason (state frozen)
        d = cfg["disturbance"]
        self.sigma = math.sqrt(float(d["variance"]))
        self.steps = [(float(s["start"]), float(s["end"]), float(s["value"])) for s in d["steps"]]
        self.dist_ch = {r: CHANNELS[r][d["channels"]] for r in CHANNELS}
        self.dist_width = {r: len(range(*self.dist_ch[r].indices(STATE_SIZE[r]))) for r in CHANNELS}
        c = cfg["coupling"]
        self.gain = float(c["gain"])
        self.coup_ch = {r: CHANNELS[r][c["channels"]] for r in CHANNELS}
        # coupling partners among all agents of the scenario (some may live in another simulator)
        self.partners = {a.agent_id: [o.agent_id for o in scenario.agents if coupled_with(a, o)] for a in self.agents}
        self.external = {}                    # states of partners simulated elsewhere (per-team split)
        here = set(self.X)
        # per role: every agent a local agent couples with, in a fixed order, and each local agent's
        # partners as row indices into it (in partner order)
        self._role = {o.agent_id: o.role for o in scenario.agents}
        self._universe = {}
        for a in self.agents:
            for p in self.partners[a.agent_id]:
                u = self._universe.setdefault(a.role, [])
                if p not in u:
                    u.append(p)
        self._partner_idx = {a.agent_id: np.array([self._universe[a.role].index(p) for p in self.partners[a.agent_id]],
                                                  dtype=np.intp) for a in self.agents}
        self.shared = sorted({a.agent_id for a in self.agents for o in scenario.agents
                              if o.agent_id not in here and coupled_with(o, a)})
        if any(a.role == "follower" for a in self.agents):
            biped_kernels.warm_up()           # compile / load the RK4 kernel now, not in the first step

    @property
    def t(self) -> float:
        return self.k * self.dt

    def needs_external(self) -> list:
        """Partner agents whose state this simulator does not integrate."""
        mine = set(self.X)
        return sorted({p for ps in self.partners.values() for p in ps if p not in mine})

    def needed_elsewhere(self) -> list:
        """Agents simulated here that are coupling partners of agents simulated elsewhere."""
        return self.shared

    def set_command(self, agent_id: str, U) -> None:
        self.U[agent_id] = np.asarray(U, float)

    def state_of(self, agent_id: str) -> np.ndarray:
        return self.X[agent_id] if agent_id in self.X else self.external[agent_id]

    def exogenous(self) -> dict:
        """agent id -> (disturbance v, coupling term) for the step starting at t_k (drawn once)."""
        t = self.t
        load = sum(v for a, b, v in self.steps if a <= t < b)
        stacked = self._stack_partners() if self.gain else None
        out = {}
        for a in self.agents:
            n = STATE_SIZE[a.role]
            v = np.zeros(n)
            ch = self.dist_ch[a.role]
            noise = self.rng[a.agent_id].standard_normal(self.dist_width[a.role])   # every step (split-invariant)
            v[ch] = self.sigma * noise + load
            c = np.zeros(n)
            if self.gain and self.partners[a.agent_id]:
                cc = self.coup_ch[a.role]
                rows = self._partner_rows(a.agent_id, stacked)
                if rows is not None:           # a partner simulated elsewhere and not heard of yet: skipped
                    # the rows summed in partner order, as sum() over the partners would (bit-identical
                    # to the unsplit simulator's term)
                    c[cc] = self.gain * self.X[a.agent_id][cc] * stacked[a.role][0][rows].sum(axis=0)
            out[a.agent_id] = (v, c)
        return out

    def _stack_partners(self) -> dict:
        """role -> (coupling-channel rows of every coupling partner of that role, known mask):
        one array per step instead of a Python sum over partner slices per agent."""
        out = {}
        for role, ids in self._universe.items():
            cc = self.coup_ch[role]
            M = np.zeros((len(ids), len(range(*cc.indices(STATE_SIZE[role])))))
            known = np.zeros(len(ids), bool)
            for i, p in enumerate(ids):
                x = self.X.get(p)
                if x is None:
                    x = self.external.get(p)
                if x is not None:
                    M[i] = x[cc]
                    known[i] = True
            out[role] = (M, known)
        return out

    def _partner_rows(self, agent_id: str, stacked: dict):
        role = self._role[agent_id]
        idx = self._partner_idx[agent_id]
        known = stacked[role][1][idx]
        if known.all():
            return idx
        return idx[known] if known.any() else None

    def advance(self, exo: dict) -> None:
        """Integrate every plant over [t_k, t_k+1) with the held torques and exogenous terms."""
        h = self.h
        for a in self.agents:
            aid = a.agent_id
            if aid in self.failed:
                continue
            model = self.models[a.role]
            f = model.dynamics
            U = self.U[aid]
            w = exo[aid][0] + exo[aid][1]
            x = self.X[aid]
            try:
                if a.role == "follower":           # fast path: the whole period in one compiled call,
                    x = model.rk4_step(x, U, w, h, self.substeps)     # which flags non-finite states
                else:
                    with np.errstate(over="raise", invalid="raise"):
                        for _ in range(self.substeps):
                            k1 = f(x, U) + w
                            k2 = f(x + 0.5 * h * k1, U) + w
                            k3 = f(x + 0.5 * h * k2, U) + w
                            k4 = f(x + h * k3, U) + w
                            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                    if not np.all(np.isfinite(x)):
                        raise FloatingPointError("state became non-finite")
                peak = float(np.abs(x).max())
                if peak > self.bound:
                    raise FloatingPointError(f"diverged: |X| = {peak:.3g} > plant.divergence_bound "
                                             f"{self.bound:g}; frozen at its last state")
            except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
                self.failed[aid] = f"t={self.t:.3f}: {exc}"
                continue
            self.X[aid] = x
        self.k += 1
