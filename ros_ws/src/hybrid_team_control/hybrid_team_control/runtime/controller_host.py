"""The controllers of one process and their topics, as a class over any node (transport/node.py's
API: both backends, or a test's in-memory fake): states in, the control step (runtime.controller),
commands and diagnostics out, per agent or batched per team (N27).

Hold/retry policy: a state waits for its reference sample (exact t_k) up to `pending_timeout`, then
the latest earlier sample is used (a stale step, counted); before any reference has arrived it
waits (a newer state replaces it; the simulator counts the timeouts); a control step that fails (a posture
outside the model's region) publishes the last torque again for that step, so that the lock-step
goes on, and is counted and logged (1st, 10th, 100th, every 1000th).

Run identity (N40): states and references of another run are dropped and counted (`run.foreign`);
commands and diagnostics carry this node's run id (a controller started without one binds to the
run of the first state or reference it gets).
"""
from __future__ import annotations

import time

import numpy as np

from ..transport import qos
from .agent_topics import Inbox, Outbox
from .controller import AgentController
from .messages import REFERENCE_QOS, T_REF, Factory, finite_time, vec
from .run_identity import RunIdentity


class ControllerHost:
    """The agent controllers of one process and their topics (per agent or per team, N27)."""

    def __init__(self, node, scenario, agent_ids, gain_kind, pending_timeout, diagnostics_readers: int = 0,
                 extra_compute_s: float = 0.0, run_id: int = 0):
        self.node, self.f = node, Factory(node)
        self.run = RunIdentity(run_id, bind_on_first=True)
        self.extra_compute_s = float(extra_compute_s)     # injected per step (overload tests)
        self.pending_timeout = pending_timeout
        self.diagnostics_readers = diagnostics_readers     # e.g. the launched recorder: matched before READY
        self.failures = 0
        self.last_torque = {}          # agent -> last torque published (held when a step fails)
        self.diag_queue = []           # diagnostics of the steps done, published after the commands
        self.ctrl, self.pending = {}, {}
        for aid in agent_ids:
            spec = scenario.agent(aid)
            self.ctrl[aid] = AgentController.create(aid, spec.role, spec.gains[gain_kind], scenario.control_period,
                                                    gait_params=scenario.gait_params, rejoin=scenario.rejoin)
        per_team = scenario.per_team_topics
        self.cmd_out = Outbox(node, "command", agent_ids, per_team, scenario.command_qos(writer=True))   # liveliness (N39)
        self.diag_out = Outbox(node, "diagnostics", agent_ids, per_team, qos.STREAM)
        self.state_in = Inbox(node, "state", agent_ids, per_team, qos.STATE, self.on_state,
                              after_batch=self.retry, run=self.run)
        self.ref_sub = node.create_subscription(T_REF, "/formation/reference", self.on_reference, REFERENCE_QOS)

    def matched(self) -> bool:
        return (self.ref_sub.matched_count() >= 1 and self.state_in.matched() and self.cmd_out.matched(1)
                and self.diag_out.matched(self.diagnostics_readers))

    def on_reference(self, msg) -> None:
        if not self.run.accepts(getattr(msg, "run_id", 0), unidentified_ok=True):
            return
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
        self.retry()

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

    def retry(self) -> None:
        """Compute the pending states whose reference has arrived, or that waited longer than
        `pending_timeout` (then with the latest earlier reference: a stale step)."""
        now = time.monotonic()
        for aid in list(self.pending):
            step, t, X, since = self.pending[aid]
            late = now - since > self.pending_timeout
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
                    self.cmd_out.put(aid, self.f.Command(header=self.f.header(t), run_id=self.run.id, agent_id=aid,
                                                         step=step, torque=self.last_torque[aid]))
            if out is None and (not late or not len(self.ctrl[aid].refs)):
                continue                   # wait: for its exact reference, or for any reference at all
            del self.pending[aid]
            if out is not None:
                self.publish(aid, out)
        self.cmd_out.flush()

    def publish(self, aid: str, out) -> None:
        """The command now (the lock-step waits for it); the diagnostics are queued until
        `flush_diagnostics`, so the other agents of this process get their commands first."""
        c = self.ctrl[aid]
        if self.extra_compute_s:
            time.sleep(self.extra_compute_s)      # a controller slower than its budget (injected)
        self.last_torque[aid] = self.f.floats(out.torque)
        self.cmd_out.put(aid, self.f.Command(header=self.f.header(out.t), run_id=self.run.id, agent_id=aid,
                                             step=out.step, torque=self.last_torque[aid]))
        if self.diag_out.subscribed(aid):         # built only when someone listens (N27)
            self.diag_queue.append((aid, out, c.dropped, c.lost, c.stale_steps))

    def flush_diagnostics(self) -> None:
        f, queue, self.diag_queue, run_id = self.f, self.diag_queue, [], self.run.id
        for aid, out, dropped, lost, stale in queue:
            self.diag_out.put(aid, f.Diag(
                header=f.header(out.t), run_id=run_id, agent_id=aid, step=out.step, tracking_error=f.floats(out.tracking_error),
                position_error=out.position_error, reference_state=f.floats(out.reference_state),
                error_state=f.floats(out.error_state), feedback=f.floats(out.feedback),
                compute_time_us=out.compute_time_us, compute_cpu_us=out.compute_cpu_us,
                dropped_inputs=dropped, lost_inputs=lost, stale_reference_steps=stale))
        self.diag_out.flush()
