"""The gain artifact as the design-runtime contract (issue 14 items 1-2, NOTES N36): what the design
assumed is read from the artifact (artifact.DesignContract), the controllers run the reference rate
the gains were designed for, a scenario whose coupling exceeds the design's bound is refused unless
the excess is accepted explicitly, and a controller process imports no LMI or TP-transformation code."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.artifact import ArtifactError, DesignContract, load_artifact, load_contract, write_artifact
from hybrid_team_control.runtime.controller import AgentController
from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario

GAINS = Path("design/gains")
SMALL = Path("tests/data/scenario_small.yaml")


def test_the_committed_artifacts_state_what_their_design_assumed():
    for role, n_other in (("leader", 2), ("follower", 5)):
        for kind in ("hinf", "h2"):
            c = load_contract(GAINS / f"{role}_{kind}.npz")
            assert (c.agent_type, c.kind) == (role, kind)
            assert c.reference_rate == 10.0 and c.coupling_gain == 0.01 and c.coupled_agents == n_other
            assert len(c.model_hash) == 64 and c.region and all(lo < hi for _, _, lo, hi in c.region)


def _artifact_with(tmp_path, role, kind, **design):
    a = load_artifact(GAINS / f"{role}_{kind}.npz")
    cfg = yaml.safe_load(str(a["config_yaml"]))
    for key, value in design.items():
        if key == "coupled_agents":
            cfg["agents"][role][key] = value
        elif key == "coupling_gain":
            cfg["coupling"]["gain"] = value
        else:
            cfg[key] = value
    a["config_yaml"] = np.array(yaml.safe_dump(cfg))
    write_artifact(tmp_path / f"{role}_{kind}.npz", a)
    return tmp_path / f"{role}_{kind}.npz"


def test_the_controller_runs_the_reference_rate_of_its_gains(tmp_path):
    p = _artifact_with(tmp_path, "leader", "hinf", reference_rate=4.0)
    ctrl = AgentController.create("team1/leader", "leader", p, 0.01)
    assert np.allclose(ctrl.ref_model.A_r, -4.0 * np.eye(9)) and np.allclose(ctrl.ref_model.B_r, 4.0 * np.eye(9))
    assert np.allclose(ctrl.es.A_r, -4.0 * np.eye(9)) and np.allclose(ctrl.es.B_r, 4.0 * np.eye(9))
    ctrl = AgentController.create("team1/leader", "leader", GAINS / "leader_hinf.npz", 0.01)
    assert np.allclose(ctrl.ref_model.A_r, -10.0 * np.eye(9))


def test_an_artifact_that_does_not_say_what_it_assumed_is_refused(tmp_path):
    a = load_artifact(GAINS / "leader_hinf.npz")
    del a["config_yaml"]
    write_artifact(tmp_path / "x.npz", a)
    with pytest.raises(ArtifactError, match="does not say what the design assumed"):
        load_contract(tmp_path / "x.npz")
    with pytest.raises(ArtifactError, match="does not say"):
        AgentController.create("team1/leader", "leader", tmp_path / "x.npz", 0.01)
    a["config_yaml"] = np.array("reference_rate: [")
    write_artifact(tmp_path / "y.npz", a)
    with pytest.raises(ArtifactError, match="does not say"):
        DesignContract.of(load_artifact(tmp_path / "y.npz"), "y.npz")


def _scenario(tmp_path, followers_per_team, coupling_gain=0.01, excess=None, teams=2):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(GAINS.resolve())
    if excess is not None:
        cfg["gains"]["coupling_excess"] = excess
    cfg["coupling"]["gain"] = coupling_gain
    team = {"followers": [{"offset": [-0.6 * (1 + j // 2), 0.5 if j % 2 else -0.5]} for j in range(followers_per_team)]}
    cfg["formation"]["teams"] = [dict(team)] + [dict(team, leader_offset=[0.0, 2.0 * i]) for i in range(1, teams)]
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def test_a_team_larger_than_the_design_is_refused_or_accepted_with_a_stated_excess(tmp_path):
    load_scenario(_scenario(tmp_path, 6))                  # 5 coupled followers: the design's roster
    with pytest.raises(ScenarioError, match=r"designed for coupling gain 0.01 from 5 coupled agents; "
                                            r"this scenario has gain 0.01 from 7 .* exceeded 1.18x.*coupling_excess: 1.19"):
        load_scenario(_scenario(tmp_path, 8))              # 7 coupled: sqrt(7/5) = 1.18
    sc = load_scenario(_scenario(tmp_path, 8, excess=1.19))
    assert sc.config.gains.coupling_excess == 1.19
    with pytest.raises(ScenarioError, match="coupling gain 0.01 from 2 coupled agents; this scenario has gain 0.02 from 1"):
        load_scenario(_scenario(tmp_path, 2, coupling_gain=0.02))     # leaders: sqrt(1/2) * 2 = 1.41
    load_scenario(_scenario(tmp_path, 2, coupling_gain=0.0))          # no coupling: nothing to bound
    with pytest.raises(ScenarioError, match="coupling_excess: expected a factor >= 1"):
        load_scenario(_scenario(tmp_path, 2, excess=0.5))


def test_a_controller_process_imports_no_lmi_or_tp_transformation_code():
    code = f"""
import json, sys
import hybrid_team_control.nodes.agent_controller
from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_control.runtime.controller import AgentController
import numpy as np
sc = load_scenario({str(SMALL)!r}, certify=False)
for aid in ("team1/leader", "team1/follower1"):
    a = sc.agent(aid)
    c = AgentController.create(aid, a.role, a.gains["hinf"], sc.control_period, gait_params=sc.gait_params)
    plan = sc.plan()
    c.on_reference(0.0, plan.leader_input(1, np.array([0.0]))[0], {{k: v[0] for k, v in plan.offsets(np.array([0.0])).items()}})
    out = c.step(0, 0.0, sc.initial_state(a, plan))
    assert out is not None and np.all(np.isfinite(out.torque))
heavy = sorted(m for m in sys.modules if m.startswith(("cvxpy", "hybrid_team_control.design", "clarabel", "scs", "osqp")))
print(json.dumps(heavy))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
