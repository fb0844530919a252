"""What the visualizer node costs (issue 17): the paper's set (3 x (1 + 6), lock-step at 100 Hz,
recorded) launched without and with `visualization.enabled` (30 Hz of simulated time: /tf, joint
states, robot descriptions, /formation/markers), one after the other in this one run, per backend.

Prints the real-time factor of each run side by side, with its wall time, the recording's size,
the visualizer's ticks and the CPU time it used during the run; the ratio with / without per
backend. `--repeat N`
alternates the pair N times (the machine's load drifts; compare pairs, not single runs).

    .venv/bin/python bench/visualization.py [--duration 10] [--scenario FILE] [--backends dds rclpy]
                                            [--rate 30] [--repeat 1]
"""
import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import yaml

def _parser() -> argparse.ArgumentParser:
    from hybrid_team_control import resources
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(resources.find_data("scenarios/paper.yaml")),
                    help="scenario YAML [the paper's]")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds [10]")
    ap.add_argument("--backends", choices=("dds", "rclpy"), nargs="+", default=["dds", "rclpy"],
                    help="transport backends, each run in turn [dds rclpy]")
    ap.add_argument("--rate", type=float, default=30.0, help="visualization.rate [30 Hz of simulated time]")
    ap.add_argument("--repeat", type=int, default=1, help="pairs (without, with) per backend [1]")
    return ap


def _scenario(a, tmp: Path, enabled: bool) -> Path:
    from hybrid_team_control.runtime.scenario import load_scenario
    cfg = yaml.safe_load(Path(a.scenario).read_text())
    cfg["duration"] = a.duration
    cfg["gains"]["dir"] = str(load_scenario(a.scenario, check_gain_files=False).gains_dir)   # resolved
    cfg["visualization"] = {"enabled": enabled, "rate": a.rate}
    p = tmp / f"scenario_{'vis' if enabled else 'plain'}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def _one(scen: Path, bag: Path, backend: str, enabled: bool) -> tuple:
    """One launched, recorded run: (backend, with/without, RTF, wall s, MB, ticks, misses, complete,
    the visualizer's CPU s after its READY)."""
    from hybrid_team_sim.launcher import launch
    os.environ["HYBRID_TEAM_BACKEND"] = backend
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = launch(scen, record=str(bag), domain_id=random.randint(1, 100), localhost=True, log=lambda m: None)
    wall = time.perf_counter() - t0
    s = res["summary"] or {}
    rec = res["recording"] or {}
    ticks = cpu = None
    for line in res["output_tails"].get("visualizer", []):
        if line.startswith("visualizer: "):
            stats = json.loads(line[len("visualizer: "):])
            ticks, cpu = stats["ticks"], stats.get("cpu_s")
    row = (backend, "with" if enabled else "without", s.get("real_time_factor", 0.0), s.get("wall_s", 0.0),
           bag.stat().st_size / 1e6 if bag.exists() else 0.0, ticks, sum((s.get("misses") or {}).values()),
           bool(rec.get("complete")), cpu)
    print(f"  {backend:6s} {row[1]:8s} visualizer: RTF {row[2]:.2f} ({s.get('steps', 0)} steps in {row[3]:.1f} s; "
          f"launch {wall:.0f} s), recording {row[4]:.1f} MB, complete {row[7]}, ticks {ticks}, visualizer CPU {cpu} s, "
          f"misses {row[6]}, died {res['died'] or 'none'}; load average before {load:.1f}", flush=True)
    return row


def _side_by_side(rows: list) -> None:
    print("\n== side by side (this run) ==")
    print(f"  {'backend':8s} {'visualizer':11s} {'RTF':>6s} {'wall s':>7s} {'MB':>7s} {'ticks':>6s} {'misses':>7s} "
          f"{'its CPU s':>10s}")
    for backend, vis, rtf, wall, mb, ticks, misses, _, cpu in rows:
        print(f"  {backend:8s} {vis:11s} {rtf:6.2f} {wall:7.1f} {mb:7.1f} {ticks if ticks is not None else '-':>6} "
              f"{misses:7d} {cpu if cpu is not None else '-':>10}")
    for backend in dict.fromkeys(r[0] for r in rows):
        off = [r[2] for r in rows if r[0] == backend and r[1] == "without"]
        on = [r[2] for r in rows if r[0] == backend and r[1] == "with"]
        if off and on:
            ratios = [b / a for a, b in zip(off, on) if a > 0]
            print(f"  RTF with / without the visualizer ({backend}): "
                  + ", ".join(f"{x:.2f}" for x in ratios) + " (per pair)")


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-visualization-"))
    scen = {flag: _scenario(a, tmp, flag) for flag in (False, True)}
    from hybrid_team_control.runtime.scenario import load_scenario
    sc = load_scenario(scen[True])
    print(f"scenario {sc.name}: {len(sc.agents)} agents, {a.duration:g} s at {1 / sc.control_period:g} Hz, "
          f"topics {sc.processes.topics}, {sc.processes.agents_per_process} agent(s) per controller process; "
          f"visualizer at {a.rate:g} Hz of simulated time")
    rows = []
    for backend in a.backends:
        for k in range(a.repeat):
            for flag in (False, True):
                rows.append(_one(scen[flag], tmp / f"{backend}_{k}_{int(flag)}.mcap", backend, flag))
    _side_by_side(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
