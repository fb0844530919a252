"""`ros2 run hybrid_team_control agent_controller` — one agent's controller (or several, composed
in one process with --agents a,b,c). Thin shell around runtime.controller.AgentController.

Subscribes /<agent>/state and /formation/reference; publishes /<agent>/command and
/<agent>/diagnostics (processes.topics: per_team — /team<i>/states, /team<i>/commands and
/team<i>/diagnostics, one array per team and step; NOTES N27). Parameters: scenario (file), agent_id or agents (comma list), gain_kind.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from ..runtime.agent_topics import Inbox, Outbox
from ..runtime.controller import AgentController
from ..runtime.messages import REFERENCE_QOS, T_REF, Factory, finite_time, vec
from ..runtime.node_set import PARAMETERS
from ..runtime.scenario import ScenarioError, node_scenario
from ..transport import qos
from ..transport.node import node_for_main, report_published, shutdown, split_ros_args


class ControllerHost:
    """The agent controllers of one process and their topics (per agent or per team, N27)."""

    def __init__(self, node, scenario, agent_ids, gain_kind, pending_timeout, diagnostics_readers: int = 0):
        self.node, self.f = node, Factory(node)
        self.pending_timeout = pending_timeout
        self.diagnostics_readers = diagnostics_readers     # e.g. the launched recorder: matched before READY
        self.failures = 0
        self.last_torque = {}          # agent -> last torque published (held when a step fails)
        self.diag_queue = []           # diagnostics of the steps done, published after the commands
        self.ctrl, self.pending = {}, {}
        for aid in agent_ids:
            spec = scenario.agent(aid)
            self.ctrl[aid] = AgentController.create(aid, spec.role, spec.gains[gain_kind], scenario.control_period,
                                                    gait_params=scenario.gait_params)
        per_team = scenario.per_team_topics
        self.cmd_out = Outbox(node, "command", agent_ids, per_team, qos.STATE)
        self.diag_out = Outbox(node, "diagnostics", agent_ids, per_team, qos.STATE)
        self.state_in = Inbox(node, "state", agent_ids, per_team, qos.STATE, self.on_state,
                              after_batch=lambda: self.retry(False))
        self.ref_sub = node.create_subscription(T_REF, "/formation/reference", self.on_reference, REFERENCE_QOS)

    def matched(self) -> bool:
        return (self.ref_sub.matched_count() >= 1 and self.state_in.matched() and self.cmd_out.matched(1)
                and self.diag_out.matched(self.diagnostics_readers))

    def on_reference(self, msg) -> None:
        try:
            t = finite_time(msg.header.stamp)
            offsets = {o.agent_id: vec(o.offset) for o in msg.offsets if o.agent_id in self.ctrl}
            r01 = vec(msg.r01)
        except (ValueError, TypeError, AttributeError) as exc:
            for c in self.ctrl.values():
                c.drop(f"reference: {exc}")
            return
        for aid, c in self.ctrl.items():
            c.on_reference(t, r01, offsets)
        self.retry(False)

    def on_state(self, aid: str, msg) -> None:
        c = self.ctrl[aid]
        try:
            if msg.agent_id != aid:
                raise ValueError(f"state for {msg.agent_id!r} on {aid}'s topic")
            t = finite_time(msg.header.stamp)
        except (ValueError, TypeError, AttributeError) as exc:
            c.drop(str(exc))
            return
        X = c.validate_state(msg.state)
        if X is None:
            return
        self.pending[aid] = (int(msg.step), t, X, time.monotonic())     # computed in retry (after_batch)

    def retry(self, force: bool) -> None:
        now = time.monotonic()
        for aid in list(self.pending):
            step, t, X, since = self.pending[aid]
            late = force or now - since > self.pending_timeout
            try:
                out = self.ctrl[aid].step(step, t, X, allow_stale=late)
            except (ValueError, FloatingPointError, ArithmeticError, np.linalg.LinAlgError) as exc:
                # e.g. a posture outside the model's operating region: no command for this step
                # (the simulator holds the last one), counted, and the node keeps running
                self.ctrl[aid].drop(f"control step {step} failed: {exc}")
                self.failures += 1
                if self.failures in (1, 10, 100) or self.failures % 1000 == 0:
                    self.node.get_logger().warning(
                        f"{aid}: control step {step} failed ({self.failures} so far): {exc}")
                out = None
                late = True
                if aid in self.last_torque:        # hold explicitly: the lock-step goes on
                    self.cmd_out.put(aid, self.f.Command(header=self.f.header(t), agent_id=aid, step=step,
                                                         torque=self.last_torque[aid]))
            if out is None and not late:
                continue
            del self.pending[aid]
            if out is not None:
                self.publish(aid, out)
        self.cmd_out.flush()

    def publish(self, aid: str, out) -> None:
        """The command now (the lock-step waits for it); the diagnostics are queued until
        `flush_diagnostics`, so the other agents of this process get their commands first."""
        c = self.ctrl[aid]
        self.last_torque[aid] = self.f.floats(out.torque)
        self.cmd_out.put(aid, self.f.Command(header=self.f.header(out.t), agent_id=aid, step=out.step,
                                             torque=self.last_torque[aid]))
        if self.diag_out.subscribed(aid):         # built only when someone listens (N27)
            self.diag_queue.append((aid, out, c.dropped, c.lost, c.stale_steps))

    def flush_diagnostics(self) -> None:
        f, queue, self.diag_queue = self.f, self.diag_queue, []
        for aid, out, dropped, lost, stale in queue:
            self.diag_out.put(aid, f.Diag(
                header=f.header(out.t), agent_id=aid, step=out.step, tracking_error=f.floats(out.tracking_error),
                position_error=out.position_error, reference_state=f.floats(out.reference_state),
                error_state=f.floats(out.error_state), feedback=f.floats(out.feedback),
                compute_time_us=out.compute_time_us, compute_cpu_us=out.compute_cpu_us,
                dropped_inputs=dropped, lost_inputs=lost, missed_deadlines=stale))
        self.diag_out.flush()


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
        host = ControllerHost(node, sc, ids, kind, pending_timeout=float(sc.cfg["lockstep"]["timeout"]) / 2,
                              diagnostics_readers=readers)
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
                host.retry(False)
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
        report_published(node, 1.0)        # the last diagnostics reach the recorder; counts
        node.destroy()
        shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
