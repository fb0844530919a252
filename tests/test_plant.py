"""The plant simulator's physics (hybrid_team_sim.plant): integration accuracy by step halving,
determinism, the disturbance and coupling terms, per-team split invariance, a failing plant."""
import numpy as np
import pytest
import yaml

from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_sim.plant import PlantSimulator, coupled_with

SMALL = "tests/data/scenario_small.yaml"


def _scenario(tmp_path, **changes):
    cfg = yaml.safe_load(open(SMALL))
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key].update(value)
        else:
            cfg[key] = value
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return load_scenario(p, check_gain_files=False)


def _torques(sim, k):
    """Smooth open-loop torques: wheels push forward; joints hold the posture against gravity."""
    out = {}
    for a in sim.agents:
        if a.role == "leader":
            out[a.agent_id] = np.array([0.3 + 0.1 * np.sin(0.7 * k * sim.dt), 0.3])
        else:
            m = sim.models["follower"]
            X = sim.X[a.agent_id]
            acc = 0.2 * np.cos(3.0 * k * sim.dt) * np.r_[np.ones(8), np.zeros(4)]   # bounded leg sway
            out[a.agent_id] = m.inverse_dynamics(acc, X[15:27], X[:12])
    return out


def _run(sim, n):
    for k in range(n):
        for aid, U in _torques(sim, k).items():
            sim.set_command(aid, U)
        sim.advance(sim.exogenous())
    return {a: x.copy() for a, x in sim.X.items()}


def test_rk4_step_halving_shows_fourth_order(tmp_path):
    ids = ["team1/leader", "team1/follower1"]
    finals = {}
    for h in (0.01, 0.005, 0.0025):
        sc = _scenario(tmp_path, rates={"control": 100.0, "integration_step": h},
                       disturbance={"variance": 0.0, "steps": []}, coupling={"gain": 0.0})
        finals[h] = _run(PlantSimulator(sc, ids), 100)            # 1 s
    for aid in ids:
        e1 = np.abs(finals[0.01][aid] - finals[0.0025][aid]).max()
        e2 = np.abs(finals[0.005][aid] - finals[0.0025][aid]).max()
        assert e2 < 1e-6, (aid, e2)                               # default 5 ms step is accurate
        assert e1 / e2 > 8.0, (aid, e1, e2)                       # ~16 for a 4th-order method


def test_same_seed_same_states_and_split_draws_the_same(tmp_path):
    sc = _scenario(tmp_path, disturbance={"variance": 0.1})
    a = _run(PlantSimulator(sc), 30)
    b = _run(PlantSimulator(sc), 30)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # one team alone, its partner leader's states given from outside: identical disturbance draws
    full = PlantSimulator(sc)
    team2 = PlantSimulator(sc, [x.agent_id for x in sc.agents if x.team == 2])
    assert team2.needs_external() == ["team1/leader"]
    team2.external["team1/leader"] = full.X["team1/leader"]
    e_full, e_split = full.exogenous(), team2.exogenous()
    for aid in e_split:
        assert np.array_equal(e_full[aid][0], e_split[aid][0]) and np.array_equal(e_full[aid][1], e_split[aid][1])
    c = _scenario(tmp_path, seed=12, disturbance={"variance": 0.1})
    assert not np.array_equal(PlantSimulator(c).exogenous()["team1/leader"][0], e_full["team1/leader"][0])


def test_disturbance_channels_steps_and_coupling_terms(tmp_path):
    sc = _scenario(tmp_path, disturbance={"variance": 0.0, "steps": [{"start": 0.0, "end": 0.05, "value": -0.2}]},
                   coupling={"gain": 0.01, "channels": "all"})
    sim = PlantSimulator(sc)
    exo = sim.exogenous()
    v, c = exo["team1/leader"]
    assert np.allclose(v, [0, 0, 0, 0, -0.2, -0.2])              # velocity rows only
    vf, _ = exo["team1/follower2"]
    assert np.allclose(vf[15:], -0.2) and not np.any(vf[:15])
    # leaders couple across teams, followers within their team (Assumption III.A.3)
    X = sim.X
    assert np.allclose(c, 0.01 * X["team1/leader"] * X["team2/leader"])
    cf = exo["team1/follower1"][1]
    assert np.allclose(cf, 0.01 * X["team1/follower1"] * X["team1/follower2"])
    ag = {a.agent_id: a for a in sc.agents}
    assert coupled_with(ag["team1/leader"], ag["team2/leader"])
    assert not coupled_with(ag["team1/follower1"], ag["team2/follower1"])
    assert not coupled_with(ag["team1/leader"], ag["team1/follower1"])
    for _ in range(6):
        sim.advance(sim.exogenous())
    assert not np.any(sim.exogenous()["team1/leader"][0])        # the step load ended at 0.05 s


def test_a_diverging_plant_is_frozen_and_reported_not_crashing(tmp_path):
    sc = _scenario(tmp_path, disturbance={"variance": 0.0, "steps": []})
    sim = PlantSimulator(sc, ["team1/leader", "team1/follower1"])
    sim.set_command("team1/follower1", np.full(12, 1e9))
    sim.set_command("team1/leader", np.array([0.1, 0.1]))
    for _ in range(20):
        sim.advance(sim.exogenous())
    assert "team1/follower1" in sim.failed and "team1/leader" not in sim.failed
    assert np.all(np.isfinite(sim.X["team1/follower1"])) and sim.k == 20


