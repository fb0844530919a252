"""Run-time benchmark (issue 4): the paper's full 3 x (1 + 6) set over DDS in lock-step at 100 Hz,
and the same scenario stepped in one process without DDS, side by side.

Prints: controller compute time per step (median, per role, from the recorded diagnostics), the
state -> command round trip measured by the simulator (median, p99), and the real-time factor of
both runs with their ratio. Targets (issue 4): follower step <= 50 us median, round trip <= 1 ms
p99, distributed lock-step >= 1x real time.

Each topic mode runs as fast as the lock-step goes (`lockstep.mode: lockstep`) and, with
`--modes ... realtime`, paced at 1x real time (`lockstep.mode: realtime`: each step has its 10 ms
wall-clock slot and the nodes idle between steps), the round trip a deployed loop sees (N28).

    .venv/bin/python bench/runtime.py [--duration 10] [--scenario FILE] [--agents-per-process N (scenario: 7)]
                                      [--simulators single|per_team] [--backends dds rclpy]
                                      [--rclpy-executors events single]
                                      [--topics per_agent per_team] [--modes lockstep realtime]

Every run is repeated per transport backend (`--backends`: the native Cyclone DDS nodes and the
rclpy nodes; for rclpy once per `--rclpy-executors`), one after the other in this one run, and a
table at the end puts them side by side (design/NOTES.md N32).
"""
import argparse
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "ros_ws/src/hybrid_team_control/scenarios/paper.yaml"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds [10]")
    ap.add_argument("--scenario", default=str(PAPER))
    ap.add_argument("--agents-per-process", type=int, default=None,
                    help="override the scenario's processes.agents_per_process (paper.yaml: 7)")
    ap.add_argument("--topics", choices=("per_agent", "per_team"), nargs="+", default=["per_agent", "per_team"],
                    help="processes.topics, each run in turn [per_agent per_team] (N27)")
    ap.add_argument("--modes", choices=("lockstep", "realtime"), nargs="+", default=["lockstep", "realtime"],
                    help="lockstep.mode, each run in turn [lockstep realtime]")
    ap.add_argument("--simulators", choices=("single", "per_team"), default=None,
                    help="override the scenario's processes.simulators")
    ap.add_argument("--backends", choices=("dds", "rclpy"), nargs="+", default=["dds", "rclpy"],
                    help="transport backends, each run in turn [dds rclpy]")
    ap.add_argument("--rclpy-executors", choices=("events", "single"), nargs="+", default=["events"],
                    help="rclpy executors for the rclpy runs [events]")
    return ap


def _base_config(a) -> dict:
    cfg = yaml.safe_load(Path(a.scenario).read_text())
    cfg["duration"] = a.duration
    if a.agents_per_process is not None:
        cfg.setdefault("processes", {})["agents_per_process"] = a.agents_per_process
    if a.simulators:
        cfg["processes"]["simulators"] = a.simulators
    cfg["gains"]["dir"] = str((ROOT / cfg["gains"]["dir"]).resolve())
    return cfg


def _per_role(values_of, agents) -> dict:
    """role -> the concatenated `values_of(agent)` of its agents."""
    out = {"leader": [], "follower": []}
    for ag in agents:
        out[ag.role].extend(values_of(ag))
    return out


def _distributed(scen: Path, bag: Path, label: str, topics: str, mode: str) -> tuple:
    """One launched run, recorded; prints its figures and returns (summary, side-by-side row)."""
    from hybrid_team_sim.launcher import launch
    from hybrid_team_sim.recording.bag import load_run
    t0 = time.perf_counter()
    res = launch(scen, record=str(bag), domain_id=random.randint(1, 100), localhost=True, log=lambda m: None)
    wall = time.perf_counter() - t0
    s = res["summary"]
    run = load_run(bag)
    comp = _per_role(lambda ag: ag.compute_time_us.tolist(), run.agents.values())
    cpu = _per_role(lambda ag: ag.compute_cpu_us.tolist(), run.agents.values())
    pace = "lock-step" if mode == "lockstep" else "paced at 1x real time"
    print(f"\n== distributed (separate processes, backend {label}, {pace}), processes.topics: {topics} ==")
    print(f"  real-time factor            {s['real_time_factor']:.2f}  ({s['steps']} steps in {s['wall_s']:.1f} s; "
          f"launch incl. start-up {wall:.1f} s)")
    print(f"  state->command round trip   median {s['round_trip_us']['median']:.0f} us, "
          f"p99 {s['round_trip_us']['p99']:.0f} us  (n = {s['round_trip_us']['n']})")
    ph = s.get("step_phase_us") or {}
    if ph:
        print("  simulator step, mean us     " + ", ".join(f"{k.replace('_', ' ')} {v:.0f}" for k, v in ph.items()))
    for role, v in comp.items():
        if v:
            print(f"  controller step ({role:8s})  median {np.median(v):.0f} us, p99 {np.percentile(v, 99):.0f} us wall; "
                  f"CPU median {np.median(cpu[role]):.0f} us")
    print(f"  misses {sum(s['misses'].values())}, died {res['died'] or 'none'}\n")
    fcpu = np.median(cpu["follower"]) if cpu["follower"] else float("nan")
    return s, (label, topics, mode, s["real_time_factor"], fcpu, s["round_trip_us"]["median"], s["round_trip_us"]["p99"])


