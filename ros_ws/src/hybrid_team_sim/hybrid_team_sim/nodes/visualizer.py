"""`ros2 run hybrid_team_sim visualizer` — standard ROS 2 topics from the agents' states, so that
Foxglove or RViz draws a run: /tf, /<agent>/joint_states, /<agent>/robot_description (transient
local), /formation/markers, at `rate` Hz of simulated time (default: the scenario's
visualization.rate). Thin shell around visualization.Visualizer; subscribes to the states like a
controller does (per agent or per team topics), so the simulator's hot path does not pay for it.

    visualizer --scenario S.yaml [--rate HZ]      (or -p scenario:=S.yaml -p rate:=HZ)

READY once every state topic has a publisher and every output topic `readers` subscribers (a
launched recorder); on SIGINT/SIGTERM it takes what is still queued, emits the last tick, prints
PUBLISHED (the launcher's recording check) and a line with its tick and drop counts and the
CPU time it used after READY.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from hybrid_team_control.runtime.agent_topics import Inbox, is_latched_topic
from hybrid_team_control.runtime.run_identity import RunIdentity, check_run_id
from hybrid_team_control.runtime.scenario import ScenarioError, node_scenario
from hybrid_team_control.transport import qos
from hybrid_team_control.transport.node import node_for_main, report_published, shutdown, split_ros_args

from ..node_set import PARAMETERS
from ..visualization import Visualizer
from .recorder import _drain, _StopFlag

DESCRIPTION_QOS = qos.QosProfile(durability="transient_local", depth=1)   # as robot_state_publisher
STATE_READER_QOS = qos.QosProfile(depth=qos.STREAM_DEPTH)                # no state lost while a tick is built


def _publisher_options(node) -> dict:
    """rclpy: the publishers without rclpy's default QoS-event handlers (an incompatible-QoS
    warning): each is a waitable the executor adds to every wait set, and this node has 2 + 2N
    publishers; without them it used 3.2 instead of 5.2 CPU s per 10 s of the paper run (measured
    2026-12-22). The DDS backend has none."""
    if getattr(node, "backend", "") != "rclpy":
        return {}
    from rclpy.event_handler import PublisherEventCallbacks
    return {"event_callbacks": PublisherEventCallbacks(use_default_callbacks=False)}


def _publishers(node, viz: Visualizer) -> dict:
    extra = _publisher_options(node)
    return {topic: node.create_publisher(typ, topic, DESCRIPTION_QOS if is_latched_topic(topic) else qos.STREAM,
                                         **extra)
            for topic, typ in viz.topics()}


def _run(node, sc, viz: Visualizer, readers: int, run_id: int) -> dict:
    """Publish the descriptions, then the ticks of every state until a stop; returns the stats."""
    pubs = _publishers(node, viz)

    def publish(items) -> None:
        for topic, msg in items:
            pubs[topic].publish(msg)
    publish(viz.robot_descriptions())
    flag = _StopFlag().install()              # SIGINT/SIGTERM: drain and emit before exiting
    inbox = Inbox(node, "state", sc.agent_ids, sc.per_team_topics, STATE_READER_QOS,
                  lambda aid, msg: publish(viz.on_message(aid, msg)), run=RunIdentity(run_id))
    ready, cpu0 = False, time.process_time()
    try:
        while not flag.is_set() and node.ok():
            node.spin_once(0.05)
            if not ready and inbox.matched() and all(p.matched_count() >= readers for p in pubs.values()):
                ready, cpu0 = True, time.process_time()
                print("READY visualizer", flush=True)
        _drain(node)
    except KeyboardInterrupt:                 # rclpy's SIGINT outside spin_once: a normal stop
        pass
    finally:
        flag.restore()
    publish(viz.flush())
    return {**viz.stats, "foreign_states": inbox.foreign, "foreign_run": inbox.run.foreign,
            "cpu_s": round(time.process_time() - cpu0, 3)}            # CPU time after READY


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="visualizer", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="scenario YAML (parameter 'scenario')")
    ap.add_argument("--rate", type=float, help="ticks per simulated second (parameter 'rate'; default: the "
                                               "scenario's visualization.rate)")
    return ap


def _configure(node, args) -> tuple:
    """(scenario, Visualizer, run id, readers) from the command line and the node's parameters."""
    sc = node_scenario(node, args.scenario, check_gain_files=False)
    viz = Visualizer.from_scenario(sc, rate=args.rate or node.param("rate") or None)
    return sc, viz, check_run_id(node.param("run_id")), int(node.param("readers"))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(split_ros_args(argv)[0])
    node = node_for_main("visualizer", PARAMETERS["visualizer"], argv)
    if node is None:
        return 2
    try:
        sc, viz, run_id, readers = _configure(node, args)
    except (ScenarioError, ValueError) as exc:
        print(f"visualizer: error: {exc}", file=sys.stderr)
        node.destroy()
        shutdown()
        return 2
    try:
        stats = _run(node, sc, viz, readers, run_id)
        report_published(node, 2.0)           # the last ticks reach the recorder; counts
        print("visualizer: " + json.dumps(stats, sort_keys=True), flush=True)
    finally:
        node.destroy()
        shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
