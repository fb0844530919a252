"""Formation as the robots see it (issue 15 item 7): the position error relative to the actual pose of
the leader (followers, (30)) and of team 1's leader (leaders, (29)), on synthetic recordings whose
leaders are off their references."""
import numpy as np
import pytest
import yaml

from hybrid_team_control.control.reference import FormationPlan
from hybrid_team_control.models.params import load_tractor_trailer
from hybrid_team_sim.recording.run_data import AgentSeries, RunData
from hybrid_team_sim.report.formation_error import (formation_error, formation_markdown, formation_metrics,
                                                    formation_series, rotate)

FORMATION = yaml.safe_load("""
leader_path: {type: sine, length: 20.0, amplitude: 0.5, wavelength: 10.0, speed: 0.2, ramp_time: 2.0}
duration: 20.0
offset_transition_time: 5.0
obstacles: [{center: [-0.35, 0.54], radius: 0.2}]        # on team 1 follower 1's route: a detour
teams:
  - followers:
      - {offset: {frame: leader, keyframes: [[0, [-1.0, 0.5]], [8, [-1.2, 0.8]]]}}
      - {offset: [-1.0, -0.5]}
  - leader_offset: [[0, [0.0, 3.0]], [6, [0.5, 3.0]]]
    followers:
      - {offset: {frame: leader, keyframes: [[0, [-1.0, 0.0]]]}}
      - {offset: {frame: leader, keyframes: [[0, [-2.0, 0.3]]]}}
""")
LEADER_FRAME = {(1, 1): True, (1, 2): False, (2, 1): True, (2, 2): True}
T = np.arange(0.0, 20.0, 0.05)


@pytest.fixture(scope="module")
def plan():
    p = FormationPlan.from_config(FORMATION, load_tractor_trailer().d)
    assert not p.detour(1, 1).is_zero                    # the detour term is exercised
    return p


def leader_states(plan, deviation):
    """{team: (N, 6) actual leader states}: the reference pose r_{0,i} plus deviation[i] = (dx, dy, dphi)."""
    out = {}
    for i in (1, 2):
        r = plan.leader_input(i, T)
        X = np.column_stack([r[:, :4], r[:, 4:6]])
        dx, dy, dphi = deviation.get(i, (0.0, 0.0, 0.0))
        X[:, 0] += dx
        X[:, 1] += dy
        X[:, 2:4] += dphi
        out[i] = X
    return out


def place_relative_to_actual(plan, i, j, X0):
    """The follower's planned place with the actual leader, written independently of the module: the
    plan's own offset from its reference leader (follower_input − P1[r_{0,i}] − detour) turned by the
    heading difference when leader-frame, put on the actual trailer point, plus the detour."""
    ref = plan.leader_input(i, T)
    o = plan.detour(i, j).evaluate(T)[0]
    rel = plan.follower_input(i, j, T)[:, :2] - ref[:, :2] - o
    if LEADER_FRAME[(i, j)]:
        rel = rotate(X0[:, 2] - ref[:, 2], rel)
    return X0[:, :2] + rel + o


def make_run(plan, leaders, followers, with_scenario=True):
    step = np.arange(T.size)
    agents = {}
    for i in (1, 2):
        aid = f"team{i}/leader"
        agents[aid] = AgentSeries(aid, i, 0, "leader", state_t=T, state_step=step, state=leaders[i])
        for j in (1, 2):
            X = np.zeros((T.size, 27))
            X[:, 12:14] = followers[(i, j)]
            fid = f"team{i}/follower{j}"
            agents[fid] = AgentSeries(fid, i, j, "follower", state_t=T, state_step=step, state=X)
    meta = {"hybrid_team": {"scenario_yaml": yaml.safe_dump({"version": 1, "formation": FORMATION})}} \
        if with_scenario else {}
    offs = plan.offsets(T)
    return RunData(path="synthetic.mcap", agents=agents, reference_t=T, r01=plan.leader_input(1, T),
                   offsets=offs, clock=T, metadata=meta, message_counts={})


