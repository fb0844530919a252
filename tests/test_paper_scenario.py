"""The main job on a shortened paper scenario (issue 6): the same structure as
scenarios/paper.yaml — 3 teams x (1 tractor-trailer + 6 bipeds), H-inf and H2 runs with the same
seed over DDS — but 10 s long with the step load moved to 5-6 s; metrics from the recorded MCAPs."""
import json
import math
from pathlib import Path

import pytest
import yaml

from hybrid_team_sim.demo import run_demo

PAPER = Path("ros_ws/src/hybrid_team_control/scenarios/paper.yaml")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    cfg = yaml.safe_load(PAPER.read_text())
    cfg["duration"] = 10.0
    cfg["disturbance"]["steps"] = [{"start": 5.0, "end": 6.0, "value": -0.2}]
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    scen = d / "paper_short.yaml"
    scen.write_text(yaml.safe_dump(cfg, sort_keys=False))
    res = run_demo(d / "out", "both", None, scen, log=lambda m: None)
    return d / "out", res, json.loads((d / "out" / "metrics.json").read_text())


def test_both_runs_complete_without_timeouts(demo):
    _, res, _ = demo
    for kind in ("hinf", "h2"):
        s = res[kind]["summary"]
        assert s["completed"] and res[kind]["died"] == []
        assert sum(s["misses"].values()) == 0 and len(s["misses"]) == 21
    assert not res["hinf"]["summary"]["failed"]
    assert not res["h2"]["summary"]["failed"]       # H2 with its gain floor holds under the load too (N51)


def test_every_agent_error_falls_below_thresholds_under_hinf(demo):
    """H-inf only: the H2 gains (Remark 5, no disturbance in the design) are not asked to hold the
    formation as tightly under the step load (they no longer diverge: N51)."""
    _, _, m = demo
    for kind in ("hinf",):
        agents = m["runs"][kind]["agents"]
        assert len(agents) == 21
        for aid, a in agents.items():
            final = a["final_position_error_m"]
            bound = 0.35 if a["role"] == "leader" else 0.30      # measured: see the issue note
            assert final < bound, (kind, aid, final)
            assert final < a["peak_position_error_m"], (kind, aid)   # it falls from the start


def test_step_window_peaks_reported_side_by_side(demo):
    _, _, m = demo
    c = m["comparison"]
    assert c["step_window_s"][0] == pytest.approx(5.0)
    s = c["summary"]
    assert math.isfinite(s["position_peak_max_hinf_m"]) and math.isfinite(s["position_peak_max_h2_m"])
    assert len(c["agents"]) == 21


def test_achieved_attenuation_is_finite_and_below_rho_squared(demo):
    _, _, m = demo
    for aid, a in m["runs"]["hinf"]["agents"].items():
        at = a["attenuation"]
        assert at["available"], (aid, at.get("reason"))
        assert math.isfinite(at["ratio"]) and at["ratio"] < at["rho_squared"] == pytest.approx(6.5 ** 2), aid


def test_report_files_exist_and_images_are_non_empty(demo):
    out, _, m = demo
    md = (out / "report.md").read_text()
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) >= 12
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000, p
        assert p.name in md
    assert (out / "hinf.mcap").stat().st_size > 0 and (out / "h2.mcap").stat().st_size > 0


def test_a_demo_shorter_than_the_step_load_still_reports(tmp_path):
    """`./run demo --duration 2`: the scenario's step load (60 s) starts after the run's end; the
    demo still completes and writes its report (no comparison window instead of an invalid one)."""
    res = run_demo(tmp_path / "out", "hinf", 2.0, PAPER, log=lambda m: None)
    assert res["hinf"]["summary"]["completed"]
    assert (tmp_path / "out" / "report.md").exists() and (tmp_path / "out" / "metrics.json").exists()
