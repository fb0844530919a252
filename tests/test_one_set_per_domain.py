"""One node set per ROS domain (issue 16 item 5, NOTES N35): a second node set started on a domain
where one runs is refused by its simulator, naming the cause, before its lock-step starts (its
controllers would otherwise answer the first set's states); the running set notices the foreign
/clock publisher and reports it in its summary, and finishes its run. A stray node of another run
(run_id, N40) is dropped and counted, and changes nothing."""
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_sim.launcher import Launch, node_environment
from conftest import BACKENDS, fresh_domain_id

SMALL = Path("tests/data/scenario_small.yaml")
pytestmark = pytest.mark.slow


def _scenario(tmp_path, name, duration):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    cfg["duration"] = duration
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


# (a native DDS set, then an rclpy simulator: not reliably detected, N35 - discovery, as in N31)
@pytest.mark.parametrize("first, second", [("dds", "dds"), ("rclpy", "dds")])
def test_a_second_node_set_on_the_same_domain_is_refused(tmp_path, first, second):
    domain = fresh_domain_id()
    a_file = _scenario(tmp_path, "a", 600.0)
    A = Launch(load_scenario(a_file), str(a_file), None, env=node_environment(True, domain, first), log=lambda m: None)
    out = {}
    th = threading.Thread(target=lambda: out.update(A.run()))
    th.start()
    try:
        end = time.monotonic() + 180
        while not any(line.startswith("plant_simulator: t =") for line in list(A.procs[0].lines)):
            assert th.is_alive() and time.monotonic() < end, "the first set did not start"
            time.sleep(0.2)
        b_file = _scenario(tmp_path, "b", 5.0)
        logs = []
        B = Launch(load_scenario(b_file), str(b_file), None, env=node_environment(True, domain, second), log=logs.append)
        with pytest.raises(RuntimeError, match="died before the start"):
            B.run()
        sim = [(name, code) for name, code in B.died if name.startswith("plant_simulator")]
        assert sim == [("plant_simulator", 4)], B.died
        text = "\n".join(logs)
        assert "another node set is running on this ROS domain" in text, text
        time.sleep(1.0)                      # the running set probes every 0.5 s
    finally:
        A.request_stop()
        th.join(120)
    assert not th.is_alive()
    assert out["interrupted"] and out["signal"] == "request_stop"
    assert out["summary"] is not None, out["output_tails"]
    assert out["summary"]["foreign_clock_publishers"] >= 1


STRAY = r"""
import sys, time
import numpy as np
from hybrid_team_control.runtime.messages import T_CLOCK, T_COMMAND, T_STATE, Factory, stamp_seconds
from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_control.transport import create_node, qos
sc = load_scenario(sys.argv[1], check_gain_files=False)
run_id = int(sys.argv[2])
node = create_node("stray", args=[])
f = Factory(node)
cmd = node.create_publisher(T_COMMAND, "/team1/leader/command", sc.command_qos(writer=True))
state = node.create_publisher(T_STATE, "/team1/follower1/state", qos.STATE)
clock = {"t": None}
def on_clock(m):
    clock["t"] = stamp_seconds(m.clock)
node.create_subscription(T_CLOCK, "/clock", on_clock, qos.CLOCK)
sent, last = 0, None
print("READY stray", flush=True)
while node.ok():
    node.spin_once(0.002)
    t = clock["t"]
    if t is None or t == last:
        continue
    last, k = t, int(round(t / sc.control_period))
    # another run's controller answering this step, and another run's simulator's state
    cmd.publish(f.Command(header=f.header(t), run_id=run_id, agent_id="team1/leader", step=k,
                          torque=f.floats(np.array([500.0, -500.0]))))
    state.publish(f.State(header=f.header(t), run_id=run_id, agent_id="team1/follower1", team=1, index=1,
                          role=1, step=k, state=f.floats(np.full(27, 0.3))))
    sent += 1
    if sent % 50 == 0:
        print("SENT", sent, flush=True)
"""


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_stray_node_of_another_run_is_dropped_and_counted_and_changes_nothing(tmp_path, backend):
    """Run identity (N40), real processes: a stray node of run 999 publishes, every step of a
    running set's /clock, a command for team1/leader (500 N m, the current step) and a state for
    team1/follower1. The simulator drops the commands and the controllers the states, both counted;
    the run's states equal the in-process loop's bit for bit; the recording keeps the stray
    messages and the loader leaves them out, counted."""
    import subprocess
    import sys
    from hybrid_team_sim.inprocess import run_inprocess
    from hybrid_team_sim.recording.bag import load_run
    domain = fresh_domain_id()
    scen = _scenario(tmp_path, "a", 3.0)
    env = node_environment(True, domain, backend)
    stray = subprocess.Popen([sys.executable, "-c", STRAY, str(scen), "999"], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        assert stray.stdout.readline().startswith("READY"), stray.stderr.read()
        bag_file = tmp_path / "a.mcap"
        L = Launch(load_scenario(scen), str(scen), str(bag_file), env=env, log=lambda m: None,
                   echo_prefixes=("agent_controller",))
        out = L.run()
    finally:
        stray.terminate()
        s_out, s_err = stray.communicate(timeout=30)
    s = out["summary"]
    assert s["completed"] and out["died"] == [], out["output_tails"]
    assert s["run_id"] == out["run_id"] == L.run_id != 999
    assert s["foreign_run_messages"] > 100 and s["foreign_run_ids"] == [999], (s, s_out[-300:], s_err[-300:])
    assert sum(s["misses"].values()) == 0 and s["dropped_commands"]["team1/leader"] == 0
    runs = [json.loads(line[4:]) for p in L.procs if p.executable == "agent_controller"
            for line in p.lines if line.startswith("RUN ")]
    assert len(runs) == sum(p.executable == "agent_controller" for p in L.procs)
    assert all(r["run_id"] == L.run_id for r in runs)
    assert max(r["foreign_run_messages"] for r in runs) > 100        # follower1's controller
    rec = load_run(bag_file)
    want = run_inprocess(load_scenario(scen), int(s["steps"]))
    for aid, a in rec.agents.items():
        # (a flake seen once in CI on rclpy, 2026-12-22: every state equal up to step 1, ~1e-6 off from
        # step 2; the controllers' counters are in the message to tell a stale reference from other causes)
        np.testing.assert_array_equal(a.state, want["states"][aid], err_msg=f"{aid}; controllers: {runs}")
    assert not np.any(np.abs(rec.agents["team1/leader"].torque) >= 500.0)
    assert rec.dropped.get("/team1/leader/command other run", 0) > 100
    assert rec.dropped.get("/team1/follower1/state other run", 0) > 100
