"""`hybrid-team launch SCENARIO.yaml --record OUT.mcap`: the scenario's node set as separate OS
processes over DDS, without ROS 2 — the same set the ROS 2 launch file builds from the same YAML.

Order: the plant simulator (waits for a go), recorder, leader_reference and the agent controllers
(`processes.agents_per_process` per process); every node prints READY once its endpoints are
matched; only then the simulator gets 'start' (no start-up race). A node that dies is reported
(the simulator stops waiting for its agents once their liveliness lapses, N39) and, under
`processes.respawn`, a controller or leader_reference is restarted; at the end, or on SIGINT,
SIGTERM or SIGHUP to the launcher, every process is stopped with SIGINT (the recorder closes its
MCAP), then SIGKILL after a grace period.
"""
from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .node_set import RESPAWNABLE, node_set
from hybrid_team_control.runtime.run_identity import check_run_id, new_run_id
from hybrid_team_control.runtime.scenario import Scenario, ScenarioError, load_scenario

PY = sys.executable
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@dataclass
class Proc:
    name: str
    argv: list
    executable: str = ""
    popen: subprocess.Popen | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    lines: list = field(default_factory=list)
    reported: bool = False
    expected_exit: bool = False
    counted: bool = False          # this incarnation printed its PUBLISHED line
    restarts: int = 0
    restart_at: float | None = None


def node_commands(sc: Scenario, scenario_file: str, record: str | None, gain_kind: str | None = None,
                  run_id: int = 0) -> list:
    """(name, argv, executable) of every process of the node set (node_set.py: the launch
    file's set too; the same parameters, as `--ros-args -p`)."""
    return [(n.name, [PY, "-m", n.module, *n.arguments, *n.ros_arguments()], n.executable)
            for n in node_set(sc, scenario_file, record, gain_kind, run_id=run_id)]


DISCOVERY_VARIABLES = ("ROS_LOCALHOST_ONLY", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "CYCLONEDDS_URI")


