"""The scenario YAML (one source of truth for the launch file and `hybrid-team launch`): what it
builds, and every error refused before anything starts, naming the file and the key."""
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.artifact import write_artifact
from hybrid_team_control.models.biped import Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer
from hybrid_team_control.control.rejoin import RejoinPolicy
from hybrid_team_control.runtime.scenario import ScenarioError, check_gains, load_scenario
from hybrid_team_control.runtime.scenario_config import Respawn

SMALL = "tests/data/scenario_small.yaml"


def _fake_gains(d, leader_hash=None, follower_hash=None):
    hashes = {"leader": leader_hash or TractorTrailer(load_tractor_trailer()).model_hash,
              "follower": follower_hash or Biped(load_biped()).model_hash}
    for role, n, m in (("leader", 15, 2), ("follower", 36, 12)):
        for kind in ("hinf", "h2"):
            write_artifact(d / f"{role}_{kind}.npz", {
                "format_version": np.array(1), "agent_type": np.array(role), "design_kind": np.array(kind),
                "model_hash": np.array(hashes[role]), "K": np.zeros((1, m, n)), "W": np.eye(n),
                "Y": np.zeros((1, m, n)), "vertices_A": np.zeros((1, n, n)),
                "config_yaml": np.array(yaml.safe_dump({
                    "reference_rate": 10.0, "coupling": {"gain": 0.01},
                    "agents": {role: {"coupled_agents": 2 if role == "leader" else 5, "region": []}}}))})
    return d


def _write(tmp_path, mutate, gains_dir=None):
    cfg = yaml.safe_load(open(SMALL))
    cfg["gains"]["dir"] = str(gains_dir or _fake_gains(tmp_path))
    mutate(cfg)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def test_small_scenario_builds_the_agent_set(tmp_path):
    sc = load_scenario(_write(tmp_path, lambda c: None))
    assert sc.agent_ids == ["team1/leader", "team1/follower1", "team1/follower2",
                            "team2/leader", "team2/follower1", "team2/follower2"]
    assert sc.n_steps == 1200 and sc.control_period == pytest.approx(0.01)
    a = sc.agent("team2/follower2")
    assert (a.team, a.index, a.role) == (2, 2, "follower") and a.gains["hinf"].endswith("follower_hinf.npz")
    plan = sc.plan()
    X = sc.initial_state(a, plan)
    assert X.shape == (27,) and np.allclose(X[:12], load_biped().standing_posture)
    assert np.allclose(X[12:15], plan.follower_input(2, 2, 0.0)[:3] + [0.1, -0.05, 0.05])
    L = sc.initial_state(sc.agent("team2/leader"), plan)
    assert np.allclose(L[:2], plan.leader_input(2, 0.0)[:2] + [0.15, -0.1])
    topics = dict(sc.topics())
    assert topics["/team1/follower2/diagnostics"] == "hybrid_team_msgs/msg/ControllerDiagnostics"
    assert topics["/formation/reference"] == "hybrid_team_msgs/msg/FormationReference"
    assert len(topics) == 2 + 4 * 6
    sc2 = sc.with_overrides(gain_kind="h2", duration=3.0)
    assert sc2.gain_kind == "h2" and sc2.n_steps == 300 and sc.gain_kind == "hinf"


