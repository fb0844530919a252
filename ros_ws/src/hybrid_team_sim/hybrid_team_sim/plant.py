"""The plant simulator's physics as a pure class: every agent's true plant (25)/(26) under
zero-order-hold torques, the external disturbance v and the co-channel coupling
sum_k f_{j,k,i}(X_j) X_k among agents that communicate (Assumption III.A.3: leaders across teams,
followers within a team), f(X) = gain diag(X) (Section VI).

Per control step [t_k, t_k+1): the torque, the disturbance sample and the coupling term (from the
states at t_k) are held; each plant is integrated with classical RK4 at `integration_step` (N23),
by one compiled call per control period (`Biped.rk4_step`, `TractorTrailer.rk4_step`: RK4 over
the models' flows).  The coupling terms of each role come from one compiled call
(plant_kernels.py).
Random numbers come from one generator per agent seeded by (seed, team, index), so a run split
over several simulator processes draws exactly what the single simulator draws.
"""
from __future__ import annotations

import math

import numpy as np

from hybrid_team_control.models import biped_kernels, tractor_trailer_kernels
from hybrid_team_control.models.biped import Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer
from hybrid_team_control.models.roles import STATE_SIZE, TORQUE_SIZE
from hybrid_team_control.runtime.scenario import CHANNELS, Scenario

from . import plant_kernels



def coupled_with(agent, other) -> bool:
    """Assumption III.A.3: leaders of different teams; followers of the same team."""
    if agent.agent_id == other.agent_id or agent.role != other.role:
        return False
    return agent.role == "leader" or agent.team == other.team


class PlantSimulator:
    def __init__(self, scenario: Scenario, agent_ids=None):
        self.sc = scenario
        cfg = scenario.config
        true = cfg.plant.model_mismatch
        self.models = {"leader": TractorTrailer(load_tractor_trailer(true_plant=true)),
                       "follower": Biped(load_biped(true_plant=true))}
        ids = scenario.agent_ids if agent_ids is None else list(agent_ids)
        self.agents = [scenario.agent(a) for a in ids]            # simulated here
        plan = scenario.plan()
        self.X = {a.agent_id: scenario.initial_state(a, plan) for a in self.agents}
        self.U = {a.agent_id: np.zeros(TORQUE_SIZE[a.role]) for a in self.agents}
        self.rng = {a.agent_id: np.random.default_rng([cfg.seed, a.team, a.index]) for a in self.agents}
        self.dt = scenario.control_period
        self.h = cfg.rates.integration_step
        self.substeps = int(round(self.dt / self.h))
        # a state entry beyond this (m, rad, m/s, rad/s) means the agent has diverged: it is frozen
        # at its last state inside the range and reported, instead of integrating towards overflow
        self.bound = cfg.plant.divergence_bound
        self.k = 0
        self.failed = {}                      # agent id -> reason (state frozen)
        d = cfg.disturbance
        self.sigma = math.sqrt(d.variance)
        self.steps = [(s.start, s.end, s.value) for s in d.steps]
        self.dist_ch = {r: CHANNELS[r][d.channels] for r in CHANNELS}
        self.dist_width = {r: len(range(*self.dist_ch[r].indices(STATE_SIZE[r]))) for r in CHANNELS}
        c = cfg.coupling
        self.gain = c.gain
        self.coup_ch = {r: CHANNELS[r][c.channels] for r in CHANNELS}
        # coupling partners among all agents of the scenario (some may live in another simulator)
        self.partners = {a.agent_id: [o.agent_id for o in scenario.agents if coupled_with(a, o)] for a in self.agents}
        self.external = {}                    # states of partners simulated elsewhere (per-team split)
        here = set(self.X)
        # per role: the agents simulated here (row i = the i-th of them), their generators, the rows of
        # the coupling sums (those agents, then their partners simulated elsewhere) and each local
        # agent's partners as row indices (CSR, partner order)
        self._groups = {}
        for role in CHANNELS:
            local = [a.agent_id for a in self.agents if a.role == role]
            if not local:
                continue
            rows = local + list(dict.fromkeys(p for aid in local for p in self.partners[aid] if p not in here))
            at = {p: i for i, p in enumerate(rows)}
            indptr = np.cumsum([0] + [len(self.partners[aid]) for aid in local], dtype=np.intp)
            indices = np.array([at[p] for aid in local for p in self.partners[aid]], dtype=np.intp)
            self._groups[role] = (local, [self.rng[aid] for aid in local], rows, indptr, indices)
        self.shared = sorted({a.agent_id for a in self.agents for o in scenario.agents
                              if o.agent_id not in here and coupled_with(o, a)})
        # compile / load the kernels now, not in the first step
        if "follower" in self._groups:
            biped_kernels.warm_up()
        if "leader" in self._groups:
            tractor_trailer_kernels.warm_up()
        plant_kernels.warm_up()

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
        terms = {}
        for role, (local, gens, rows, indptr, indices) in self._groups.items():
            noise = np.empty((len(local), self.dist_width[role]))
            for gen, row in zip(gens, noise):
                gen.standard_normal(out=row)                  # every step (split-invariant)
            V = np.zeros((len(local), STATE_SIZE[role]))
            V[:, self.dist_ch[role]] = self.sigma * noise + load
            C = np.zeros_like(V)
            if self.gain:          # a partner simulated elsewhere and not heard of yet is skipped
                M, known = self._stack(local, rows, V.shape[1])
                first, stop, _ = self.coup_ch[role].indices(V.shape[1])
                plant_kernels.coupling(M, known, indptr, indices, self.gain, first, stop, C)
            terms.update(zip(local, zip(V, C)))
        return {a.agent_id: terms[a.agent_id] for a in self.agents}

    def _stack(self, local: list, rows: list, n: int) -> tuple:
        """(states of `rows`, known mask): `local` first, then partners simulated elsewhere, zero
        and not known while their state has not arrived."""
        M = np.zeros((len(rows), n))
        M[:len(local)] = [self.X[aid] for aid in local]
        known = np.arange(len(rows)) < len(local)
        for i in range(len(local), len(rows)):
            x = self.external.get(rows[i])
            if x is not None:
                M[i] = x
                known[i] = True
        return M, known

    def advance(self, exo: dict) -> None:
        """Integrate every plant over [t_k, t_k+1) with the held torques and exogenous terms."""
        h = self.h
        for a in self.agents:
            aid = a.agent_id
            if aid in self.failed:
                continue
            w = exo[aid][0] + exo[aid][1]
            try:           # the whole period in one compiled call, which flags non-finite states
                x = self.models[a.role].rk4_step(self.X[aid], self.U[aid], w, h, self.substeps)
                peak = float(np.abs(x).max())
                if peak > self.bound:
                    raise FloatingPointError(f"diverged: |X| = {peak:.3g} > plant.divergence_bound "
                                             f"{self.bound:g}; frozen at its last state")
            except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
                self.failed[aid] = f"t={self.t:.3f}: {exc}"
                continue
            self.X[aid] = x
        self.k += 1
