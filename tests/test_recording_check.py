"""No silent loss in a recording: every node reports the samples it published per topic
(`PUBLISHED {...}`, transport.node.report_published), the recorder what it received
(`RECORDED {...}`), and the launcher compares them (Launch.recording_check, in every launch result;
a deficit is logged as a WARNING). The launched end-to-end check is in test_closed_loop."""
import io
import json
import time
from pathlib import Path

import pytest

from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_control.runtime.scenario_config import Respawn
from hybrid_team_control.transport import create_node, qos
from hybrid_team_sim.launcher import Launch

SMALL = Path("tests/data/scenario_small.yaml")


def _launch_with_lines(lines_by_proc: dict) -> Launch:
    L = Launch(load_scenario(SMALL), str(SMALL), record="/tmp/unused.mcap", env={}, log=lambda m: None)
    by_name = {p.name: p for p in L.procs}
    for name, lines in lines_by_proc.items():
        L._reader(by_name[name], io.StringIO("".join(line + "\n" for line in lines)), False)
    return L


def _names(L):
    ctrl = [p.name for p in L.procs if p.name.startswith("agent_controller")]
    sim = [p.name for p in L.procs if p.name.startswith("plant_simulator")]
    others = [p.name for p in L.procs if p.name not in ctrl + sim + ["recorder"]]
    return ctrl, sim, others


def test_complete_when_every_published_sample_was_received():
    L = _launch_with_lines({})
    ctrl, sim, others = _names(L)
    lines = {n: ["PUBLISHED " + json.dumps({f"/{n}/command": 7})] for n in ctrl + sim + others}
    lines["recorder"] = ["RECORDED " + json.dumps({f"/{n}/command": 7 for n in ctrl + sim + others})]
    rec = _launch_with_lines(lines).recording_check()
    assert rec == {"complete": True, "missing": {}, "unverified": []}


def test_a_deficit_is_named_per_topic_and_a_silent_node_is_unverified():
    L = _launch_with_lines({})
    ctrl, sim, others = _names(L)
    lines = {n: ["PUBLISHED " + json.dumps({"/clock": 5, f"/{n}/command": 9})] for n in ctrl + sim + others}
    del lines[ctrl[0]]                                  # killed: it never reported
    recorded = {"/clock": 5 * (len(lines)) - 2, "/unpublished/topic": 3}
    recorded.update({f"/{n}/command": 9 for n in lines})
    recorded[f"/{sim[0]}/command"] = 4
    lines["recorder"] = ["some log line", "RECORDED " + json.dumps(recorded)]
    rec = _launch_with_lines(lines).recording_check()
    assert rec["complete"] is False
    assert rec["missing"] == {"/clock": 2, f"/{sim[0]}/command": 5}
    assert rec["unverified"] == [ctrl[0]]


def test_no_recorder_counts_is_not_complete():
    L = _launch_with_lines({})
    ctrl, sim, others = _names(L)
    rec = _launch_with_lines({n: ["PUBLISHED {}"] for n in ctrl + sim + others}).recording_check()
    assert rec["complete"] is False and "recorder" in rec["error"]


def test_malformed_count_lines_are_ignored():
    L = _launch_with_lines({})
    ctrl, _, _ = _names(L)
    L = _launch_with_lines({ctrl[0]: ["PUBLISHED {not json", "PUBLISHED " + json.dumps({"/a": 1})],
                            "recorder": ["RECORDED [1, 2"]})
    assert L.published[ctrl[0]] == {"/a": 1} and L.recorded is None


@pytest.mark.parametrize("backend_name", ["dds", "rclpy"])
def test_nodes_count_what_they_publish(backend_name, monkeypatch, capsys):
    from conftest import fresh_domain_id
    from hybrid_team_control.transport.node import report_published
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain_id()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    node = create_node("counter", backend=backend_name)
    try:
        T = "hybrid_team_msgs/msg/AgentCommand"
        got = []
        pub = node.create_publisher(T, "/count/a", qos.STATE)
        node.create_publisher(T, "/count/b", qos.STATE)
        node.create_subscription(T, "/count/a", lambda m: got.append(m.step), qos.STATE)
        M = node.message_type(T)
        end = time.monotonic() + 10
        while pub.matched_count() < 1 and time.monotonic() < end:
            node.spin_once(0.05)
        for k in range(6):
            pub.publish(M(agent_id="x", step=k, torque=[0.0, 1.0]))
        while len(got) < 6 and time.monotonic() < end:
            node.spin_once(0.05)
        assert got == list(range(6))
        assert node.published_counts() == {"/count/a": 6, "/count/b": 0}
        capsys.readouterr()
        report_published(node, 0.5)
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line.startswith("PUBLISHED ") and json.loads(line[10:]) == {"/count/a": 6, "/count/b": 0}
    finally:
        node.destroy()


def test_an_incarnation_killed_before_reporting_stays_unverified_after_a_restart_reports(tmp_path):
    """processes.respawn (N39): the counts of a restarted node are summed over its incarnations, and
    one that was killed before it printed them leaves the check unverified for that node."""
    import subprocess
    L = _launch_with_lines({})
    ctrl, sim, others = _names(L)
    L.started, L.respawn = True, Respawn(enabled=True, max_restarts=1, backoff=0.0)
    p = next(q for q in L.procs if q.name == ctrl[0])
    p.popen = subprocess.Popen(["false"])
    p.popen.wait()
    L._check_deaths()
    assert L.died == [(ctrl[0], 1)] and p.restart_at is not None and L.unrecovered() == [ctrl[0]]
    p.restart_at, p.restarts, p.reported = None, 1, False          # what _respawn_due does, without a process
    lines = {n: ["PUBLISHED " + json.dumps({f"/{n}/command": 3})] for n in ctrl + sim + others}
    lines["recorder"] = ["RECORDED " + json.dumps({f"/{n}/command": 3 for n in ctrl + sim + others})]
    by_name = {q.name: q for q in L.procs}
    for name, ls in lines.items():
        L._reader(by_name[name], io.StringIO("".join(x + "\n" for x in ls)), False)
    rec = L.recording_check()
    assert rec["missing"] == {} and rec["unverified"] == [ctrl[0]] and rec["complete"] is False
    assert L.unrecovered() == []
    L._reader(p, io.StringIO("PUBLISHED " + json.dumps({f"/{ctrl[0]}/command": 2}) + "\n"), False)
    assert L.published[ctrl[0]] == {f"/{ctrl[0]}/command": 5}      # summed over incarnations
