"""recorder node (issue 4): subscribe to a run's topics and write them to MCAP (ROS 2 profile).

    recorder --output run.mcap --agents team1/leader team1/follower1 [--teams 1 2] [--topics /extra ...]
             [--scenario scenario.yaml] [--duration S] [--chunk-size BYTES] [--compression zstd]
    recorder --ros-args -p output:=run.mcap -p agents:="[team1/leader]" -p teams:="[1, 2]"

Topics: /clock, /formation/reference and, for every agent id, run_data.agent_topics (state,
injected, command, diagnostics), for every team index of --teams the per-team topics
(recording.recorder.team_topics: /team<i>/states, injected, commands, diagnostics), plus any
`--topics` (their types must be run topics, or given as `topic:pkg/msg/Type`).  The scenario
file's text is stored as MCAP metadata hybrid_team/scenario_yaml; without --agents/--teams/--topics
its run topics are recorded (processes.topics: per_agent -> its agents' topics, per_team -> its
teams' topics; `select_topics`), and its recording.chunk_size is used unless --chunk-size is given.  Stops cleanly on SIGINT/SIGTERM (or after --duration), writes the
summary and footer, prints per-topic counts.  Exit status 0, or 1 when writing failed.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path


def _parse_topic(spec: str):
    from ..recording.recorder import topic_type
    topic, sep, typ = spec.partition(":")
    if not sep:
        typ = topic_type(topic)
        if typ is None:
            raise ValueError(f"topic {topic}: unknown type; give it as {topic}:pkg/msg/Type")
    return topic, typ


def _as_list(value):
    if value is None:
        return None
    if isinstance(value, str):
        return [v for v in value.replace(",", " ").split() if v]
    return [str(v) for v in value]


def _print(text: str) -> None:
    print(text, flush=True)


class _StopFlag:
    """SIGINT/SIGTERM -> set (only installable from the main thread)."""

    def __init__(self, external=None):
        self.event = threading.Event()
        self.external = external
        self.signal = None
        self._old = {}

    def install(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.signal = signum
        self.event.set()

    def restore(self):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def is_set(self) -> bool:
        if self.event.is_set():
            return True
        ext = self.external
        return bool(ext is not None and (ext.is_set() if hasattr(ext, "is_set") else ext()))


def select_topics(agents=None, topics=None, teams=None, scenario=None, clock: bool = True,
                  reference: bool = True, visualized=None) -> list:
    """[(topic, type_name)] the recorder subscribes to: /clock and /formation/reference (unless
    switched off), the per-agent topics of `agents`, the per-team topics of `teams`, the extra
    `topics` specs ("topic" or "topic:pkg/msg/Type"). Without agents, teams and topics, the run
    topics of `scenario` (a loaded Scenario or None): its teams' per-team topics when its
    processes.topics is "per_team", else its agents' per-agent topics. The visualizer's topics of
    `visualized` (default `scenario`), when its visualization is enabled. Raises ValueError when
    nothing beyond /clock and /formation/reference would be recorded."""
    from ..recording.recorder import run_topics
    vis = visualized if visualized is not None else scenario
    vis_specs = vis.visualization_topics() if getattr(vis, "visualization", None) is not None else []
    if not agents and not teams and not topics and scenario is not None:
        if scenario.per_team_topics:
            teams = sorted({a.team for a in scenario.agents})
        else:
            agents = list(scenario.agent_ids)
    if not agents and not teams and not topics:
        raise ValueError("nothing to record beyond /clock and /formation/reference; "
                         "give --agents, --teams, --topics or --scenario")
    specs = run_topics(agents or (), clock=clock, reference=reference,
                       teams=[int(i) for i in teams or ()])
    seen = {s[0] for s in specs}
    for t in [_parse_topic(spec) for spec in topics or ()] + vis_specs:
        if t[0] not in seen:
            specs.append(t)
            seen.add(t[0])
    return specs


def run_recorder(output, topics=None, agents=None, scenario=None, scenario_yaml=None,
                 clock: bool = True, reference: bool = True, duration: float | None = None,
                 chunk_size: int | None = None, compression: str | None = "default",
                 flush_interval: float | None = None, backend: str = "auto", node=None,
                 stop=None, log=None, args=None, teams=None, run_id: int = 0) -> dict:
    """Record until `stop` (callable / Event), SIGINT/SIGTERM (main thread only) or `duration`
    seconds. `topics`: extra "topic" or "topic:pkg/msg/Type" specs; `agents`: agent ids whose
    run topics are recorded; `teams`: team indices whose per-team topics are recorded;
    `scenario`: YAML file (or `scenario_yaml` text) stored as metadata, and what is recorded
    when none of agents / teams / topics is given (`select_topics`); `run_id` (N40) is stored with it
    (metadata hybrid_team/run_id), so that a reader can tell this run's messages from another's.
    Returns the Recorder summary (+ "ok", "error", "signal")."""
    from hybrid_team_control.transport import create_node

    log = log or _print
    from ..recording.recorder import Recorder

    explicit = bool(agents or teams or topics)
    sc = _recorded_scenario(scenario, explicit, log)
    if sc is not None and chunk_size is None:
        chunk_size = sc.config.recording.chunk_size
    specs = select_topics(agents, topics, teams, None if explicit else sc, clock=clock,
                          reference=reference, visualized=sc)
    if scenario is not None and scenario_yaml is None:
        scenario_yaml = Path(scenario).read_text()
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = _open_writer(out, chunk_size, compression, flush_interval)
    own_node = node is None
    flag = _StopFlag(stop).install()
    rec = None
    error = None
    try:
        _store_run_metadata(writer, scenario, scenario_yaml, run_id)
        rec = Recorder(writer, specs)
        if own_node:
            node = create_node("recorder", backend=backend, args=args if args is not None else [])
        subs = _subscribe(node, specs, rec)
        log(f"[recorder] recording {len(specs)} topics to {out}")
        _record_until_stopped(node, subs, rec, flag, duration)
        _drain(node)
    except KeyboardInterrupt:          # rclpy's SIGINT: a normal stop, the file is closed below
        pass
    except Exception as exc:          # noqa: BLE001 - reported, file closed, non-zero exit
        error = exc
    finally:
        flag.restore()
        summary = None
        try:
            summary = rec.close() if rec is not None else (writer.close() or {})
        except Exception as exc:      # noqa: BLE001
            error = error or exc
        if own_node and node is not None:
            node.destroy()
    summary = dict(summary or {"path": str(out)})
    summary["ok"] = error is None
    summary["error"] = None if error is None else f"{type(error).__name__}: {error}"
    summary["signal"] = flag.signal
    _print_summary(summary, log)
    if "received" in summary:          # for the launcher's loss check (against PUBLISHED lines)
        print("RECORDED " + json.dumps(summary["received"], sort_keys=True), flush=True)
    return summary


def _recorded_scenario(scenario, explicit: bool, log):
    """The scenario file loaded (gains not checked), or None; a bad file is an error only when it
    decides what is recorded (no agents, teams or topics given), else a warning."""
    if scenario is None:
        return None
    try:
        from hybrid_team_control.runtime.scenario import load_scenario
        return load_scenario(scenario, check_gain_files=False)
    except ImportError:
        return None
    except ValueError as exc:
        if not explicit:
            raise
        log(f"[recorder] warning: {exc}")            # topics given: record anyway
        return None


def _open_writer(out: Path, chunk_size, compression, flush_interval):
    from ..recording.mcap_writer import (DEFAULT_CHUNK_SIZE, DEFAULT_COMPRESSION, DEFAULT_FLUSH_INTERVAL_S,
                                         BagWriter)
    return BagWriter(out, chunk_size=chunk_size or DEFAULT_CHUNK_SIZE,
                     compression=DEFAULT_COMPRESSION if compression == "default" else compression,
                     flush_interval_s=DEFAULT_FLUSH_INTERVAL_S if flush_interval is None else flush_interval)


def _store_run_metadata(writer, scenario, scenario_yaml, run_id: int) -> None:
    """The scenario text and path, and the run id (N40), as the recording's metadata."""
    from ..recording.mcap_writer import SCENARIO_METADATA
    extra = {"scenario_path": str(scenario)} if scenario else {}
    if run_id:
        extra["run_id"] = str(run_id)
    if scenario_yaml is not None:
        writer.add_scenario(scenario_yaml, **extra)
    elif run_id:
        writer.add_metadata(SCENARIO_METADATA, extra)


