"""replay node (issue 5): republish a recorded MCAP on its topics at recorded timing.

    replay BAG.mcap [--rate R] [--start S] [--end E] [--topics T ...] [--loop] [--clock [HZ]]
                    [--wait-matched SEC [--min-subscribers N]] [--delay SEC]

Like `ros2 bag play`: `--start`/`--end` are seconds after the bag start; `--clock` publishes
/clock (recorded log time, default 40 Hz) and then leaves the recorded /clock topic out;
publishers use the QoS stored in the file (transient-local for /formation/reference and the robot
descriptions; with `--start`, such a topic's last message before the start is played first).
`--wait-matched` waits up to SEC for every publisher to have a subscriber before starting.
Stops on SIGINT/SIGTERM.  Exit status 0; 1 when the file cannot be read or nothing is selected.
"""
from __future__ import annotations

import argparse
import itertools
import sys

from .recorder import _StopFlag


def _print(text: str) -> None:
    print(text, flush=True)


def build_schedule(bag, rate: float = 1.0, start: float | None = None, end: float | None = None,
                   topics=None, loop: bool = False, clock: bool = False):
    """(ReplaySchedule, BagInfo) for a file: reads only the selected window and topics."""
    from ..recording.bag import bag_info, iter_messages
    from ..recording.replay import CLOCK_TOPIC, ReplaySchedule, qos_from_yaml
    info = bag_info(bag)
    if topics is not None:
        unknown = sorted(set(topics) - set(info.topics))
        if unknown:
            raise ValueError(f"{bag}: no such topic(s) {unknown}; recorded: {sorted(info.topics)}")
    t0 = info.start_ns or 0
    lo = None if start is None else t0 + round(start * 1e9)
    hi = None if end is None else t0 + round(end * 1e9)
    msgs = iter_messages(bag, topics=topics, start=lo, end=hi)
    latched = [t for t, i in info.topics.items() if (topics is None or t in topics)
               and qos_from_yaml(i.offered_qos_profiles, t).durability == "transient_local"]
    if lo is not None and latched:                 # their last message before the window
        last = {}
        for m in iter_messages(bag, topics=latched, end=lo - 1):
            last[m[0]] = m
        msgs = itertools.chain(sorted(last.values(), key=lambda m: m[2]), msgs)
    sched = ReplaySchedule(msgs, rate=rate, start=start, end=end, topics=topics, loop=loop,
                           bag_start_ns=t0, exclude_topics=(CLOCK_TOPIC,) if clock else (),
                           latched=latched)
    return sched, info


def run_replay(bag, rate: float = 1.0, start: float | None = None, end: float | None = None,
               topics=None, loop: bool = False, clock: bool = False, clock_hz: float = 40.0,
               wait_matched: float = 0.0, delay: float = 0.0, max_loops: int | None = None,
               min_subscribers: int = 1,
               backend: str = "auto", node=None, stop=None, log=None, args=None):
    """Replay `bag`; returns recording.replay.ReplayStats. Raises ValueError / bag.BagError for
    bad input (before anything is published)."""
    from hybrid_team_control.transport import create_node

    from ..recording.replay import Replayer
    log = log or _print
    sched, info = build_schedule(bag, rate, start, end, topics, loop, clock)
    if not len(sched):
        raise ValueError(f"{bag}: no messages selected (topics={topics}, start={start}, end={end})")
    own_node = node is None
    if own_node:
        node = create_node("replay", backend=backend, args=args if args is not None else [])
    flag = _StopFlag(stop).install()
    try:
        rp = Replayer(node, sched, recorded_qos={t: i.offered_qos_profiles for t, i in info.topics.items()},
                      clock_hz=clock_hz if clock else None, wait_matched_s=wait_matched,
                      delay_s=delay, min_subscribers=min_subscribers)
        trunc = " (truncated file: up to its last complete chunk)" if info.truncated else ""
        log(f"[replay] {bag}{trunc}: {len(sched)} messages on {len(rp.publishers)} topics, "
            f"{sched.duration_s:.3f} s per pass at rate {rate:g}{', looping' if loop else ''}"
            f"{', publishing /clock' if clock else ''}")
        stats = rp.run(stop=flag, max_loops=max_loops)
    finally:
        flag.restore()
        if own_node:
            node.destroy()
    if not stats.matched:
        log(f"[replay] warning: not every publisher had {min_subscribers} subscriber(s) after "
            f"{wait_matched} s; started anyway")
    log(f"[replay] published {stats.total} messages ({stats.loops} pass(es)), "
        f"{stats.clock_published} /clock, worst lateness {stats.max_late_s * 1e3:.1f} ms"
        f"{', stopped' if stats.stopped else ''}")
    return stats


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="replay", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="recorded MCAP file")
    p.add_argument("--rate", "-r", type=float, default=1.0, help="playback rate factor")
    p.add_argument("--start", type=float, help="start this many seconds after the bag start")
    p.add_argument("--end", type=float, help="stop at this many seconds after the bag start")
    p.add_argument("--topics", nargs="+", help="replay only these topics")
    p.add_argument("--loop", "-l", action="store_true", help="play again from the start")
    p.add_argument("--max-loops", type=int, help="with --loop: stop after this many passes")
    p.add_argument("--clock", nargs="?", type=float, const=40.0, default=None, metavar="HZ",
                   help="publish /clock from the recorded time (default 40 Hz)")
    p.add_argument("--wait-matched", type=float, default=0.0, metavar="SEC",
                   help="wait up to SEC for every publisher to be matched before starting")
    p.add_argument("--min-subscribers", type=int, default=1, metavar="N",
                   help="with --wait-matched: subscribers every publisher must have (default 1)")
    p.add_argument("--delay", type=float, default=0.0, metavar="SEC",
                   help="sleep SEC before starting (after --wait-matched)")
    p.add_argument("--backend", default="auto", choices=["auto", "rclpy", "dds"])
    return p


def main(argv=None) -> int:
    from hybrid_team_control.transport.node import split_ros_args
    own, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    ns = build_parser().parse_args(own)
    from ..recording.bag import BagError
    try:
        run_replay(ns.bag, rate=ns.rate, start=ns.start, end=ns.end, topics=ns.topics,
                   loop=ns.loop, clock=ns.clock is not None, clock_hz=ns.clock or 40.0,
                   wait_matched=ns.wait_matched, delay=ns.delay, max_loops=ns.max_loops,
                   min_subscribers=ns.min_subscribers,
                   backend=ns.backend, args=ros_args)
    except (BagError, ValueError, OSError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
