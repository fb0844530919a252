"""Overload benchmark (issue 16 item 6): one controller process made N x slower than its budget
(an injected delay of N control periods per step, the agent_controller's `extra_compute_s`), side by
side with the same run without it, in lock-step and paced at 1x real time.

Prints per run: real-time factor, the slow agent's late (held) commands, the other agents' misses
and their worst formation error (from the recorded diagnostics), and the ratios to the no-fault run.
What to expect: lock-step waits for the slow controller (every agent stays under control; the
real-time factor drops to about 1/N of the budget-bound rate); paced at 1x the slow agent misses
its deadlines (counted, its torque held) while the others keep theirs.

    .venv/bin/python bench/overload.py [--scenario tests/data/scenario_small.yaml] [--duration 4]
                                       [--slowdown 5] [--agent team1/follower1] [--backend dds]
                                       [--modes lockstep realtime]
"""
import argparse
import os
import sys
import tempfile
import threading
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests/data/scenario_small.yaml"


def _run(scenario: Path, bag: Path, slow_process: str | None, delay: float, backend: str) -> dict:
    from hybrid_team_control.runtime.scenario import load_scenario
    from hybrid_team_sim.launcher import Launch, node_environment
    from hybrid_team_sim.recording.bag import load_run
    sc = load_scenario(scenario)
    env = node_environment(True, int(os.environ.get("ROS_DOMAIN_ID", "77")), backend)
    L = Launch(sc, str(scenario), str(bag), env=env, log=lambda m: None)
    if slow_process:
        proc = next(p for p in L.procs if p.name == slow_process)
        proc.argv = proc.argv + ["-p", f"extra_compute_s:={delay!r}"]
    out = {}
    th = threading.Thread(target=lambda: out.update(L.run()))
    th.start()
    th.join()
    run = load_run(bag)
    worst = {aid: float(a.position_error.max()) if a.position_error.size else float("nan")
             for aid, a in run.agents.items()}
    return {"summary": out["summary"], "worst_error": worst, "died": out["died"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(SMALL))
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds [4]")
    ap.add_argument("--slowdown", type=float, default=5.0, help="the slow controller's step, in control periods [5]")
    ap.add_argument("--agent", default="team1/follower1", help="the agent whose controller process is slowed")
    ap.add_argument("--backend", choices=("dds", "rclpy"), default="dds")
    ap.add_argument("--modes", choices=("lockstep", "realtime"), nargs="+", default=["lockstep", "realtime"])
    a = ap.parse_args(argv)
    from hybrid_team_sim.node_set import controller_groups
    from hybrid_team_control.runtime.scenario import load_scenario

    cfg = yaml.safe_load(Path(a.scenario).read_text())
    cfg["duration"] = a.duration
    if not Path(cfg["gains"]["dir"]).is_absolute():          # relative to the repository (design/gains)
        cfg["gains"]["dir"] = str((ROOT / cfg["gains"]["dir"]).resolve())
    tmp = Path(tempfile.mkdtemp(prefix="bench-overload-"))
    rows = []
    for mode in a.modes:
        cfg["lockstep"] = {**cfg.get("lockstep", {}), "mode": mode}
        scen = tmp / f"{mode}.yaml"
        scen.write_text(yaml.safe_dump(cfg, sort_keys=False))
        sc = load_scenario(scen)
        period = sc.control_period
        groups = controller_groups(sc)
        g = next(i for i, grp in enumerate(groups) if a.agent in grp)
        slow = (f"agent_controller_{sc.agent(a.agent).node_name}" if len(groups[g]) == 1
                else f"agent_controllers_{g}")
        slowed = set(groups[g])
        res = {}
        for label, proc in (("no fault", None), (f"{a.slowdown:g}x slow", slow)):
            print(f"[overload] {mode}: {label} ({a.backend}, {a.duration:g} s) ...", file=sys.stderr, flush=True)
            res[label] = _run(scen, tmp / f"{mode}_{label.replace(' ', '_')}.mcap", proc, a.slowdown * period, a.backend)
        base = res["no fault"]
        for label, r in res.items():
            s = r["summary"]
            others = [x for x in s["misses"] if x not in slowed]
            rows.append((mode, label, s["real_time_factor"], s["real_time_factor"] / base["summary"]["real_time_factor"],
                         sum(s["misses"][x] for x in slowed), sum(s["misses"][x] for x in others),
                         max(r["worst_error"][x] for x in others), max(base["worst_error"][x] for x in others),
                         bool(s["completed"]) and not r["died"]))
    print(f"\nOverload: {a.agent}'s controller process {a.slowdown:g}x its budget "
          f"({a.slowdown:g} control periods per step), backend {a.backend}")
    print("| mode | run | real-time factor | vs no fault | slow agents' misses | others' misses "
          "| others' worst position error [m] | no-fault value [m] | completed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for mode, label, rtf, ratio, m_slow, m_oth, worst, base_worst, ok in rows:
        print(f"| {mode} | {label} | {rtf:.2f} | {ratio:.2f} | {m_slow} | {m_oth} | {worst:.3f} | {base_worst:.3f} | {ok} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
