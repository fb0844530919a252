"""The ROS 2 launch files, tested without ROS 2's `launch` (not installable here): they are loaded
against stand-ins that accept exactly the documented arguments (tests/launch_stubs), in a fresh
interpreter, and what they build is compared with the node set `hybrid-team launch` starts.

What is checked: the same processes, names, namespaces and parameters as hybrid_team_sim.node_set; every
executable exists in its package's setup.py; every parameter is one the node declares, with the
declared type; the backend reaches every node; the launch shuts down when the last simulator
exits and when any other node exits; the file imports nothing heavy (no numba, LMI, cvxpy, rclpy,
DDS, Pinocchio). Not checked (needs `ros2 launch`): the real launch system's event loop.
"""
import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hybrid_team_sim.node_set import PARAMETERS, node_set
from hybrid_team_control.runtime.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
STUBS = REPO / "tests" / "launch_stubs"
LAUNCH_DIR = REPO / "ros_ws" / "src" / "hybrid_team_sim" / "launch"
SMALL = REPO / "tests" / "data" / "scenario_small.yaml"
HEAVY = ("numba", "cvxpy", "pinocchio", "rclpy", "cyclonedds", "hybrid_team_control.design.lmi",
         "hybrid_team_control.design.pipeline", "matplotlib")

CHILD = r"""
import importlib.util, json, sys
sys.path.insert(0, sys.argv[1])                       # the stand-ins first
from launch import LaunchContext
from launch.actions import OpaqueFunction, RegisterEventHandler, Shutdown
from launch_ros.actions import Node
spec = importlib.util.spec_from_file_location("scenario_launch", sys.argv[2])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
ld = mod.generate_launch_description()
declared = {e.name: e.default_value for e in ld.entities if hasattr(e, "default_value")}
opaque = [e for e in ld.entities if isinstance(e, OpaqueFunction)]
ctx = LaunchContext({**declared, **json.loads(sys.argv[3])})
actions = [a for f in opaque for a in f.function(ctx)]
nodes = [a for a in actions if isinstance(a, Node)]
handlers = [a.event_handler for a in actions if isinstance(a, RegisterEventHandler)]
by_target = {id(h.target_action): h for h in handlers}
exits = []
order = [n for n in nodes if n.executable == "plant_simulator"]
for n in order:                                       # the simulators exit one after the other
    h = by_target[id(n)]
    out = h.on_exit(None, ctx) if callable(h.on_exit) else h.on_exit
    exits.append([a.reason for a in (out or []) if isinstance(a, Shutdown)])
others = [[a.reason for a in by_target[id(n)].on_exit if isinstance(a, Shutdown)]
          for n in nodes if n.executable != "plant_simulator" and id(n) in by_target]
print(json.dumps({
    "declared": declared,
    "nodes": [{"package": n.package, "executable": n.executable, "name": n.name, "namespace": n.namespace,
               "parameters": n.parameters, "arguments": n.arguments, "kwargs": n.kwargs} for n in nodes],
    "handled": sorted(id(n) in by_target for n in nodes),
    "unhandled": [n.name for n in nodes if id(n) not in by_target],
    "simulator_exits": exits, "other_exits": others,
    "heavy": [m for m in json.loads(sys.argv[4]) if m in sys.modules],
}))
"""


def _run_launch_file(path: Path, configs: dict) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH",)}
    out = subprocess.run([sys.executable, "-c", CHILD, str(STUBS), str(path), json.dumps(configs), json.dumps(HEAVY)],
                         capture_output=True, text=True, timeout=120, env=env, cwd=str(REPO))
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


