"""PlantSimulator.exogenous (compiled coupling sums, plant_kernels.py) is bit-identical to the
per-agent numpy algorithm it replaced, for the paper scenario in one simulator and split over
several, with partner states simulated elsewhere known or not."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.models.roles import STATE_SIZE
from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_sim.plant import PlantSimulator

PAPER = Path("ros_ws/src/hybrid_team_control/scenarios/paper.yaml")


class ReferenceExogenous:
    """The former PlantSimulator.exogenous over a simulator's state and generators."""

    def __init__(self, sim):
        self.sim = sim
        self.role = {o.agent_id: o.role for o in sim.sc.agents}
        self.universe = {}
        for a in sim.agents:
            for p in sim.partners[a.agent_id]:
                u = self.universe.setdefault(a.role, [])
                if p not in u:
                    u.append(p)
        self.partner_idx = {a.agent_id: np.array([self.universe[a.role].index(p) for p in sim.partners[a.agent_id]],
                                                 dtype=np.intp) for a in sim.agents}

    def __call__(self) -> dict:
        sim = self.sim
        t = sim.t
        load = sum(v for a, b, v in sim.steps if a <= t < b)
        stacked = self.stack_partners() if sim.gain else None
        out = {}
        for a in sim.agents:
            n = STATE_SIZE[a.role]
            v = np.zeros(n)
            ch = sim.dist_ch[a.role]
            noise = sim.rng[a.agent_id].standard_normal(sim.dist_width[a.role])
            v[ch] = sim.sigma * noise + load
            c = np.zeros(n)
            if sim.gain and sim.partners[a.agent_id]:
                cc = sim.coup_ch[a.role]
                rows = self.partner_rows(a.agent_id, stacked)
                if rows is not None:
                    c[cc] = sim.gain * sim.X[a.agent_id][cc] * stacked[a.role][0][rows].sum(axis=0)
            out[a.agent_id] = (v, c)
        return out

    def stack_partners(self) -> dict:
        sim = self.sim
        out = {}
        for role, ids in self.universe.items():
            cc = sim.coup_ch[role]
            M = np.zeros((len(ids), len(range(*cc.indices(STATE_SIZE[role])))))
            known = np.zeros(len(ids), bool)
            for i, p in enumerate(ids):
                x = sim.X.get(p)
                if x is None:
                    x = sim.external.get(p)
                if x is not None:
                    M[i] = x[cc]
                    known[i] = True
            out[role] = (M, known)
        return out

    def partner_rows(self, agent_id: str, stacked: dict):
        role = self.role[agent_id]
        idx = self.partner_idx[agent_id]
        known = stacked[role][1][idx]
        if known.all():
            return idx
        return idx[known] if known.any() else None


def _paper(tmp_path, **changes):
    cfg = yaml.safe_load(PAPER.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    for key, value in changes.items():
        cfg[key].update(value)
    p = tmp_path / "paper.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return load_scenario(p, check_gain_files=False)


def _compare(sc, ids, steps, missing=0.0, seed=0):
    """`steps` calls of the new and the reference exogenous on twin simulators with the same random
    states (and the same step times, some in the step-load window); each external partner state
    absent with probability `missing`.  Returns how many coupling terms were non-zero."""
    rng = np.random.default_rng(seed)
    new, old = PlantSimulator(sc, ids), PlantSimulator(sc, ids)
    ref = ReferenceExogenous(old)
    assert old.needs_external() == new.needs_external()
    nonzero, previous = 0, None
    for _ in range(steps):
        k = int(rng.integers(5990, 6510))                 # around the 60-65 s step load
        states = {a.agent_id: 3.0 * rng.standard_normal(STATE_SIZE[a.role]) for a in sc.agents}
        heard = [p for p in new.needs_external() if rng.random() >= missing]
        for sim in (new, old):
            sim.k = k
            sim.X = {aid: states[aid].copy() for aid in sim.X}
            sim.external = {p: states[p].copy() for p in heard}
        got, want = new.exogenous(), ref()
        assert list(got) == list(want)
        for aid, (v, c) in want.items():
            assert np.array_equal(got[aid][0], v) and np.array_equal(got[aid][1], c), aid
            nonzero += bool(np.any(c))
        if previous is not None:                          # handed-out arrays are not reused
            for aid, (v, c) in previous[0].items():
                assert np.array_equal(v, previous[1][aid][0]) and np.array_equal(c, previous[1][aid][1])
        previous = (got, {aid: (v.copy(), c.copy()) for aid, (v, c) in got.items()})
    return nonzero


@pytest.mark.parametrize("changes", [{}, {"coupling": {"channels": "all"}, "disturbance": {"channels": "all"}},
                                     {"coupling": {"gain": 0.0}}])
def test_single_simulator_matches_the_reference(tmp_path, changes):
    sc = _paper(tmp_path, **changes)
    assert len(sc.agents) == 21
    nonzero = _compare(sc, None, 300)
    assert nonzero == (0 if changes.get("coupling", {}).get("gain") == 0.0 else 300 * 21)


def test_per_team_split_matches_the_reference_with_missing_partner_states(tmp_path):
    sc = _paper(tmp_path)
    for team in (1, 2, 3):
        ids = [a.agent_id for a in sc.agents if a.team == team]
        assert _compare(sc, ids, 150, missing=0.4, seed=team) > 0


def test_irregular_split_matches_the_reference_with_missing_partner_states(tmp_path):
    """Followers of one team over two simulators: partial sums over the known partners."""
    sc = _paper(tmp_path)
    ids = ["team1/leader", "team1/follower1", "team1/follower3", "team1/follower4", "team2/follower2"]
    for missing in (0.0, 0.5, 1.0):
        _compare(sc, ids, 150, missing=missing, seed=int(10 * missing))
