"""`ros2 run hybrid_team_control agent_controller` — one agent's controller (or several, composed
in one process with --agents a,b,c). Thin shell around runtime.controller.AgentController.

Subscribes /<agent>/state and /formation/reference; publishes /<agent>/command and
/<agent>/diagnostics (processes.topics: per_team — /team<i>/states, /team<i>/commands and
/team<i>/diagnostics, one array per team and step; NOTES N27). Parameters: scenario (file), agent_id or agents (comma list), gain_kind; run_id (N40);
extra_compute_s (a delay added to every control step: overload tests, bench/overload.py).
"""
from __future__ import annotations

import argparse
import json
import sys


from ..runtime.controller_host import ControllerHost
from ..runtime.node_parameters import PARAMETERS
from ..runtime.run_identity import check_run_id
from ..runtime.scenario import ScenarioError, node_scenario
from ..transport.node import node_for_main, report_published, shutdown, split_ros_args


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="agent_controller", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="scenario YAML (parameter 'scenario')")
    ap.add_argument("--agents", help="comma-separated agent ids (parameter 'agents' or 'agent_id')")
    ap.add_argument("--gain-kind", choices=("hinf", "h2"), help="override the scenario's gains.kind")
    ap.add_argument("--diagnostics-readers", type=int, default=0,
                    help="subscribers every diagnostics topic must have before READY (1: a launched recorder)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(split_ros_args(argv)[0])
    node = node_for_main("agent_controller", PARAMETERS["agent_controller"], argv)
    if node is None:
        return 2
    try:
        sc = node_scenario(node, args.scenario)
        agents = args.agents or node.param("agents") or node.param("agent_id")
        if not agents:
            raise ScenarioError("need agent_id or agents (--agents a,b or -p agent_id:=ID)")
        kind = args.gain_kind or node.param("gain_kind") or sc.gain_kind
        if kind not in sc.agents[0].gains:
            raise ScenarioError(f"gain_kind {kind!r}: expected one of {', '.join(sc.agents[0].gains)}")
        ids = [a.strip() for a in str(agents).split(",") if a.strip()]
        readers = args.diagnostics_readers or node.param("diagnostics_readers")
        roles = {sc.agent(a).role for a in ids}
        # compiled before the endpoints exist (a cold numba cache takes seconds): a simulator that
        # sees this node's endpoints matched (the ROS 2 launch file has no other start signal)
        # then meets a warm controller, not a step 0 that waits for the compiler
        if "follower" in roles:
            from ..control.follower_kernels import warm_up
            warm_up()
        if "leader" in roles:
            from ..control.leader_kernels import warm_up as warm_up_leader
            warm_up_leader()
        extra = float(node.param("extra_compute_s"))
        if not 0.0 <= extra <= 10.0:
            raise ScenarioError(f"extra_compute_s {extra!r}: expected 0 to 10 s")
        host = ControllerHost(node, sc, ids, kind, pending_timeout=sc.lockstep.timeout / 2,
                              diagnostics_readers=readers, extra_compute_s=extra,
                              run_id=check_run_id(node.param("run_id")))
    except (ScenarioError, ValueError, KeyError) as exc:
        print(f"agent_controller: error: {exc}", file=sys.stderr)
        node.destroy()
        shutdown()
        return 2
    ready = False
    try:
        while node.ok():               # SIGINT / SIGTERM end it (rclpy: the context is shut down)
            node.spin_once(0.02)
            if host.pending:
                host.retry()
            if host.diag_queue:
                host.flush_diagnostics()
            if not ready and host.matched():
                ready = True
                print(f"READY agent_controller {','.join(ids)}", flush=True)
    except KeyboardInterrupt:          # rclpy's SIGINT outside spin_once: a normal stop
        pass
    finally:
        host.flush_diagnostics()
        dropped = {a: c.dropped for a, c in host.ctrl.items()}
        node.get_logger().info(f"{','.join(ids)}: stopped; dropped inputs {dropped}")
        print("RUN " + json.dumps(host.run.report()), flush=True)      # N40: what came from other runs
        report_published(node, 1.0)        # the last diagnostics reach the recorder; counts
        node.destroy()
        shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
