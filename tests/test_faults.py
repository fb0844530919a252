"""Faults and scale-out (issue 5), each on the reduced scenario launched as separate processes:
per-team simulators vs one, a killed and restarted follower controller, a SIGKILLed recorder,
lossy links, a restarted leader_reference, and the free-running real-time mode."""
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_sim.launcher import Launch, node_environment
from hybrid_team_sim.recording.bag import load_run
from conftest import BACKENDS, fresh_domain_id

SMALL = Path("tests/data/scenario_small.yaml")
pytestmark = pytest.mark.slow


@pytest.fixture(autouse=True, params=BACKENDS)
def each_backend(request, monkeypatch):
    """Every fault test on each transport backend (the launched nodes inherit it)."""
    monkeypatch.setenv("HYBRID_TEAM_BACKEND", request.param)
    return request.param


def _scenario(tmp_path, name="s", **top):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(cfg.get(k), dict):
            cfg[k].update(v)
        else:
            cfg[k] = v
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def _start(tmp_path, scen: Path, bag: Path):
    sc = load_scenario(scen)
    L = Launch(sc, str(scen), str(bag), env=node_environment(True, fresh_domain_id()), log=lambda m: None)
    out = {}
    th = threading.Thread(target=lambda: out.update(L.run()))
    th.start()
    return L, th, out


def _sim_time(L) -> float:
    """Latest simulated time the simulator printed (progress lines every 10 %)."""
    t = 0.0
    for p in L.procs:
        if p.name.startswith("plant_simulator"):
            for line in list(p.lines):
                if line.startswith("plant_simulator: t ="):
                    t = max(t, float(line.split("=")[1].split("/")[0]))
    return t


def _wait(pred, timeout=180.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.05)


def _kill_and_restart(L, name: str, at_sim_time: float, down_s: float) -> None:
    """SIGKILL process `name` once the run reaches `at_sim_time`, start it again `down_s` later
    with the same command line (what a supervisor would do)."""
    proc = next(p for p in L.procs if p.name == name)
    _wait(lambda: _sim_time(L) >= at_sim_time)
    os.killpg(proc.popen.pid, signal.SIGKILL)
    time.sleep(down_s)
    proc.popen = subprocess.Popen(proc.argv, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, text=True, env=L.env, start_new_session=True)


def _states(bag: Path) -> dict:
    out = {}
    with AnyReader([bag]) as r:
        for c, _, raw in r.messages():
            if c.topic.endswith("/state"):
                m = r.deserialize(raw, c.msgtype)
                out.setdefault(c.topic, {})[m.step] = np.array(m.state)
    return out


def test_per_team_simulators_agree_with_one_simulator(tmp_path):
    bags = {}
    for mode in ("single", "per_team"):
        scen = _scenario(tmp_path, mode, duration=2.0, processes={"simulators": mode})
        bags[mode] = tmp_path / f"{mode}.mcap"
        L, th, out = _start(tmp_path, scen, bags[mode])
        th.join(300)
        assert out["summary"]["completed"] and out["died"] == []
        if mode == "per_team":
            assert sum(p.name.startswith("plant_simulator_team") for p in L.procs) == 2
    a, b = _states(bags["single"]), _states(bags["per_team"])
    assert a.keys() == b.keys() and len(a) == 6
    worst = max(np.abs(a[t][k] - b[t][k]).max() for t in a for k in a[t])
    assert worst < 1e-9, worst                 # stated tolerance; the arithmetic is the same


def _kill_at(L, name: str, at_sim_time: float) -> None:
    proc = next(p for p in L.procs if p.name == name)
    _wait(lambda: _sim_time(L) >= at_sim_time)
    os.killpg(proc.popen.pid, signal.SIGKILL)


def _status_by_step(bag: Path, topic: str) -> dict:
    with AnyReader([bag]) as r:
        return {int(m.step): int(m.status) for c, _, raw in r.messages() if c.topic == topic
                for m in [r.deserialize(raw, c.msgtype)]}


@pytest.fixture(scope="module")
def no_fault_8s(tmp_path_factory):
    """The 8 s reduced scenario without faults, per backend: the wall time and formation errors
    the fault runs are held to."""
    out = {}

    def run(backend):
        if backend not in out:
            d = tmp_path_factory.mktemp(f"nofault_{backend}")
            scen = _scenario(d, duration=8.0)
            L, th, res = _start(d, scen, d / "base.mcap")
            th.join(600)
            assert res["summary"]["completed"] and res["died"] == []
            out[backend] = (res, load_run(d / "base.mcap"))
        return out[backend]
    return run


