"""`ros2 run hybrid_team_control leader_reference` — broadcasts r_{0,1}(t) and every agent's offset
d(t) on /formation/reference (transient local), `lookahead` control steps ahead of /clock (N24).
Thin shell around runtime.leader_reference.LeaderReference.
"""
from __future__ import annotations

import argparse
import sys

from ..runtime.leader_reference import LeaderReference
from ..runtime.messages import REFERENCE_QOS, T_CLOCK, T_REF, Factory, stamp_seconds
from ..runtime.node_parameters import PARAMETERS
from ..runtime.run_identity import check_run_id
from ..runtime.scenario import ScenarioError, node_scenario
from ..transport import qos
from ..transport.node import node_for_main, report_published, shutdown, split_ros_args


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="leader_reference", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="scenario YAML (parameter 'scenario')")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(split_ros_args(argv)[0])
    node = node_for_main("leader_reference", PARAMETERS["leader_reference"], argv)
    if node is None:
        return 2
    try:
        sc = node_scenario(node, args.scenario, check_gain_files=False)
        ref = LeaderReference(sc.plan(), sc.control_period, sc.rates.reference_lookahead, sc.n_steps)
        run_id = check_run_id(node.param("run_id"))     # stamped on every sample (N40)
    except (ScenarioError, ValueError) as exc:
        print(f"leader_reference: error: {exc}", file=sys.stderr)
        node.destroy()
        shutdown()
        return 2
    f = Factory(node)
    pub = node.create_publisher(T_REF, "/formation/reference", REFERENCE_QOS)
    clock = {"t": None}

    def on_clock(msg):
        t = stamp_seconds(msg.clock)
        if clock["t"] is None or t > clock["t"]:
            clock["t"] = t
    sub = node.create_subscription(T_CLOCK, "/clock", on_clock, qos.CLOCK)

    def publish_due():
        for k in ref.due(clock["t"]):
            t, r01, offs = ref.sample(k)
            pub.publish(f.Ref(header=f.header(t), run_id=run_id, r01=f.floats(r01),
                              offsets=[f.Offset(agent_id=a, offset=f.floats(v)) for a, v in offs.items()]))
    publish_due()                               # the first window, before the clock starts
    ready = False
    try:
        while node.ok():                        # SIGINT / SIGTERM end it
            node.spin_once(0.02)
            publish_due()
            if not ready and sub.matched_count() >= 1 and pub.matched_count() >= 1:
                ready = True
                print("READY leader_reference", flush=True)
    except KeyboardInterrupt:          # rclpy's SIGINT outside spin_once: a normal stop
        pass
    finally:
        report_published(node, 1.0)
        node.destroy()
        shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