def test_pure_formation_error_rotates_leader_frame_offsets_only():
    pos = np.array([[1.0, 1.0]])
    assert formation_error(pos, [[1.0, 0.0]], [np.pi / 2], [[1.0, 0.0]], True) == pytest.approx(np.zeros((1, 2)))
    assert formation_error(pos, [[1.0, 0.0]], [np.pi / 2], [[0.0, 1.0]], False) == pytest.approx(np.zeros((1, 2)))
    assert formation_error(pos, [[0.0, 0.0]], [0.0], [[0.5, 1.0]], False, [[0.5, 0.0]]) == \
        pytest.approx(np.zeros((1, 2)))


def test_zero_when_the_followers_keep_their_place_at_the_actual_leader(plan):
    """Both leaders off their references (position and heading): followers placed by the plan's
    offsets at the actual leader (and leader 2 at team 1's actual leader) have no formation error."""
    dev = {1: (0.3, -0.4, 0.15), 2: (0.0, 0.0, -0.1)}
    L = leader_states(plan, dev)
    ref1 = plan.leader_input(1, T)
    rel = plan.leader_input(2, T)[:, :2] - ref1[:, :2]          # world-frame d_{0,2}: not rotated
    L[2][:, :2] = L[1][:, :2] + rel
    F = {(i, j): place_relative_to_actual(plan, i, j, L[i]) for i in (1, 2) for j in (1, 2)}
    res = formation_metrics(make_run(plan, L, F))
    for aid, row in res.items():
        if aid == "team1/leader":
            assert row["available"] is False and "formation's reference" in row["reason"]
            continue
        assert row["available"] and row["source"].startswith("scenario")
        assert row["position_m"]["max"] < 1e-9, aid
    assert res["team1/follower1"]["detour_included"] and res["team1/follower1"]["detour_nonzero"]
    assert res["team1/follower1"]["anchor"] == "team1/leader" and res["team2/leader"]["anchor"] == "team1/leader"


def test_followers_tracking_the_plan_are_off_by_the_leaders_error(plan):
    """Leader 2 0.6 m off its reference, its followers exactly on the plan: they are 0.6 m from
    their places relative to the actual leader (the issue's example), and so is leader 2 from its
    place relative to team 1's leader; team 1 (leader on its reference) has none."""
    L = leader_states(plan, {2: (0.36, -0.48, 0.0)})
    F = {(i, j): plan.follower_input(i, j, T)[:, :2] for i in (1, 2) for j in (1, 2)}
    for with_scenario in (True, False):                  # the plan, or the recorded offsets
        res = formation_metrics(make_run(plan, L, F, with_scenario))
        for aid in ("team2/leader", "team2/follower1", "team2/follower2"):
            p = res[aid]["position_m"]
            assert p["rms"] == pytest.approx(0.6) and p["max"] == pytest.approx(0.6)
            assert p["final"] == pytest.approx(0.6)
        for aid in ("team1/follower1", "team1/follower2"):
            assert res[aid]["position_m"]["max"] < 1e-9
        assert res["team2/follower1"]["source"].startswith("scenario" if with_scenario else "recorded")
    L = leader_states(plan, {2: (0.36, -0.48, 0.2)})     # the heading error turns the leader-frame offsets
    res = formation_metrics(make_run(plan, L, F))
    assert res["team2/follower2"]["position_m"]["final"] > res["team2/follower1"]["position_m"]["final"] > 0.6


def test_markdown_and_unavailable_anchor(plan):
    L = leader_states(plan, {})
    F = {(i, j): plan.follower_input(i, j, T)[:, :2] for i in (1, 2) for j in (1, 2)}
    run = make_run(plan, L, F)
    m = {"agents": {aid: {"role": a.role, "formation_error": row}
                    for (aid, a), row in zip(run.agents.items(), formation_metrics(run).values())}}
    md = "\n".join(formation_markdown(m))
    assert "| team2/follower1 | team2/leader |" in md and "formation's reference" in md
    del run.agents["team2/leader"]
    s = formation_series(run, run.agents["team2/follower1"])
    assert s["available"] is False and "team2/leader not recorded" in s["reason"]