def _inprocess(sc, dist: dict) -> None:
    """The same scenario stepped in one process without DDS, and each lock-step run's ratio to it."""
    from hybrid_team_sim.inprocess import run_inprocess
    ip = run_inprocess(sc, sc.n_steps)
    ipc = _per_role(lambda ag: ip["compute_us"][ag.agent_id], sc.agents)
    ipcpu = _per_role(lambda ag: ip["compute_cpu_us"][ag.agent_id], sc.agents)
    print("\n== in one process, no DDS (same classes) ==")
    print(f"  real-time factor            {ip['real_time_factor']:.2f}  ({ip['steps']} steps in {ip['wall_s']:.1f} s)")
    for role, v in ipc.items():
        if v:
            print(f"  controller step ({role:8s})  median {np.median(v):.0f} us wall; CPU median {np.median(ipcpu[role]):.0f} us")
    for (topics, mode, label), s in dist.items():
        if mode == "lockstep":
            print(f"\nratio distributed ({label}, {topics}) / in-process real-time factor: "
                  f"{s['real_time_factor'] / ip['real_time_factor']:.2f}")


def _side_by_side(table: list) -> None:
    print("\n== side by side (this run) ==")
    print(f"  {'backend':24s} {'topics':10s} {'mode':9s} {'RTF':>6s} {'follower CPU us':>16s} {'round trip median/p99 us':>26s}")
    for label, topics, mode, rtf, fcpu, rtm, rtp in table:
        print(f"  {label:24s} {topics:10s} {mode:9s} {rtf:6.2f} {fcpu:16.0f} {rtm:12.0f} / {rtp:<10.0f}")
    base = {(t, m): r for lb, t, m, r, *_ in table if lb == "dds"}
    for label, topics, mode, rtf, *_ in table:
        if label != "dds" and (topics, mode) in base:
            print(f"  RTF ratio {label} / dds ({topics}, {mode}): {rtf / base[topics, mode]:.2f}")
    print("targets: follower step <= 50 us median (CPU time of the step; wall time adds preemption); "
          "round trip <= 1000 us p99; distributed RTF >= 1")


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    from hybrid_team_control.runtime.scenario import load_scenario
    cfg = _base_config(a)
    tmp = Path(tempfile.mkdtemp(prefix="bench-runtime-"))
    dist, table = {}, []
    backends = [(b, e) for b in a.backends for e in (a.rclpy_executors if b == "rclpy" else [None])]
    for topics, mode, (backend, executor) in [(t, m, b) for t in a.topics for m in a.modes for b in backends]:
        os.environ["HYBRID_TEAM_BACKEND"] = backend
        if executor:
            os.environ["HYBRID_TEAM_RCLPY_EXECUTOR"] = executor
        label = backend + (f" ({executor} executor)" if executor else "")
        cfg["processes"]["topics"] = topics
        cfg["lockstep"]["mode"] = mode
        scen = tmp / f"scenario_{topics}_{mode}.yaml"
        scen.write_text(yaml.safe_dump(cfg, sort_keys=False))
        sc = load_scenario(scen)
        print(f"scenario {sc.name}: {len(sc.agents)} agents, {a.duration:g} s at {1 / sc.control_period:g} Hz, "
              f"{sc.processes.agents_per_process} agent(s) per controller process, simulators "
              f"{sc.processes.simulators}, topics {topics}, mode {mode}; load average {os.getloadavg()[0]:.1f}")
        bag = tmp / f"run_{topics}_{mode}_{backend}_{executor}.mcap"
        dist[topics, mode, label], row = _distributed(scen, bag, label, topics, mode)
        table.append(row)
    _inprocess(sc, dist)
    _side_by_side(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
