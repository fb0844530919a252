"""Scale-out benchmark (issue 5): N teams x (1 + 20) agents at 50 Hz, lock-step over DDS, with
composition (--agents-per-process controllers per process, default 105 = five teams) and per-team
simulators (--teams-per-simulator teams per simulator process, default 5; 1 = one process per
team); the real-time factor, the CPU time of stepping (per node kind, start-up excluded) and the
resident memory of the node set, for 1, 5 and 10 teams (21, 105, 210 agents), with the agents'
messages batched per team (processes.topics: per_team, N27) and one topic per agent (per_agent),
side by side. Target (issue 5): 210 agents at >= 1x real time at 50 Hz.

    .venv/bin/python bench/scale.py [--teams 1 5 10] [--duration 2] [--topics per_team per_agent]
                                    [--agents-per-process 105] [--teams-per-simulator 5]
                                    [--simulators per_team|single]
"""
import argparse
import random
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def scenario(teams: int, duration: float, agents_per_process: int = 21, simulators: str = "per_team",
             topics: str = "per_team", teams_per_simulator: int = 1) -> dict:
    followers = [{"offset": {"frame": "leader", "keyframes": [[0, [-0.8 - 0.6 * (j // 2), 0.6 if j % 2 else -0.6]]]}}
                 for j in range(20)]
    return {
        "version": 1, "name": f"scale-{teams}x21", "duration": duration, "seed": 1,
        "rates": {"control": 50.0, "integration_step": 0.02, "reference_lookahead": 10},
        "lockstep": {"mode": "lockstep", "timeout": 5.0, "start_timeout": 300.0},
        "gains": {"dir": str(ROOT / "design/gains"), "kind": "hinf"},
        "disturbance": {"variance": 0.01, "channels": "velocity", "steps": []},
        "coupling": {"gain": 0.01, "channels": "velocity"},
        "processes": {"agents_per_process": agents_per_process, "simulators": simulators, "topics": topics,
                      "teams_per_simulator": teams_per_simulator},
        "formation": {
            "leader_path": {"type": "sine", "length": 20.0, "amplitude": 0.5, "wavelength": 10.0,
                            "speed": 0.15, "ramp_time": 2.0},
            "duration": 100.0,
            "teams": [{"followers": followers}] + [{"leader_offset": [0.0, 8.0 * i], "followers": followers}
                                                    for i in range(1, teams)],
        },
    }


def children_usage():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def rss_sampler(launch, out, stop):
    import os
    peak = 0
    while not stop.is_set():
        total = 0
        for p in launch.procs:
            try:
                with open(f"/proc/{p.popen.pid}/status") as f:
                    for line in f:
                        if line.startswith("VmRSS:"):
                            total += int(line.split()[1])
            except (OSError, AttributeError):
                pass
        peak = max(peak, total)
        time.sleep(0.5)
    out["rss_mib"] = peak / 1024


def cpu_ticks(launch) -> dict:
    """node kind (simulator / controllers / reference) -> CPU seconds of its processes so far."""
    import os
    hz, out = os.sysconf("SC_CLK_TCK"), {}
    for p in launch.procs:
        kind = ("simulators" if p.name.startswith("plant_simulator") else
                "controllers" if p.name.startswith("agent_controller") else p.name)
        try:
            with open(f"/proc/{p.popen.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / hz
        except (OSError, AttributeError, IndexError):
            pass
    return out


class RunWindow:
    """CPU of the node set between the first simulator's 10 % and 100 % progress lines: the cost of
    stepping, without the start-up (process start, kernel loading, discovery)."""

    def __init__(self):
        self.launch, self.marks = None, []

    def log(self, line: str) -> None:
        first = next(p.name for p in self.launch.procs if p.name.startswith("plant_simulator"))
        if "plant_simulator: t =" in line and line.startswith(f"[{first}]"):
            t = float(line.split("t =")[1].split("/")[0])
            if not self.marks or "(100 %" in line:
                self.marks.append((t, cpu_ticks(self.launch)))

    def cpu_per_sim_second(self) -> dict:
        if len(self.marks) < 2:
            return {}
        (ta, a), (tb, b) = self.marks[0], self.marks[-1]
        return {k: (b.get(k, 0.0) - a.get(k, 0.0)) / (tb - ta) for k in b}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teams", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per size [2]")
    ap.add_argument("--agents-per-process", type=int, default=105, help="controllers per process [105: five teams]")
    ap.add_argument("--simulators", choices=("single", "per_team"), default="per_team")
    ap.add_argument("--teams-per-simulator", type=int, default=5,
                    help="teams per simulator process with --simulators per_team [5]")
    ap.add_argument("--topics", choices=("per_agent", "per_team"), nargs="+", default=["per_team", "per_agent"],
                    help="processes.topics, each run side by side [per_team per_agent]")
    a = ap.parse_args(argv)
    from hybrid_team_control.runtime.scenario import load_scenario
    from hybrid_team_sim.launcher import Launch, node_environment
    table = {}
    for topics in a.topics:
        rows = table[topics] = []
        for teams in a.teams:
            d = Path(tempfile.mkdtemp(prefix="bench-scale-"))
            f = d / "s.yaml"
            f.write_text(yaml.safe_dump(scenario(teams, a.duration, a.agents_per_process, a.simulators, topics,
                                                 a.teams_per_simulator), sort_keys=False))
            sc = load_scenario(f)
            win = RunWindow()
            L = win.launch = Launch(sc, str(f), None, env=node_environment(True, random.randint(1, 100)), log=win.log)
            cpu0, t0 = children_usage(), time.perf_counter()
            mem, stop = {}, threading.Event()
            th = threading.Thread(target=rss_sampler, args=(L, mem, stop), daemon=True)
            th.start()
            res = L.run(ready_timeout=600)
            stop.set()
            th.join()
            wall, cpu = time.perf_counter() - t0, children_usage() - cpu0
            s = res["summary"] or {}
            rows.append((len(sc.agents), len(L.procs), s.get("real_time_factor", float("nan")),
                         s.get("wall_s", float("nan")), wall, cpu, mem.get("rss_mib", float("nan")),
                         sum((s.get("misses") or {}).values()), win.cpu_per_sim_second()))
            ph = s.get("step_phase_us") or {}
            print(f"topics {topics}, {len(sc.agents):4d} agents: RTF {rows[-1][2]:.3f}; (slowest) simulator step, "
                  "mean us: " + ", ".join(f"{k.replace('_', ' ')} {v:.0f}" for k, v in ph.items()), flush=True)
    print(f"\n{a.agents_per_process} controllers per process, simulators {a.simulators}"
          + (f", {a.teams_per_simulator} team(s) per simulator" if a.simulators == "per_team" else ""))
    for topics, rows in table.items():
        print(f"\nprocesses.topics: {topics}")
        print("agents  processes  RTF(lock-step, 50 Hz)  sim wall [s]  launch wall [s]  CPU [s]  peak RSS [MiB]  misses"
              "  stepping CPU per simulated s: simulators / controllers / reference [s]")
        for r in rows:
            c = r[8]
            print(f"{r[0]:6d}  {r[1]:9d}  {r[2]:21.3f}  {r[3]:12.1f}  {r[4]:15.1f}  {r[5]:7.1f}  {r[6]:14.0f}  {r[7]:6d}"
                  f"  {c.get('simulators', float('nan')):.2f} / {c.get('controllers', float('nan')):.2f}"
                  f" / {c.get('leader_reference', float('nan')):.2f}")
        if len(rows) > 1:
            base = rows[0]
            for r in rows[1:]:
                print(f"{r[0]} vs {base[0]} agents: x{r[0] / base[0]:.0f} agents -> RTF x{r[2] / base[2]:.2f}, "
                      f"RSS x{r[6] / base[6]:.1f}")
    if len(table) == 2:
        (ka, ra), (kb, rb) = table.items()
        for x, y in zip(ra, rb):
            print(f"{x[0]} agents: RTF {ka} / {kb} = {x[2] / y[2]:.2f}")
    print("target: 210 agents at >= 1x real time (50 Hz control)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