def test_a_plant_leaving_the_divergence_bound_is_frozen_inside_it(tmp_path):
    """A state that grows without becoming non-finite (a fallen biped under a held torque) is
    frozen at its last state inside plant.divergence_bound, with the reason."""
    sc = _scenario(tmp_path, disturbance={"variance": 0.0, "steps": []}, plant={"divergence_bound": 50.0})
    sim = PlantSimulator(sc, ["team1/leader"])
    sim.set_command("team1/leader", np.array([40.0, 40.0]))        # accelerates without bound
    n = 0
    while "team1/leader" not in sim.failed and n < 5000:
        sim.advance(sim.exogenous())
        n += 1
    assert "diverged" in sim.failed["team1/leader"] and "divergence_bound 50" in sim.failed["team1/leader"]
    X = sim.X["team1/leader"].copy()
    assert 0.0 < np.abs(X).max() <= 50.0
    sim.advance(sim.exogenous())
    assert np.array_equal(sim.X["team1/leader"], X)                # frozen
    with pytest.raises(ValueError, match="plant.divergence_bound"):
        _scenario(tmp_path, plant={"divergence_bound": -1.0})


def test_compiled_integration_is_the_rk4_loop_over_the_flow(tmp_path):
    """advance integrates every plant by one compiled call per period (Biped.rk4_step,
    TractorTrailer.rk4_step); it must be the RK4 loop over the model's `dynamics` with the held
    torque and exogenous term, for both roles."""
    sc = _scenario(tmp_path, disturbance={"variance": 0.1}, coupling={"gain": 0.01, "channels": "all"})
    sim = PlantSimulator(sc)
    h = sim.h
    for k in range(10):
        for aid, U in _torques(sim, k).items():
            sim.set_command(aid, U)
        exo = sim.exogenous()
        before = {aid: x.copy() for aid, x in sim.X.items()}
        sim.advance(exo)
        for a in sim.agents:
            model = sim.models[a.role]
            x, U, w = before[a.agent_id], sim.U[a.agent_id], exo[a.agent_id][0] + exo[a.agent_id][1]
            for _ in range(sim.substeps):
                k1 = model.dynamics(x, U) + w
                k2 = model.dynamics(x + 0.5 * h * k1, U) + w
                k3 = model.dynamics(x + 0.5 * h * k2, U) + w
                k4 = model.dynamics(x + h * k3, U) + w
                x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            assert np.abs(sim.X[a.agent_id] - x).max() <= 1e-12 * max(1.0, np.abs(x).max())
    assert not sim.failed


def test_the_simulator_node_publishes_a_frozen_agent_as_status_frozen(tmp_path, backend):
    """SimulatorHost over real DDS in this process (each backend): the AgentState of an agent the plant froze
    carries STATUS_FROZEN (what the recording and the report read), the others STATUS_INTEGRATED;
    the same with per-team arrays."""
    from hybrid_team_control.transport import qos
    from hybrid_team_control.transport.node import create_node
    from hybrid_team_sim.lockstep import SimulatorHost
    for topics in ("per_agent", "per_team"):
        sc = _scenario(tmp_path, processes={"topics": topics})
        node = create_node(f"status_{topics}")
        try:
            sim = PlantSimulator(sc, [a.agent_id for a in sc.agents if a.team == 1])
            host = SimulatorHost(node, sim)
            got = []
            if topics == "per_agent":
                for a in sim.agents:
                    node.create_subscription("hybrid_team_msgs/msg/AgentState", f"/{a.agent_id}/state",
                                             got.append, qos.STATE)
            else:
                node.create_subscription("hybrid_team_msgs/msg/AgentStateArray", "/team1/states",
                                         lambda m: got.extend(m.states), qos.STATE)
            assert node.wait_for(lambda: host.state_out.matched(1), 10.0)
            sim.failed["team1/follower2"] = "t=0.000: diverged (test)"
            host.publish_states()
            assert node.wait_for(lambda: len(got) == len(sim.agents), 10.0), topics
            status = {m.agent_id: int(m.status) for m in got}
            assert status == {a.agent_id: int(a.agent_id == "team1/follower2") for a in sim.agents}, topics
        finally:
            node.destroy()


def test_ground_truth_is_built_only_for_subscribed_topics(tmp_path, backend, monkeypatch):
    """The injected terms of an agent nobody subscribes to are not built (N27 (d)); once a
    subscriber is matched they are, for that agent only; the exogenous terms are drawn either way."""
    from hybrid_team_control.runtime.agent_topics import Outbox
    from hybrid_team_control.transport import qos
    from hybrid_team_control.transport.node import create_node
    from hybrid_team_sim.lockstep import SimulatorHost
    monkeypatch.setattr(Outbox, "SUBSCRIBED_RECHECK_S", 0.0)
    sc = _scenario(tmp_path)
    node = create_node("ground_truth")
    try:
        sim = PlantSimulator(sc, [a.agent_id for a in sc.agents if a.team == 1])
        host = SimulatorHost(node, sim)
        exo, msgs = host.injected()
        assert len(exo) == len(sim.agents) and msgs == []
        got = []
        node.create_subscription("hybrid_team_msgs/msg/InjectedTerms", "/team1/follower1/injected",
                                 got.append, qos.STATE)
        assert node.wait_for(lambda: host.inj_out.subscribed("team1/follower1"), 10.0)
        exo, msgs = host.injected()
        assert [aid for aid, _ in msgs] == ["team1/follower1"]
        np.testing.assert_array_equal(msgs[0][1].coupling, exo["team1/follower1"][1])
    finally:
        node.destroy()