def node_environment(localhost: bool | None = None, domain_id: int | None = None,
                     backend: str | None = None) -> dict:
    """The node processes' environment. Discovery: `localhost` True -> ROS_AUTOMATIC_DISCOVERY_RANGE
    =LOCALHOST, False -> SUBNET; None -> what the user's ROS_* / CYCLONEDDS_URI variables say, and
    LOCALHOST when they say nothing (a simulation on one host; both backends honour it the way
    their rmw does, N31). `backend`: rclpy or dds for every node ($HYBRID_TEAM_BACKEND, else auto)."""
    env = dict(os.environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if localhost is not None:
        env.pop("ROS_LOCALHOST_ONLY", None)          # deprecated in Jazzy; the range replaces it
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST" if localhost else "SUBNET"
    elif not any(v in env for v in DISCOVERY_VARIABLES):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if env.get("ROS_LOCALHOST_ONLY", "").strip() != "1" and \
            env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip().upper() == "OFF":
        raise ScenarioError("ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: the node set's processes could not discover "
                            "each other (OFF keeps discovery inside one process); use LOCALHOST or SUBNET")
    if backend is not None:
        from hybrid_team_control.transport.node import BACKENDS, ENV_BACKEND
        if backend not in BACKENDS:
            raise ScenarioError(f"backend {backend!r}: expected one of {', '.join(BACKENDS)}")
        env[ENV_BACKEND] = backend
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Launch:
    def __init__(self, sc: Scenario, scenario_file: str, record: str | None = None, gain_kind: str | None = None,
                 env: dict | None = None, log=print, echo_prefixes=("plant_simulator",), node_backends=None,
                 run_id: int | None = None):
        """`node_backends`: executable -> backend for a mixed node set (e.g. {"plant_simulator":
        "dds"}); the others use env's $HYBRID_TEAM_BACKEND. `run_id`: the run's identity given to
        every node (N40); None draws a fresh one."""
        self.sc, self.file, self.record = sc, scenario_file, record
        self.run_id = new_run_id() if run_id is None else check_run_id(run_id)
        self.procs = [Proc(n, a, x) for n, a, x in node_commands(sc, scenario_file, record, gain_kind,
                                                                   self.run_id)]
        self.env = env or node_environment()
        self.node_backends = dict(node_backends or {})
        self.log = log
        self.echo_prefixes = echo_prefixes
        self.summaries = {}            # simulator process -> its SUMMARY
        self.published = {}            # process -> {topic: samples written} (its PUBLISHED line)
        self.recorded = None           # the recorder's {topic: samples received} (RECORDED line)
        self.died = []
        self.respawn = sc.respawn                  # processes.respawn (N39)
        self.started = False           # the simulators got 'start'
        self.restarted = []            # (process, restart number, s it started after its backoff was due)
        self.silent_runs = []          # incarnations that died without their PUBLISHED line
        self.stop_requested = threading.Event()    # `request_stop()`: end the run as a signal would

    @property
    def summary(self):
        """The run summary: the single simulator's, or with per-team simulators the slowest one's
        (lowest real-time factor), misses and drops summed over all, `per_simulator` all of them."""
        if not self.summaries:
            return None
        if len(self.summaries) == 1:
            return next(iter(self.summaries.values()))
        worst = dict(min(self.summaries.values(), key=lambda s: s.get("real_time_factor", 0.0)))
        for key in ("misses", "dropped_commands", "link_drops", "failed", "lost_controllers"):
            merged = {}
            for s in self.summaries.values():
                merged.update(s.get(key) or {})
            worst[key] = merged
        worst["lost_at_end"] = sorted({a for s in self.summaries.values() for a in s.get("lost_at_end") or ()})
        for key in ("foreign_commands", "foreign_run_messages"):
            worst[key] = sum(s.get(key, 0) for s in self.summaries.values())
        worst["completed"] = all(s.get("completed") for s in self.summaries.values())
        worst["foreign_clock_publishers"] = max(s.get("foreign_clock_publishers", 0) for s in self.summaries.values())
        worst["per_simulator"] = dict(self.summaries)
        return worst

    def _reader(self, p: Proc, stream, is_err: bool):
        for line in iter(stream.readline, ""):
            line = line.rstrip("\n")
            p.lines.append(line)
            if len(p.lines) > 400:
                del p.lines[:200]
            if line.startswith("READY"):
                p.ready.set()
            elif line.startswith("SUMMARY "):
                try:
                    self.summaries[p.name] = json.loads(line[8:])
                except ValueError:
                    pass
            elif line.startswith(("PUBLISHED ", "RECORDED ")):
                key, _, text = line.partition(" ")
                try:
                    counts = json.loads(text)
                except ValueError:
                    continue
                if key == "RECORDED":
                    self.recorded = counts
                elif isinstance(counts, dict):      # summed over a respawned node's incarnations
                    acc = self.published.setdefault(p.name, {})
                    for topic, n in counts.items():
                        acc[topic] = acc.get(topic, 0) + n
                    p.counted = True
            elif any(p.name.startswith(x) for x in self.echo_prefixes) or is_err and "Traceback" in line:
                self.log(f"[{p.name}] {line}")
        stream.close()

    def _start(self, p: Proc):
        env = self.env
        if p.executable in self.node_backends:
            env = dict(env, HYBRID_TEAM_BACKEND=self.node_backends[p.executable])
        p.popen = subprocess.Popen(p.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, env=env, start_new_session=True)
        for stream, err in ((p.popen.stdout, False), (p.popen.stderr, True)):
            threading.Thread(target=self._reader, args=(p, stream, err), daemon=True).start()

    def _check_deaths(self):
        for p in self.procs:
            if p.popen and p.popen.poll() is not None and not p.reported and not p.expected_exit:
                if p.name.startswith("plant_simulator") and p.popen.returncode == 0:
                    p.expected_exit = True       # a simulator that finished its run
                    continue
                p.reported = True
                self.died.append((p.name, p.popen.returncode))
                if not p.counted:
                    self.silent_runs.append(p.name if not p.restarts else f"{p.name} (restart {p.restarts})")
                tail = "\n    ".join(p.lines[-8:])
                self.log(f"launch: node {p.name} died (exit {p.popen.returncode})" + (f":\n    {tail}" if tail else ""))
                rs = self.respawn
                if self.started and rs.enabled and p.executable in RESPAWNABLE:
                    if p.restarts < rs.max_restarts:
                        delay = rs.backoff * 2 ** p.restarts
                        p.restart_at = time.monotonic() + delay
                        self.log(f"launch: restarting {p.name} in {delay:.1f} s "
                                 f"(restart {p.restarts + 1} of at most {rs.max_restarts})")
                    else:
                        self.log(f"launch: {p.name} not restarted: it died {p.restarts + 1} times "
                                 f"(processes.respawn.max_restarts {rs.max_restarts})")

    def _respawn_due(self):
        """Start again the dead processes whose backoff has passed (same command line)."""
        now = time.monotonic()
        for p in self.procs:
            if p.restart_at is not None and now >= p.restart_at:
                waited = now - p.restart_at
                p.restart_at, p.reported, p.counted = None, False, False
                p.restarts += 1
                p.ready.clear()
                self._start(p)
                self.restarted.append((p.name, p.restarts, round(waited, 3)))
                self.log(f"launch: restarted {p.name} (restart {p.restarts})")

    def stop(self, grace: float = 5.0):
        """SIGINT to every node, the recorder last: the publishers first flush what they still
        have and wait for its acknowledgement, then the recorder drains and closes its file.
        A node still running `grace` s after its SIGINT is killed (and that is logged)."""
        alive = [p for p in self.procs if p.popen and p.popen.poll() is None]
        recorders = [p for p in alive if p.name == "recorder"]
        for group in ([p for p in alive if p not in recorders], recorders):
            for p in group:
                p.expected_exit = True
                try:
                    os.killpg(p.popen.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
            t_end = time.monotonic() + grace
            for p in group:
                try:
                    p.popen.wait(max(0.1, t_end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.log(f"launch: {p.name} did not stop on SIGINT; killing")
                    os.killpg(p.popen.pid, signal.SIGKILL)
                    p.popen.wait()
        time.sleep(0.05)                  # the output readers take the processes' last lines

    def recording_check(self) -> dict | None:
        """Samples published by the node set vs received by the recorder, per recorded topic
        (None without a recorder). `missing`: topic -> samples published but not received;
        `unverified`: nodes that exited without reporting their counts (killed, crashed), whose
        topics cannot be checked; `complete`: nothing missing and nothing unverified."""
        if not any(p.name == "recorder" for p in self.procs):
            return None
        silent = [p.name for p in self.procs if p.name != "recorder" and p.name not in self.published]
        silent += [n for n in self.silent_runs if n not in silent]
        if self.recorded is None:
            return {"complete": False, "missing": {}, "unverified": silent,
                    "error": "the recorder reported no counts (killed or failed)"}
        published = {}
        for counts in self.published.values():
            for topic, n in counts.items():
                published[topic] = published.get(topic, 0) + int(n)
        missing = {t: published[t] - n for t, n in sorted(self.recorded.items())
                   if t in published and published[t] > n}
        return {"complete": not missing and not silent, "missing": missing, "unverified": silent}

    def unrecovered(self) -> list:
        """Processes that died during the run and were not running again at its end."""
        return [p.name for p in self.procs if p.reported]      # its last incarnation died

    def request_stop(self) -> None:
        """Stop a running `run()` from another thread, as SIGINT to the launcher would."""
        self.stop_requested.set()

    def _start_all(self, ready_timeout: float, stopping, interrupted: dict) -> None:
        """Start every process and wait for every READY; a death, a stop or `ready_timeout` s
        without all of them is a RuntimeError naming why."""
        t0 = time.monotonic()
        for p in self.procs:
            self._start(p)
        self.log(f"launch: {len(self.procs)} processes started (run id {self.run_id}); waiting for every node's "
                 f"endpoints to match ...")
        while not all(p.ready.is_set() for p in self.procs):
            self._check_deaths()
            if self.died or stopping():
                raise RuntimeError("a node died before the start" if self.died
                                   else f"stopped by {interrupted['signal']} before the start")
            if time.monotonic() - t0 > ready_timeout:
                late = [p.name for p in self.procs if not p.ready.is_set()]
                raise RuntimeError(f"nodes not matched after {ready_timeout:.0f} s: {', '.join(late)}")
            time.sleep(0.05)
        self.log(f"launch: all {len(self.procs)} nodes matched after {time.monotonic() - t0:.1f} s; "
                 f"starting the simulation")

    def _supervise(self, sims: list, stopping, interrupted: dict) -> None:
        """Until every simulator has exited (or a stop): report deaths, restart what is due (N39)."""
        while any(p.popen.poll() is None for p in sims):
            if stopping():
                self.log(f"launch: interrupted ({interrupted['signal']}); stopping all nodes")
                break
            self._check_deaths()
            self._respawn_due()
            time.sleep(0.05)
        for p in self.procs:
            p.restart_at = None                  # the run is over: no more restarts
        for p in sims:
            p.expected_exit = p.popen.poll() is not None and p.popen.returncode == 0
        self._check_deaths()
        time.sleep(0.3)                      # recorder: let the last samples arrive

    def _report_end(self, rec: dict | None) -> None:
        """Warn about another run's messages, another node set's /clock and an incomplete recording."""
        foreign = (self.summary or {}).get("foreign_clock_publishers")
        other_runs = (self.summary or {}).get("foreign_run_messages")
        if other_runs:
            self.log(f"launch: WARNING: the simulator(s) dropped {other_runs} command(s) of another run "
                     f"(run id other than {self.run_id}) on this ROS domain (N40)")
        if foreign:
            self.log(f"launch: WARNING: {foreign} /clock publisher(s) of another node set appeared on this "
                     f"ROS domain during the run; its messages may have mixed with this run's (N35)")
        if rec is None:
            return
        if rec["missing"]:
            lost = ", ".join(f"{t} {n}" for t, n in rec["missing"].items())
            self.log(f"launch: WARNING: the recording lacks samples the nodes published: {lost}")
        elif rec.get("error"):
            self.log(f"launch: WARNING: recording not verified: {rec['error']}")
        elif rec["unverified"]:
            self.log(f"launch: recording: nothing missing from the nodes that reported; not verified for "
                     f"{', '.join(rec['unverified'])} (exited without reporting)")
        else:
            self.log(f"launch: recording complete: {sum(self.recorded.values())} samples on {len(self.recorded)} "
                     f"topics, every one the nodes published")

    def run(self, ready_timeout: float = 120.0) -> dict:
        sims = [p for p in self.procs if p.name.startswith("plant_simulator")]
        interrupted = {"flag": False, "signal": None}

        def on_stop(signum, _frame):
            interrupted.update(flag=True, signal=signal.Signals(signum).name)

        def stopping() -> bool:
            if self.stop_requested.is_set() and not interrupted["flag"]:
                interrupted.update(flag=True, signal="request_stop")
            return interrupted["flag"]
        self.started = False
        main_thread = threading.current_thread() is threading.main_thread()
        # SIGINT (Ctrl-C), SIGTERM (timeout, systemd, docker stop, CI runners) and SIGHUP (a closed
        # terminal) all stop the node set the same way: every node gets SIGINT, the recorder
        # closes its file (handlers need the main thread)
        prev = ({sig: signal.signal(sig, on_stop) for sig in STOP_SIGNALS}
                if main_thread else None)
        try:
            self._start_all(ready_timeout, stopping, interrupted)
            for p in sims:
                p.popen.stdin.write("start\n")
                p.popen.stdin.flush()
            self.started = True
            self._supervise(sims, stopping, interrupted)
        finally:
            self.stop()
            if main_thread:
                for sig, handler in prev.items():
                    signal.signal(sig, handler)
        rec = self.recording_check()
        self._report_end(rec)
        return {"summary": self.summary, "run_id": self.run_id, "died": self.died, "restarted": self.restarted,
                "unrecovered": self.unrecovered(), "interrupted": interrupted["flag"],
                "signal": interrupted["signal"], "recording": rec,
                "exit_codes": {p.name: p.popen.returncode for p in self.procs if p.popen},
                "output_tails": {p.name: list(p.lines[-30:]) for p in self.procs}}


def launch(scenario_file, record=None, gain_kind=None, duration=None, out_dir=None, domain_id=None,
           localhost=None, log=print, backend=None, node_backends=None, visualize: bool = False) -> dict:
    """Validate, write the effective scenario, run the node set; returns the launch result.
    `visualize`: the visualizer node in the set (visualization.enabled), whatever the file says."""
    sc = load_scenario(scenario_file)
    if gain_kind or duration or visualize:
        sc = sc.with_overrides(gain_kind=gain_kind, duration=duration, visualize=visualize or None)
        from hybrid_team_control.runtime.scenario import check_gains
        check_gains(sc)
    if out_dir is None and record is None:
        import tempfile
        out_dir = tempfile.mkdtemp(prefix="hybrid-team-launch-")
    out = Path(out_dir or Path(record).parent)
    out.mkdir(parents=True, exist_ok=True)
    eff = out / (Path(record).stem + ".scenario.yaml" if record else "scenario.effective.yaml")
    import yaml
    eff.write_text(yaml.safe_dump(dict(sc.raw), sort_keys=False))
    load_scenario(eff)                            # the file the nodes read is valid as written
    t0 = time.monotonic()
    from hybrid_team_control.control import follower_kernels, leader_kernels
    from hybrid_team_control.models import tractor_trailer_kernels
    from . import plant_kernels
    follower_kernels.warm_up()          # compile once into numba's cache, not in every node at once
    leader_kernels.warm_up()
    tractor_trailer_kernels.warm_up()   # the simulator's (the bipeds' RK4 step is in follower_kernels')
    plant_kernels.warm_up()
    if time.monotonic() - t0 > 2.0:
        log(f"launch: compiled the run-time kernels in {time.monotonic() - t0:.1f} s (cached from now on)")
    env = node_environment(localhost, domain_id, backend)
    from hybrid_team_control.transport.node import select_backend
    chosen = env.get("HYBRID_TEAM_BACKEND") or "auto"
    if chosen == "auto":
        chosen = select_backend("auto")
    elif chosen == "rclpy":
        select_backend("rclpy")                 # refused here, with the reason, if rclpy is missing
    log(f"launch: backend {chosen}, discovery "
        + ("ROS_LOCALHOST_ONLY=1" if env.get("ROS_LOCALHOST_ONLY") == "1"
           else f"{env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')}")
        + f", ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}")
    res = Launch(sc, str(eff), record, env=env, log=log, node_backends=node_backends).run()
    res["backend"] = chosen
    res["scenario_file"] = str(eff)
    res["record"] = record
    return res


def exit_codes(prog: str):
    """Decorator for a command's main: a refused scenario exits 2, a failed run 1, each with one
    line `<prog>: error: <reason>` on stderr (shared by `hybrid-team launch` and `demo`)."""
    def wrap(main):
        @functools.wraps(main)
        def run(*args, **kwargs) -> int:
            try:
                return main(*args, **kwargs)
            except ScenarioError as exc:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                return 2
            except RuntimeError as exc:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                return 1
        return run
    return wrap


@exit_codes("hybrid-team launch")
def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="hybrid-team launch", description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--record", help="MCAP file to record every topic to")
    ap.add_argument("--gains", choices=("hinf", "h2"), help="override the scenario's gains.kind")
    ap.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    ap.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the node set")
    ap.add_argument("--localhost", action=argparse.BooleanOptionalAction, default=None,
                    help="ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (--no-localhost: SUBNET); default: the ROS_* / "
                         "CYCLONEDDS_URI variables, LOCALHOST when none is set")
    ap.add_argument("--backend", choices=("rclpy", "dds"), default=None,
                    help="transport of every node: rclpy (ROS 2, the default where it imports) or dds "
                         "(native Cyclone DDS, faster; README 'Backends')")
    ap.add_argument("--visualize", action="store_true",
                    help="add the visualizer node: /tf, joint states, robot descriptions and /formation/markers "
                         "for Foxglove or RViz, recorded with the run (the scenario's visualization.rate)")
    a = ap.parse_args(argv)
    res = launch(a.scenario, a.record, a.gains, a.duration, domain_id=a.domain_id, localhost=a.localhost,
                 backend=a.backend, visualize=a.visualize)
    s = res["summary"] or {}
    print(f"launch: done: {s.get('steps', 0)} steps, real-time factor {s.get('real_time_factor', 0):.2f}, "
          f"misses {sum((s.get('misses') or {}).values())}, died {res['died'] or 'none'}"
          + (f", restarted {[(n, k) for n, k, _ in res['restarted']]}" if res["restarted"] else "")
          + (f"; recorded {res['record']}" if res["record"] else ""))
    for aid, v in sorted((s.get("lost_controllers") or {}).items()):
        print(f"launch: {aid}: controller lost {v['events']} time(s), {v['steps']} steps not under control")
    if res.get("signal"):
        print(f"hybrid-team launch: stopped by {res['signal']} at step {s.get('steps', 0)}; every node stopped"
              + (f", {res['record']} closed" if res["record"] else ""), file=sys.stderr)
        return 128 + int(getattr(signal, res["signal"]))
    return 0 if s.get("completed") and not res["unrecovered"] else 1
