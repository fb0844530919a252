"""Certificate coverage (issue 15 item 1): the fraction of control steps inside the certified region
of the gain artifact, on arrays with known in/out samples, on a recorded agent, on the committed
artifacts' region, and through `hybrid-team report` on a recorded MCAP."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_sim.recording.run_data import AgentSeries
from hybrid_team_sim.report.coverage import (BoxCoordinate, agent_coverage, certified_region, coverage,
                                             coverage_markdown, coverage_summary, format_region)

GAINS = Path(__file__).resolve().parents[1] / "design" / "gains"

T = np.arange(10.0)                                    # one step a second, 0..9 s: 5 of them from 5 s on
COORDS = [BoxCoordinate("a", 0, -1.0, 1.0),                                # scheduled e[0]
          BoxCoordinate("b = e2 - e1", 2, 0.0, 1.0, minus_index=1),        # scheduled difference
          BoxCoordinate("c", 3, -0.5, 0.5, kind="region"),
          BoxCoordinate("heading", 4, -3.14159, 3.14159, kind="region")]   # full turn: any angle


def states(n=10):
    E = np.zeros((n, 5))
    E[:, 1], E[:, 2] = 1.0, 1.5                        # b = 0.5 inside
    E[:, 4] = np.linspace(-7.0, 7.0, n)                # headings beyond ±π: a full turn holds any
    return E


def row(res, name):
    return next(r for r in res["coordinates"] if r["name"] == name)


def test_exact_fractions_and_worst_excursions():
    E = states()
    E[[0, 1], 0] = [3.0, -1.5]                        # a outside at 0 s and 1 s (before 5 s)
    E[7, 3] = 0.9                                     # c outside at 7 s
    E[8, 2] = 0.5                                     # b = 0.5 - 1 = -0.5 outside at 8 s
    res = coverage(T, E, COORDS, after_t=5.0)
    assert res["available"] and res["complete"] and res["n_steps"] == 10 and res["n_steps_after"] == 5
    assert res["inside_fraction"] == pytest.approx(6 / 10)
    assert res["inside_fraction_after"] == pytest.approx(3 / 5)
    a = row(res, "a")
    assert a["outside_fraction"] == pytest.approx(0.2) and a["outside_fraction_after"] == 0.0
    assert a["worst"] == {"value": 3.0, "t_s": 0.0, "excursion": pytest.approx(2.0), "bound": "upper"}
    assert a["worst_after"] is None
    b = row(res, "b = e2 - e1")
    assert b["outside_fraction"] == pytest.approx(0.1) and b["outside_fraction_after"] == pytest.approx(0.2)
    assert b["worst"]["value"] == pytest.approx(-0.5) and b["worst"]["bound"] == "lower"
    assert b["minus_index"] == 1
    c = row(res, "c")
    assert c["worst_after"] == {"value": 0.9, "t_s": 7.0, "excursion": pytest.approx(0.4), "bound": "upper"}
    h = row(res, "heading")
    assert h["full_turn"] and h["outside_fraction"] == 0.0
    assert [r["name"] for r in res["coordinates"]][:1] == ["a"]          # most often outside first
    assert res["not_in_region"] == []


def test_outside_only_in_the_first_seconds_is_full_coverage_after():
    E = states()
    E[:5, 0] = 2.0                                    # a outside on every step before 5 s
    res = coverage(T, E, COORDS, after_t=5.0)
    assert res["inside_fraction"] == pytest.approx(0.5)
    assert res["inside_fraction_after"] == 1.0


def test_a_missing_coordinate_is_reported_not_guessed():
    coords = COORDS + [BoxCoordinate("task joint", 7, -0.1, 0.1, kind="region"),
                       BoxCoordinate("p = e1 - e9", 1, -1.0, 1.0, minus_index=9)]
    E = states()
    E[2, 3] = -0.6
    res = coverage(T, E, coords, after_t=5.0)
    assert not res["complete"] and res["n_coordinates"] == 4
    missing = {m["name"]: m["reason"] for m in res["missing"]}
    assert missing == {"task joint": "index 7 not in the recorded error state (5 coordinates)",
                       "p = e1 - e9": "index 9 not in the recorded error state (5 coordinates)"}
    assert res["inside_fraction"] == pytest.approx(0.9)   # judged on the coordinates present
    assert {r["name"] for r in res["coordinates"]} == {c.name for c in COORDS}


def test_non_finite_samples_are_outside_and_no_data_is_unavailable():
    E = states()
    E[9, 3] = np.nan
    res = coverage(T, E, COORDS, after_t=5.0)
    assert res["inside_fraction"] == pytest.approx(0.9)
    assert row(res, "c")["worst"] == {"value": None, "t_s": 9.0, "excursion": math.inf, "bound": None}
    assert coverage([], np.zeros((0, 5)), COORDS, 5.0)["available"] is False
    late = coverage(T, states(), COORDS, after_t=50.0)
    assert late["inside_fraction_after"] is None and late["n_steps_after"] == 0


def design_yaml(region):
    return yaml.safe_dump({"reference_rate": 10.0, "coupling": {"gain": 0.01},
                           "agents": {"leader": {"coupled_agents": 2, "region": region}}})


def artifact(region=({"name": "c", "index": 3, "range": [-0.5, 0.5]},
                     {"name": "d = e1 - e0", "index": 1, "minus_index": 0, "range": [-2.0, 2.0]})):
    return {"sched_indices": np.array([0, 2]), "sched_minus": np.array([-1, 1]),
            "sched_names": np.array(["a", "b = e2 - e1"]), "tp_lower": np.array([-1.0, 0.0]),
            "tp_upper": np.array([1.0, 1.0]), "config_yaml": np.array(design_yaml(list(region))),
            "agent_type": np.array("leader"), "design_kind": np.array("hinf"), "model_hash": np.array("x")}


def test_certified_region_of_an_artifact_and_its_text():
    coords = certified_region(artifact())
    assert coords == [BoxCoordinate("a", 0, -1.0, 1.0), BoxCoordinate("b = e2 - e1", 2, 0.0, 1.0, 1),
                      BoxCoordinate("c", 3, -0.5, 0.5, -1, "region"),
                      BoxCoordinate("d = e1 - e0", 1, -2.0, 2.0, 0, "region")]
    text = format_region(artifact(), "leader_hinf.npz")
    assert "certified region of leader_hinf.npz" in text
    assert "scheduling b = e2 - e1" in text and "2-1" in text and "1-0" in text
    bad = artifact()
    del bad["tp_upper"]
    with pytest.raises(ValueError, match="lacks tp_upper"):
        certified_region(bad)


@pytest.mark.parametrize("name", ["leader_hinf", "follower_hinf", "leader_h2", "follower_h2"])
def test_committed_artifacts_state_their_region(name):
    from hybrid_team_control.artifact import DesignContract, load_artifact
    a = load_artifact(GAINS / f"{name}.npz")
    coords = certified_region(a, name)
    sched = [c for c in coords if c.kind == "scheduling"]
    assert [c.index for c in sched] == list(a["sched_indices"])
    assert [c.lower for c in sched] == list(a["tp_lower"]) and [c.upper for c in sched] == list(a["tp_upper"])
    assert [(c.name, c.index, c.lower, c.upper) for c in coords if c.kind == "region"] == \
        list(DesignContract.of(a).region)
    text = format_region(a, name)
    assert all(c.name in text for c in coords)


def test_agent_coverage_of_a_recorded_agent_and_markdown():
    E = states()
    E[[0, 1], 0] = 3.0
    E[7, 3] = 0.9
    t = T + 100.0                                     # the run starts at 100 s: after = from 105 s
    ag = AgentSeries(agent_id="team1/leader", team=1, index=0, role="leader", diag_t=t[::-1],
                     diag_step=np.arange(10)[::-1], error_state=E[::-1])          # unsorted on purpose
    res = agent_coverage(ag, {"leader": artifact()}, t_start=100.0)
    assert res["inside_fraction"] == pytest.approx(0.7) and res["inside_fraction_after"] == pytest.approx(0.8)
    assert res["after_t_s"] == 105.0 and res["design_kind"] == "hinf"
    assert "no gain artifact" in agent_coverage(ag, None)["reason"]
    m = {"config": {"coverage_after_s": 5.0}, "agents": {"team1/leader": {"role": "leader", "coverage": res}}}
    md = "\n".join(coverage_markdown(m))
    assert "| team1/leader | 70.0 | 80.0 | c (3): 20.0 % out, to 0.9 (box [-0.5, 0.5]) |" in md


def test_role_summary_and_its_markdown():
    full, part = states(), states()
    part[:5, 0] = 2.0                                 # outside before 5 s only: 100 % after
    part[9, 3] = 0.7                                  # and once after: 80 % after
    extra = COORDS + [BoxCoordinate("task joint", 7, -0.1, 0.1, kind="region")]
    agents = {"team1/follower1": {"role": "follower", "coverage": coverage(T, full, extra, 5.0)},
              "team1/follower2": {"role": "follower", "coverage": coverage(T, part, extra, 5.0)}}
    s = coverage_summary(agents)["follower"]
    assert s["n_agents"] == 2 and s["inside_fraction_min"] == pytest.approx(0.4)
    assert s["inside_fraction_mean"] == pytest.approx(0.7)
    assert s["inside_fraction_after_min"] == pytest.approx(0.8) and s["n_reaching_target_after"] == 1
    assert s["missing"] == ["task joint"] and s["not_in_region"] == []
    assert [c["name"] for c in s["coordinates_most_outside"]] == ["c"]       # after 5 s: a is inside
    assert s["coordinates_most_outside"][0]["mean_outside_fraction"] == pytest.approx(0.1)
    md = "\n".join(coverage_markdown({"config": {"coverage_after_s": 5.0}, "agents": agents,
                                       "summary": {"coverage": {"follower": s}}}))
    assert "| team1/follower1 | 100.0 (1 coordinate not recorded) | 100.0 | none |" in md
    assert "1 of 2 agents ≥ 99.0 %" in md and "Not in the recorded error state (not judged): task joint." in md


# ----------------------------------------------------------------------------- through the report
SCENARIO = """\
formation:
  leader_path: {type: sine, length: 20.0, amplitude: 0.5, wavelength: 10.0, speed: 0.2, ramp_time: 2.0}
  duration: 20.0
  offset_transition_time: 5.0
  teams:
    - followers: [{offset: {frame: leader, keyframes: [[0, [-1.0, 0.5]]]}}]