def test_a_killed_controller_is_not_waited_for_and_its_agent_gets_the_safe_input(tmp_path, each_backend, no_fault_8s):
    """kill -9 of a follower's controller at 2 s with the scenario's 2 s lock-step timeout and no
    respawn (N39): the simulator stops waiting for it once its liveliness lapses (0.5 s lease), so
    the run takes at most 1.5x the no-fault wall time; no miss is counted; the agent's last torque
    is held for failure.hold_steps, then it gets the safe input, both in the bag's AgentState.status;
    every other agent's formation error stays within its no-fault value + 0.05 m."""
    base, base_run = no_fault_8s(each_backend)
    scen = _scenario(tmp_path, duration=8.0)
    bag = tmp_path / "kill.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    _kill_at(L, "agent_controller_team1_follower1", 2.0)
    th.join(600)
    s = out["summary"]
    assert s["completed"] and not s["failed"]
    assert ("agent_controller_team1_follower1", -9) in out["died"] and out["unrecovered"] == ["agent_controller_team1_follower1"]
    assert sum(s["misses"].values()) == 0, s["misses"]
    lost = s["lost_controllers"]
    assert list(lost) == ["team1/follower1"] and lost["team1/follower1"]["events"] == 1
    assert s["lost_at_end"] == ["team1/follower1"]
    assert s["wall_s"] <= 1.5 * base["summary"]["wall_s"], (s["wall_s"], base["summary"]["wall_s"])
    status = _status_by_step(bag, "/team1/follower1/state")
    held = sorted(k for k, v in status.items() if v == 2)
    fallback = sorted(k for k, v in status.items() if v == 3)
    assert len(held) == 20 and fallback == list(range(held[-1] + 1, s["steps"] + 1))   # hold_steps 20, then safe
    assert 200 <= held[0] <= 300 and all(v == 0 for k, v in status.items() if 0 < k < held[0])
    assert lost["team1/follower1"]["steps"] == s["steps"] - held[0] + 1
    run = load_run(bag)
    for aid, a in run.agents.items():
        if aid == "team1/follower1":
            continue
        b = base_run.agents[aid]
        assert a.position_error.max() <= b.position_error.max() + 0.05, aid


def test_a_respawned_controller_rejoins_catches_up_and_the_launch_reports_it(tmp_path, each_backend):
    """processes.respawn: the launcher restarts the killed controller after the backoff; the
    simulator holds / falls back for its agent meanwhile (the run does not wait: the formation moves
    on at the scenario's 0.15 m/s and leaves the standing follower behind) and waits for it again
    once its writer is alive. The new controller starts its reference model at the follower's
    measured pose and catches up (N41): no divergence, the follower within 5 cm of its catching-up
    reference throughout, its distance to the formation at the end within 0.1 m of what the
    planned catch-up leaves (a 1-2 m gap takes 20-40 s at 0.1 m/s: the run may end first)."""
    from hybrid_team_sim.report.metrics import reference_input, resolve_config
    scen = _scenario(tmp_path, duration=30.0,
                     processes={"respawn": {"enabled": True, "max_restarts": 2, "backoff": 0.5}})
    bag = tmp_path / "respawn.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    _kill_at(L, "agent_controller_team1_follower1", 1.6)
    th.join(900)
    s = out["summary"]
    assert s["completed"] and not s["failed"]
    assert ("agent_controller_team1_follower1", -9) in out["died"]
    assert [(n, k) for n, k, _ in out["restarted"]] == [("agent_controller_team1_follower1", 1)]
    assert out["unrecovered"] == []
    assert s["lost_controllers"]["team1/follower1"]["events"] == 1 and s["lost_at_end"] == []
    assert all(v == 0 for k, v in s["misses"].items() if k != "team1/follower1")
    status = _status_by_step(bag, "/team1/follower1/state")
    lost_steps = [k for k, v in status.items() if v in (2, 3)]
    assert lost_steps and max(lost_steps) < s["steps"] - 200            # back well before the end
    assert all(status[k] == 0 for k in range(max(lost_steps) + 1, s["steps"] + 1))
    run = load_run(bag)                                         # rosbags reads it (complete file)
    a = run.agents["team1/follower1"]
    gap = np.flatnonzero(np.diff(a.diag_step) > 1)
    assert gap.size >= 1                                        # a hole in its diagnostics ...
    rejoin = a.diag_t[gap[0] + 1]
    after = a.position_error[a.diag_t >= rejoin]
    assert after.size > 500 and after.max() < 0.05, after.max()          # ... then it tracks again
    rt, r, how = reference_input(run, a, resolve_config())     # the formation's r(t) (30)
    assert "recorded" in how, how
    ef = np.hypot(a.state[:, 12] - np.interp(a.state_t, rt, r[:, 0]),
                  a.state[:, 13] - np.interp(a.state_t, rt, r[:, 1]))
    at_rejoin, end = ef[a.state_t >= rejoin][0], ef[-1]
    # on the planned catch-up (N41): |Δ| = δ0 σ(τ) left at the end, T from the policy's peak speed
    pol = load_scenario(scen).rejoin
    T = max(pol.min_time, 15 * at_rejoin / (8 * pol.speed))
    tau = min(1.0, (a.state_t[-1] - rejoin) / T)
    planned = at_rejoin * (1 - tau ** 3 * (10 - 15 * tau + 6 * tau ** 2))
    assert at_rejoin > 0.1 and end < at_rejoin - 0.5 * (at_rejoin - planned), (at_rejoin, planned, end)
    assert end < planned + 0.1, (at_rejoin, planned, end)