def _console_scripts(package: str) -> set:
    tree = ast.parse((REPO / "ros_ws" / "src" / package / "setup.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and " = " in node.value:
            names.add(node.value.split(" = ")[0].strip())
    return names


def _scenario(tmp_path, **processes) -> Path:
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(REPO / "design" / "gains")
    cfg.setdefault("processes", {}).update(processes)
    p = tmp_path / "scenario.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


@pytest.mark.parametrize("processes", [{}, {"simulators": "per_team", "agents_per_process": 3, "topics": "per_team"}],
                         ids=["per_agent", "per_team_split"])
def test_the_launch_file_builds_the_launchers_node_set(tmp_path, processes):
    scen = _scenario(tmp_path, **processes)
    got = _run_launch_file(LAUNCH_DIR / "scenario.launch.py",
                           {"scenario": str(scen), "record": str(tmp_path / "r.mcap"), "gain_kind": "h2",
                            "backend": "dds"})
    assert got["heavy"] == []                                  # imports only light modules
    # one fresh run id (N40), the same for every node
    run_ids = {n["parameters"][0].get("run_id") for n in got["nodes"]}
    assert len(run_ids) == 1 and isinstance(next(iter(run_ids)), int) and next(iter(run_ids)) > 0, run_ids
    want = node_set(load_scenario(scen, check_gain_files=False), str(scen), str(tmp_path / "r.mcap"), "h2",
                    wait_for_start=False, run_id=run_ids.pop())
    assert [(n["package"], n["executable"], n["name"], n["namespace"]) for n in got["nodes"]] == \
        [(s.package, s.executable, s.name, s.namespace) for s in want]
    for n, s in zip(got["nodes"], want):
        assert n["parameters"] == [s.parameters], s.name                  # parameters=, not arguments
        assert n["arguments"] == [] and "--wait-for-start" not in n["arguments"]   # no stdin handshake
        assert n["executable"] in _console_scripts(n["package"]), n["executable"]
        declared = PARAMETERS[n["executable"]]
        for k, v in n["parameters"][0].items():
            assert k in declared and type(v) is type(declared[k]), (s.name, k, v)
        assert n["kwargs"]["additional_env"] == {"HYBRID_TEAM_BACKEND": "dds"}
        assert n["kwargs"]["output"] == "screen"
    assert all(got["handled"])                                  # every node has an exit handler
    sims = sum(s.executable == "plant_simulator" for s in want)
    # shut down only when the last simulator exits ...
    assert [bool(x) for x in got["simulator_exits"]] == [False] * (sims - 1) + [True]
    assert "simulation is over" in got["simulator_exits"][-1][0]
    # ... or as soon as any other node exits
    assert len(got["other_exits"]) == len(want) - sims and all(len(x) == 1 for x in got["other_exits"])


def test_respawn_in_the_scenario_makes_launch_restart_the_controllers_and_the_reference(tmp_path):
    """processes.respawn (N39): launch_ros respawns the controllers and leader_reference (delay =
    backoff, at most max_restarts), and their exit no longer shuts the launch down; the simulator
    and the recorder keep their handlers and are never respawned."""
    scen = _scenario(tmp_path, agents_per_process=3, respawn={"enabled": True, "max_restarts": 4, "backoff": 0.5})
    got = _run_launch_file(LAUNCH_DIR / "scenario.launch.py", {"scenario": str(scen), "record": str(tmp_path / "r.mcap")})
    by_exe = {}
    for n in got["nodes"]:
        by_exe.setdefault(n["executable"], []).append(n)
    for exe in ("agent_controller", "leader_reference"):
        for n in by_exe[exe]:
            assert (n["kwargs"]["respawn"], n["kwargs"]["respawn_delay"], n["kwargs"]["respawn_max_retries"]) == \
                (True, 0.5, 4), n["name"]
    for exe in ("plant_simulator", "recorder"):
        assert all("respawn" not in n["kwargs"] for n in by_exe[exe]), exe
    assert sorted(got["unhandled"]) == sorted(n["name"] for e in ("agent_controller", "leader_reference")
                                              for n in by_exe[e])
    assert len(got["other_exits"]) == len(by_exe["recorder"])     # the recorder's exit still ends it
    off = _run_launch_file(LAUNCH_DIR / "scenario.launch.py", {"scenario": str(_scenario(tmp_path))})
    assert all("respawn" not in n["kwargs"] for n in off["nodes"]) and off["unhandled"] == []


def test_the_launch_file_gives_every_node_one_run_id_fresh_per_launch_or_the_one_given(tmp_path):
    """N40: every node of a launch gets the same run_id; two launches draw different ones; the
    launch argument run_id sets it; a malformed one is refused, naming it."""
    scen = str(_scenario(tmp_path))
    ids = [{n["parameters"][0]["run_id"] for n in _run_launch_file(LAUNCH_DIR / "scenario.launch.py",
                                                                     {"scenario": scen})["nodes"]}
           for _ in range(2)]
    assert all(len(s) == 1 for s in ids) and ids[0] != ids[1]
    given = _run_launch_file(LAUNCH_DIR / "scenario.launch.py", {"scenario": scen, "run_id": "4242"})
    assert {n["parameters"][0]["run_id"] for n in given["nodes"]} == {4242}
    for bad in ("12x", "-3", str(2 ** 31)):
        out = subprocess.run([sys.executable, "-c", CHILD, str(STUBS), str(LAUNCH_DIR / "scenario.launch.py"),
                              json.dumps({"scenario": scen, "run_id": bad}), json.dumps(HEAVY)],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode != 0 and "run_id" in out.stderr, (bad, out.stderr[-300:])


def test_the_launch_file_defaults_to_rclpy_and_the_shipped_paper_scenario():
    got = _run_launch_file(LAUNCH_DIR / "scenario.launch.py", {})
    assert got["declared"]["backend"] == "rclpy"
    assert Path(got["declared"]["scenario"]).resolve() == \
        (REPO / "ros_ws/src/hybrid_team_control/scenarios/paper.yaml").resolve()
    assert got["declared"]["record"] == "" and got["declared"]["gain_kind"] == ""
    assert len(got["nodes"]) == 1 + 1 + 3                       # simulator, reference, 3 controller processes
    assert all(n["kwargs"]["additional_env"] == {"HYBRID_TEAM_BACKEND": "rclpy"} for n in got["nodes"])


def test_a_malformed_scenario_is_refused_by_the_launch_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SMALL.read_text().replace("duration: 12.0", "duration: -1"))
    out = subprocess.run([sys.executable, "-c", CHILD, str(STUBS), str(LAUNCH_DIR / "scenario.launch.py"),
                          json.dumps({"scenario": str(bad)}), json.dumps(HEAVY)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "duration" in out.stderr


def test_the_paper_launch_file_includes_the_scenario_launch_file_with_its_arguments():
    code = r"""
import importlib.util, json, sys
sys.path.insert(0, sys.argv[1])
from launch.actions import IncludeLaunchDescription
spec = importlib.util.spec_from_file_location("paper_launch", sys.argv[2])
mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)
ld = mod.generate_launch_description()
inc = [e for e in ld.entities if isinstance(e, IncludeLaunchDescription)]
print(json.dumps({"declared": {e.name: e.default_value for e in ld.entities if hasattr(e, "default_value")},
                  "source": inc[0].source.location, "args": [k for k, _ in inc[0].launch_arguments]}))
"""
    out = subprocess.run([sys.executable, "-c", code, str(STUBS), str(LAUNCH_DIR / "paper_scenario.launch.py")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert Path(got["source"]).resolve() == (LAUNCH_DIR / "scenario.launch.py").resolve()
    inner = _run_launch_file(LAUNCH_DIR / "scenario.launch.py", {})["declared"]
    assert set(got["args"]) <= set(inner)                      # only arguments the included file declares
    assert got["declared"]["record"] == "paper.mcap" and got["declared"]["gain_kind"] == "hinf"


@pytest.mark.parametrize("executable", sorted(PARAMETERS))
def test_nodes_read_their_parameters_from_a_launch_params_file(backend, tmp_path, executable):
    """launch_ros hands `parameters=[dict]` to a node as a params file (`/**: ros__parameters:`);
    the node's declared parameters take those values on either backend, with their types."""
    from hybrid_team_control.transport.node import create_node, shutdown
    values = {k: (v + 3 if type(v) is int else v + 0.25 if type(v) is float else f"value of {k}")
              for k, v in PARAMETERS[executable].items()}
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": values}}))
    node = create_node(executable, args=[executable, "--ros-args", "--params-file", str(f)],
                       parameters=PARAMETERS[executable])
    try:
        assert {k: node.param(k) for k in values} == values
    finally:
        node.destroy()
        shutdown()