def _subscribe(node, specs, rec) -> list:
    """One raw subscription per topic: deep reader queues (nothing lost while the writer compresses
    a chunk); transient local only where the publisher offers it (else the QoS would not match):
    the formation reference and the robot descriptions."""
    from hybrid_team_control.runtime.agent_topics import is_latched_topic
    from hybrid_team_control.transport import qos
    subs = []
    for topic, typ in specs:
        latched = topic == "/formation/reference" or is_latched_topic(topic)
        q = qos.QosProfile(durability="transient_local" if latched else "volatile", depth=1000)
        subs.append(node.create_subscription(typ, topic, rec.callback(topic), q, raw=True))
    return subs


def _record_until_stopped(node, subs, rec, flag, duration) -> None:
    """Spin until the stop flag, the node's shutdown or `duration` s; prints READY once every topic
    has a publisher (the launcher starts the run then)."""
    ready = False
    end = None if duration is None else time.monotonic() + float(duration)
    while not flag.is_set() and node.ok():
        if end is not None and time.monotonic() >= end:
            break
        node.spin_once(0.05)
        rec.tick()
        if not ready and all(sub.matched_count() >= 1 for sub in subs):
            ready = True
            print("READY recorder", flush=True)


DRAIN_QUIET_S, DRAIN_MAX_S = 0.2, 5.0