def test_recorder_sigkill_leaves_a_readable_bag_and_report_works(tmp_path):
    scen = _scenario(tmp_path, duration=5.0)
    bag = tmp_path / "cut.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    rec = next(p for p in L.procs if p.name == "recorder")
    _wait(lambda: _sim_time(L) >= 2.0)
    os.killpg(rec.popen.pid, signal.SIGKILL)
    th.join(300)
    assert out["summary"]["completed"]                          # the loop does not need the recorder
    run = load_run(bag)
    assert run.truncated and len(run.agents) == 6
    assert run.agents["team1/leader"].state_t.max() >= 1.0     # at most the last chunk lost
    from hybrid_team_sim.report.report import main as report_main
    assert report_main([str(bag), "--out", str(tmp_path / "rep"), "--labels", "hinf",
                        "--gains-dir", str(Path("design/gains").resolve())]) == 0
    assert (tmp_path / "rep" / "report.md").stat().st_size > 0



def test_recorder_stalled_for_1_5_s_still_records_every_sample(tmp_path):
    """A recorder that stops reading (SIGSTOP: what a GC pause or a slow disk does, longer) is
    repaired from the writers' history once it reads again (transport.qos.STREAM, NOTES N38):
    the launcher's published-vs-recorded check finds nothing missing, and the bag holds every
    step of every agent."""
    scen = _scenario(tmp_path, duration=4.0)
    bag = tmp_path / "stall.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    rec = next(p for p in L.procs if p.name == "recorder")
    _wait(lambda: _sim_time(L) >= 1.0)
    os.killpg(rec.popen.pid, signal.SIGSTOP)
    try:
        stalled_from = _sim_time(L)
        time.sleep(1.5)
        stalled_to = _sim_time(L)
    finally:
        os.killpg(rec.popen.pid, signal.SIGCONT)
    th.join(300)
    assert stalled_to - stalled_from >= 0.2, (stalled_from, stalled_to)   # the loop ran meanwhile
    assert out["summary"]["completed"] and out["died"] == []
    assert out["recording"]["complete"], out["recording"]
    steps = out["summary"]["steps"]
    states = _states(bag)
    assert len(states) == 6
    assert all(sorted(v) == list(range(steps + 1)) for v in states.values())

def test_lossy_links_ten_percent_drops_still_converge(tmp_path):
    scen = _scenario(tmp_path, duration=8.0, links={"drop": 0.1}, lockstep={"timeout": 0.5})
    bag = tmp_path / "lossy.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    th.join(600)
    s = out["summary"]
    assert s["completed"] and not s["failed"] and sum(s["misses"].values()) == 0
    assert all(v > 0 for v in s["link_drops"].values())
    with AnyReader([bag]) as r:
        last = {}
        for c, _, raw in r.messages():
            if c.topic.endswith("/diagnostics"):
                last[c.topic] = r.deserialize(raw, c.msgtype)
    assert len(last) == 6
    for topic, m in last.items():
        assert m.lost_inputs > 0, topic                         # drops counted in the diagnostics
        assert m.position_error < 0.2, (topic, m.position_error)


def test_restarted_leader_reference_agents_keep_the_last_reference_and_resume(tmp_path):
    scen = _scenario(tmp_path, duration=6.0, lockstep={"timeout": 0.2})
    bag = tmp_path / "ref.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    _kill_and_restart(L, "leader_reference", at_sim_time=1.2, down_s=1.5)
    th.join(600)
    s = out["summary"]
    assert s["completed"] and not s["failed"]
    run = load_run(bag)
    for a in run.agents.values():
        assert a.stale_reference_steps[-1] > 0                       # stale reference steps counted
        assert np.all(np.diff(a.diag_step) >= 1)
        assert a.position_error[-1] < 0.2, a.agent_id           # resumed tracking


def test_free_running_real_time_mode(tmp_path):
    scen = _scenario(tmp_path, duration=3.0, lockstep={"mode": "realtime", "timeout": 1.0})
    bag = tmp_path / "rt.mcap"
    L, th, out = _start(tmp_path, scen, bag)
    th.join(300)
    s = out["summary"]
    assert s["completed"] and s["mode"] == "realtime"
    assert 0.5 < s["real_time_factor"] <= 1.02                 # paced by the wall clock
    # deadline misses are counted per agent, for every agent, within the steps run
    assert set(s["misses"]) == {a.agent_id for a in load_scenario(scen).agents}
    assert all(type(v) is int and 0 <= v <= s["steps"] for v in s["misses"].values()), s["misses"]