@pytest.mark.parametrize("mutate,match", [
    (lambda c: c.update(speed=3), "unknown key 'speed'"),
    (lambda c: c.pop("duration"), "missing key 'duration'"),
    (lambda c: c.update(version=2), "version"),
    (lambda c: c.update(duration=-1), "duration"),
    (lambda c: c["rates"].update(control="fast"), "rates.control"),
    (lambda c: c["rates"].update(integration_step=0.003), "integration_step: must divide"),
    (lambda c: c["rates"].update(frequency=3), "rates: unknown key 'frequency'"),
    (lambda c: c["disturbance"].update(channels="wheels"), "disturbance.channels"),
    (lambda c: c["disturbance"]["steps"].append({"start": 5, "end": 4, "value": 1}), r"steps\[1\]"),
    (lambda c: c["initial_error"].update(leader=[0, 0, 0]), "initial_error.leader: expected 6"),
    (lambda c: c["initial_error"].update(follower=[0, float("nan"), 0]), "initial_error.follower"),
    (lambda c: c["initial_error"].update(per_agent={"team9/leader": [0] * 6}), "team9/leader: no such agent"),
    (lambda c: c["gains"].update(kind="lqr"), "gains.kind"),
    (lambda c: c["formation"]["teams"][1].pop("leader_offset"), "leader_offset"),
    (lambda c: c["formation"]["leader_path"].update(speed=-1), "leader_path.speed"),
    (lambda c: c.update(processes={"agents_per_process": 0}), "agents_per_process"),
    (lambda c: c.update(processes={"teams_per_simulator": 0}), "teams_per_simulator"),
    (lambda c: c.update(processes={"topics": "per_robot"}), "processes.topics"),
    (lambda c: c.update(processes={"batching": True}), "processes: unknown key 'batching'"),
    (lambda c: c.update(processes={"respawn": {"enabled": "yes"}}), "processes.respawn.enabled"),
    (lambda c: c.update(processes={"respawn": {"max_restarts": -1}}), "processes.respawn.max_restarts"),
    (lambda c: c.update(processes={"respawn": {"backoff": float("inf")}}), "processes.respawn.backoff"),
    (lambda c: c.update(processes={"respawn": {"delay": 1}}), "processes.respawn: unknown key 'delay'"),
    (lambda c: c.update(processes={"respawn": [1]}), "processes.respawn: expected a mapping"),
    (lambda c: c["lockstep"].update(liveliness_lease=0), "lockstep.liveliness_lease"),
    (lambda c: c["lockstep"].update(liveliness_lease=3600), "lockstep.liveliness_lease"),
    (lambda c: c.update(failure={"hold_steps": 2.5}), "failure.hold_steps"),
    (lambda c: c.update(failure={"fallback": "stop"}), "failure.fallback"),
    (lambda c: c.update(failure={"retries": 1}), "failure: unknown key 'retries'"),
    (lambda c: c.update(failure={"rejoin_speed": 0}), "failure.rejoin_speed"),
    (lambda c: c.update(failure={"rejoin_speed": 50.0}), "failure.rejoin_speed: expected 0.001 to 10 m/s"),
    (lambda c: c.update(failure={"rejoin_yaw_rate": [1]}), "failure.rejoin_yaw_rate"),
    (lambda c: c.update(failure={"rejoin_min_time": 1e4}), "failure.rejoin_min_time"),
    (lambda c: c.update(failure={"rejoin_after_gap": 0.001}), "failure.rejoin_after_gap: expected 0.02 to 600 s"),
])
def test_bad_scenarios_are_refused_with_file_and_key(tmp_path, mutate, match):
    p = _write(tmp_path, mutate)
    with pytest.raises(ScenarioError, match=match) as exc:
        load_scenario(p)
    assert str(p) in str(exc.value)


def test_failure_policy_and_respawn_defaults_and_partial_sections(tmp_path):
    sc = load_scenario(_write(tmp_path, lambda c: None))
    assert (sc.failure.hold_steps, sc.failure.fallback) == (20, "safe_input")
    assert sc.rejoin == RejoinPolicy(speed=0.1, yaw_rate=0.3, min_time=1.0, after_gap=0.5)
    assert sc.respawn == Respawn(enabled=False, max_restarts=3, backoff=1.0)
    assert sc.lockstep.liveliness_lease == 0.5
    sc = load_scenario(_write(tmp_path, lambda c: c.update(processes={"respawn": {"enabled": True}})))
    assert sc.respawn == Respawn(enabled=True, max_restarts=3, backoff=1.0)     # the rest defaulted
    w, r = sc.command_qos(writer=True), sc.command_qos(writer=False)
    assert w.liveliness_lease == r.liveliness_lease == 0.5 and w.depth == 1000 and r.depth == 10