def _drain(node) -> int:
    """After the stop: take what is already queued in the readers (the last steps' messages of a
    run that just ended) until nothing has arrived for DRAIN_QUIET_S, at most DRAIN_MAX_S, so that
    a stop does not drop them. The recorder's SIGINT/SIGTERM handler is its own (`_StopFlag`), so an
    rclpy context is still up here. Returns the callbacks run."""
    ran, end = 0, time.monotonic() + DRAIN_MAX_S
    while time.monotonic() < end:
        n = node.spin_once(DRAIN_QUIET_S)
        if not n:
            break
        ran += n
    return ran


def _print_summary(s: dict, log):
    if "written" in s:
        log(f"[recorder] {s['path']}: received {s['total_received']}, written "
            f"{s['total_written']}, not recorded {s['total_failed']}")
        for topic in s["written"]:
            log(f"  {topic:40s} received {s['received'][topic]:7d}  written "
                f"{s['written'][topic]:7d}  failed {s['failed'][topic]:5d}")
    if s.get("error"):
        log(f"[recorder] ERROR: {s['error']}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="recorder", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output", "-o", help="MCAP file to write (parameter `output`)")
    p.add_argument("--agents", nargs="*", help="agent ids, e.g. team1/leader team1/follower1")
    p.add_argument("--teams", nargs="*", type=int,
                   help="team indices whose per-team topics are recorded, e.g. 1 2 (processes.topics: per_team)")
    p.add_argument("--topics", nargs="*", help="extra topics (topic or topic:pkg/msg/Type)")
    p.add_argument("--scenario", help="scenario YAML stored as metadata hybrid_team/scenario_yaml")
    p.add_argument("--no-clock", action="store_true", help="do not record /clock")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--chunk-size", type=int, help="chunk size in bytes (default 256 KiB)")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], help="chunk compression")
    p.add_argument("--flush-interval", type=float, help="write a chunk at least every S seconds")
    p.add_argument("--backend", default="auto", choices=["auto", "rclpy", "dds"])
    return p


def main(argv=None) -> int:
    from hybrid_team_control.transport.node import split_ros_args
    own, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    ns = build_parser().parse_args(own)
    from ..node_set import PARAMETERS
    from hybrid_team_control.runtime.run_identity import check_run_id
    from hybrid_team_control.transport import create_node
    from hybrid_team_control.transport.node import shutdown
    try:
        node = create_node("recorder", backend=ns.backend, parameters=PARAMETERS["recorder"],
                           args=["recorder", *ros_args])
    except Exception as exc:          # noqa: BLE001
        print(f"recorder: cannot create the node: {exc}", file=sys.stderr)
        return 1
    try:
        output = ns.output or node.param("output")
        agents = ns.agents if ns.agents is not None else _as_list(node.param("agents"))
        teams = ns.teams if ns.teams is not None else _as_list(node.param("teams"))
        topics = ns.topics if ns.topics is not None else _as_list(node.param("topics"))
        scenario = ns.scenario or node.param("scenario") or None
        if not output:
            print("recorder: no output file (--output or -p output:=FILE)", file=sys.stderr)
            return 2
        compression = "default" if ns.compression is None else (
            None if ns.compression == "none" else ns.compression)
        try:
            summary = run_recorder(output, topics=topics, agents=agents, teams=teams, scenario=scenario,
                                   clock=not ns.no_clock, duration=ns.duration,
                                   chunk_size=ns.chunk_size, compression=compression,
                                   flush_interval=ns.flush_interval, node=node,
                                   run_id=check_run_id(node.param("run_id")))
        except (ValueError, OSError) as exc:
            print(f"recorder: {exc}", file=sys.stderr)
            return 2
    finally:
        node.destroy()
        shutdown()
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
