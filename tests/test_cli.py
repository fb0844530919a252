"""The `hybrid-team` command and the node executables, run as a user runs them (subprocesses)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
SUBCOMMANDS = ["demo", "model-demo", "design", "verify-gains", "launch", "replay", "report", "export-urdf"]
NODES = ["agent_controller", "leader_reference", "plant_simulator", "recorder", "replay"]
RUNTIME_NODES = ["agent_controller", "leader_reference", "plant_simulator"]


def run(*args, timeout=120):
    return subprocess.run([str(BIN / args[0]), *args[1:]], capture_output=True, text=True, timeout=timeout)


def test_help_lists_every_subcommand_and_node():
    res = run("hybrid-team", "--help")
    assert res.returncode == 0
    for name in SUBCOMMANDS + NODES:
        assert name in res.stdout


@pytest.mark.parametrize("node", RUNTIME_NODES)
def test_node_executables_refuse_to_run_without_a_scenario(node):
    res = run(node)
    assert res.returncode == 2 and "need a scenario" in res.stderr


@pytest.mark.parametrize("node,needs", [("recorder", "no output file"), ("replay", "required: bag")])
def test_recording_executables_say_what_is_missing(node, needs):
    res = run(node)
    assert res.returncode == 2 and needs in res.stderr


def test_launch_refuses_a_bad_scenario_before_starting(tmp_path):
    bad = tmp_path / "s.yaml"
    bad.write_text("version: 1\nduration: 5\ngains: {dir: design/gains, kind: hinf}\nformation: {}\nspeed: 3\n")
    res = run("hybrid-team", "launch", str(bad))
    assert res.returncode == 2 and str(bad) in res.stderr and "unknown key 'speed'" in res.stderr
    assert "processes started" not in res.stdout


def test_model_demo(tmp_path):
    res = run("hybrid-team", "model-demo", "--duration", "3", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "model_demo.json").read_text())
    # nominal plant: computed torque (13)/(22) tracks exactly (integration error only)
    assert max(summary["leader_nominal"]["max_velocity_error"]) < 1e-8
    assert summary["leader_nominal"]["max_constraint_residual"] < 1e-9
    assert summary["follower_nominal"]["max_hybrid_velocity_error"] < 1e-8
    # true plant: the model error is visible
    assert max(summary["leader_true"]["max_velocity_error"]) > 1e-3
    assert summary["follower_true"]["max_hybrid_velocity_error"] > 1e-3
    png = tmp_path / "model_demo.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_export_urdf_with_bad_parameters_is_refused(tmp_path):
    bad = tmp_path / "b.yaml"
    bad.write_text("link_lengths: {L1: 1}\n")
    res = run("hybrid-team", "export-urdf", str(tmp_path / "x.urdf"), "--params", str(bad))
    assert res.returncode == 2
    assert "missing key" in res.stderr and str(bad) in res.stderr
    assert not (tmp_path / "x.urdf").exists()