"""


def test_report_command_writes_coverage_and_formation_error(tmp_path, capsys):
    """`hybrid-team report` on a recorded MCAP: metrics.json and report.md carry both new parts."""
    from hybrid_team_sim.report.report import main as report_main
    from test_metrics import synthetic_run, write_mcap
    run = synthetic_run(T=12.0, dt=0.5, teams=1, followers=1)
    run.metadata["hybrid_team"]["scenario_yaml"] = SCENARIO
    bag = tmp_path / "hinf.mcap"
    write_mcap(run, bag)
    gains = tmp_path / "gains"
    gains.mkdir()
    for kind in ("leader", "follower"):
        src = dict(np.load(GAINS / f"{kind}_hinf.npz"))
        np.savez(gains / f"{kind}_hinf.npz", **src)
    rc = report_main([str(bag), "--out", str(tmp_path / "rep"), "--gains-dir", str(gains), "--labels", "hinf",
                      "--figures", "formation", "--no-animation"])
    out = capsys.readouterr().out
    assert rc == 0, out
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    m = doc["runs"]["hinf"]
    for aid in ("team1/leader", "team1/follower1"):
        cov = m["agents"][aid]["coverage"]
        assert cov["available"], cov
        assert {"inside_fraction", "inside_fraction_after", "coordinates", "missing"} <= set(cov)
    assert m["agents"]["team1/follower1"]["coverage"]["complete"]
    fe = m["agents"]["team1/follower1"]["formation_error"]
    assert fe["available"] and fe["anchor"] == "team1/leader" and fe["source"].startswith("scenario")
    assert {"rms", "max", "final"} <= set(fe["position_m"]) and fe["position_m"]["rms"] > 0
    assert m["agents"]["team1/leader"]["formation_error"]["available"] is False
    assert set(m["summary"]["coverage"]) == {"leader", "follower"}
    assert m["summary"]["formation"]["follower"]["n_agents"] == 1
    assert m["summary"]["by_role"]["follower"]["coverage"]["n_agents"] == 1
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "### Certificate coverage: hinf" in md and "| follower | coverage [%] | after 5 s [%] |" in md
    assert "### Formation relative to the actual leaders: hinf" in md
    assert "| team1/follower1 | team1/leader |" in md
    assert (tmp_path / "rep" / "formation_error_hinf.png").exists()