def test_malformed_yaml_and_missing_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("version: 1\nformation: [unclosed\n")
    with pytest.raises(ScenarioError, match="malformed YAML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario(tmp_path / "none.yaml")


def test_missing_and_stale_gains_are_refused(tmp_path):
    g = tmp_path / "g"
    g.mkdir()
    p = _write(tmp_path, lambda c: None, gains_dir=g)
    with pytest.raises(ScenarioError, match="gain file not found"):
        load_scenario(p)
    _fake_gains(g, follower_hash="0" * 64)
    with pytest.raises(ScenarioError, match="stale gains"):
        load_scenario(p)
    _fake_gains(g)
    (g / "leader_hinf.npz").write_bytes((g / "follower_hinf.npz").read_bytes())
    with pytest.raises(ScenarioError, match="is a follower design"):
        check_gains(load_scenario(p, check_gain_files=False))


def test_the_gait_section_sets_the_followers_gait(tmp_path):
    """`gait:` overrides GaitParams (N22, N29) for every follower controller; bad keys and values are
    refused naming the key; a position gain the follower certificate does not hold with is refused
    before anything starts (N29), a certified one (or 0, the gait of N22) is accepted."""
    from hybrid_team_control.runtime.controller import AgentController
    sc = load_scenario(_write(tmp_path, lambda c: None))
    assert sc.gait_params.position_gain == 0.5 and sc.gait_params.step_period == 0.4     # the defaults
    for bad, match in (({"stride": 0.1}, r"s.yaml: gait.stride: unknown key"),
                       ({"position_gain": "fast"}, r"s.yaml: gait.position_gain: expected a number"),
                       ({"position_gain": -1.0}, r"s.yaml: gait.position_gain: invalid value")):
        with pytest.raises(ScenarioError, match=match):
            load_scenario(_write(tmp_path, lambda c: c.update(gait=bad)))
    committed = "design/gains"
    sc0 = load_scenario(_write(tmp_path, lambda c: c.update(gait={"position_gain": 0.0}), gains_dir=committed))
    spec = sc0.agent("team1/follower1")
    ctrl = AgentController.create(spec.agent_id, "follower", spec.gains["hinf"], sc0.control_period,
                                  gait_params=sc0.gait_params)
    assert ctrl.es.gait.params.position_gain == 0.0
    with pytest.raises(ScenarioError, match=r"gait.position_gain 100: the h2 follower certificate .* does not hold"):
        load_scenario(_write(tmp_path, lambda c: (c.update(gait={"position_gain": 100.0}), c["gains"].update(kind="h2")),
                             gains_dir=committed))
    load_scenario(_write(tmp_path, lambda c: c.update(gait={"position_gain": 2.0}), gains_dir=committed))   # H-inf holds


@pytest.mark.slow              # in the full suite, not in --quick
def test_random_mutations_of_the_paper_scenario_are_loaded_or_refused_never_crash():
    """300 random leaf mutations of paper.yaml (lists, mappings, strings, inf, nan, +-1e308, None,
    booleans, keyframe lists where a number belongs): each loads, or is refused with a
    ScenarioError; no other exception, no numpy overflow warning (issue 16)."""
    import copy
    import random
    import warnings

    import yaml

    from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario
    paper = Path("ros_ws/src/hybrid_team_control/scenarios/paper.yaml")
    base = yaml.safe_load(paper.read_text())
    junk = [[1, 2], {"a": 1}, "text", float("inf"), float("nan"), 1e308, -1e308, -1, 0, None, True, [],
            1e300, [[0, [1, 2]], [float("inf"), [0, 0]]]]

    def leaves(d, path=()):
        if isinstance(d, dict):
            for k, v in d.items():
                yield from leaves(v, path + (k,))
        elif isinstance(d, list):
            for i, v in enumerate(d):
                yield from leaves(v, path + (i,))
        else:
            yield path
    paths, rng, refused = list(leaves(base)), random.Random(16), 0
    for _ in range(300):
        cfg = copy.deepcopy(base)
        p = rng.choice(paths)
        node = cfg
        for k in p[:-1]:
            node = node[k]
        node[p[-1]] = rng.choice(junk)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                load_scenario(paper, check_gain_files=False, text=yaml.safe_dump(cfg))
            except ScenarioError:
                refused += 1
    assert refused > 150                   # most mutations are wrong, and said so


@pytest.mark.parametrize("key, value, named", [
    (("formation", "offset_transition_time"), 1e308, "formation.offset_transition_time"),
    (("disturbance", "steps", 0, "end"), {"a": 1}, "disturbance.steps[0].end"),
    (("formation", "leader_path", "amplitude"), 1e300, "formation.leader_path.amplitude"),
])
def test_absurd_or_mistyped_values_are_refused_with_their_key(key, value, named):
    import yaml

    from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario
    paper = Path("ros_ws/src/hybrid_team_control/scenarios/paper.yaml")
    cfg = yaml.safe_load(paper.read_text())
    node = cfg
    for k in key[:-1]:
        node = node[k]
    node[key[-1]] = value
    with pytest.raises(ScenarioError, match=re.escape(named)):
        load_scenario(paper, check_gain_files=False, text=yaml.safe_dump(cfg))
