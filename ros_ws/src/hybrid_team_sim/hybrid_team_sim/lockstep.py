"""The plant simulator's lock-step protocol (N24) and link model (N25) as a class over any node
(transport/node.py's API: both backends, or a test's in-memory fake), around plant.PlantSimulator.

Each step k: publish /clock t_k and every agent's state (step k); wait for every agent's command of
step k (lock-step: up to `lockstep.timeout`, then the last command is held and the miss counted;
free-running: until the step's wall-clock deadline); publish the injected terms; integrate to
t_k+1. An agent whose controller lost its liveliness (N39) is not waited for: its last torque is
held for failure.hold_steps, then it gets the fallback input, until its controller is back. Lossy
links drop a state or a command with probability `links.drop` (seeded per agent). With a per-team
split, the states of coupled agents simulated elsewhere come from their /state topics.
One node set per domain (N35): /clock publishers beyond the set's simulators are detected; commands
and partner states of another run (run_id, N40) are dropped and counted, never waited on.
"""
from __future__ import annotations

import json
import select
import sys
import time

import numpy as np

from hybrid_team_control.models.roles import TORQUE_SIZE
from hybrid_team_control.runtime.agent_topics import Inbox, Outbox
# AgentState.status (how the agent got to the published state) and .role, from AgentState.msg
from hybrid_team_control.runtime.messages import (STATUS_FALLBACK, STATUS_FROZEN, STATUS_HELD,
                                                  STATUS_INTEGRATED, T_CLOCK, Factory, role_code, vec)
from hybrid_team_control.runtime.run_identity import RunIdentity
from hybrid_team_control.transport import qos

from .fallback import SafeInput
from .node_set import simulator_count
from .plant import PlantSimulator



class SimulatorHost:
    """`expected_readers`: subscribers each state topic needs before the start — an int, or with
    per-team topics a dict team -> count (node_set.state_readers). `run_id`: stamped on the states
    and injected terms; commands of another run are dropped (0: no identity, every run's taken)."""

    def __init__(self, node, sim: PlantSimulator, expected_readers=1, injected_readers: int = 0, run_id: int = 0):
        self.node, self.sim, self.f = node, sim, Factory(node)
        self.run = RunIdentity(run_id)
        self.expected_readers = expected_readers
        self.injected_readers = injected_readers       # e.g. the launched recorder: matched before READY
        self.clock_pub = node.create_publisher(T_CLOCK, "/clock", qos.CLOCK_PUBLISHER)
        # one node set per domain (N35): the /clock writers this probe matches are the set's own
        # simulators; one more is another node set's simulator (or a replay) on this domain
        self.clock_probe = node.create_subscription(T_CLOCK, "/clock", lambda data: None, qos.CLOCK, raw=True)
        self.clock_writers_expected = simulator_count(sim.sc)
        self.foreign_clock_writers = 0         # the most seen beyond the set's own
        self.warned_foreign = False
        self.cmd = {}                  # agent -> (step, torque) of the current step
        self.torque_size = {a.agent_id: TORQUE_SIZE[a.role] for a in sim.agents}
        self.misses = {a.agent_id: 0 for a in sim.agents}
        self.dropped = {a.agent_id: 0 for a in sim.agents}
        self.k = 0
        self.t_published = {}          # agent -> wall time its state of this step was published
        self.rtt_us = []               # state publish -> command arrival, wall [us]
        self.phase_s = dict.fromkeys(("publish_states", "wait_commands", "publish_injected", "integrate"), 0.0)
        ids, per_team = [a.agent_id for a in sim.agents], sim.sc.per_team_topics
        self.state_out = Outbox(node, "state", ids, per_team, qos.STREAM)
        self.inj_out = Outbox(node, "injected", ids, per_team, qos.STREAM)
        self.cmd_in = Inbox(node, "command", ids, per_team, sim.sc.command_qos(writer=False), self.on_command,
                            run=self.run)
        # liveliness (N39): per command subscription the most writers seen alive; fewer now means a
        # controller process is gone, and its agents that have not answered are not waited for
        self.peak_alive = [0] * len(self.cmd_in.sub_agents)
        self.next_liveliness_check = 0.0
        self.hold_steps, self.fallback_kind = sim.sc.failure.hold_steps, sim.sc.failure.fallback
        self.safe_input = SafeInput()
        self.lost = {}                 # agent -> step its controller was found gone
        self.lost_events = {a.agent_id: 0 for a in sim.agents}
        self.lost_steps = {a.agent_id: 0 for a in sim.agents}     # steps not under control
        self.input_status = {a.agent_id: STATUS_INTEGRATED for a in sim.agents}
        self.step_t0 = time.perf_counter()
        self.grace = 0.1               # s after the states: an agent of a degraded topic that has not answered is lost
        links = sim.sc.config.links
        self.drop_p = links.drop                 # lossy links (issue 5, N25)
        self.link_rng = {a.agent_id: np.random.default_rng([sim.sc.seed, a.team, a.index, links.seed_offset])
                         for a in sim.agents}
        self.link_drops = {a.agent_id: 0 for a in sim.agents}
        self.cut = set()               # agents whose state or command is lost this step
        self.ext = {}                  # external agent -> {step: X}
        self.ext_misses = 0
        # coupling across simulators (per-team split): the partners' states on their own per-agent
        # topics even when the team's states are batched, so that a simulator receives the few
        # states it needs, not every other team's whole array (N27)
        ext, shared = sim.needs_external(), sim.needed_elsewhere()
        self.ext_in = Inbox(node, "state", ext, False, qos.STATE, self.on_external, run=self.run) if ext else None
        self.shared_out = Outbox(node, "state", shared, False, qos.STREAM) if per_team and shared else None
        self.shared_agents = [a for a in sim.agents if a.agent_id in shared]

    def check_foreign_sets(self) -> int:
        """/clock writers beyond this node set's simulators now (recorded as the maximum seen)."""
        n = max(0, self.clock_probe.matched_count() - self.clock_writers_expected)
        self.foreign_clock_writers = max(self.foreign_clock_writers, n)
        return n

    @property
    def foreign_commands(self) -> int:
        """Elements of the team command arrays for agents not simulated here."""
        return self.cmd_in.foreign

    def matched(self) -> bool:
        return (self.cmd_in.matched() and (self.ext_in is None or self.ext_in.matched())
                and self.state_out.matched(self.expected_readers) and self.inj_out.matched(self.injected_readers))

    def on_command(self, aid: str, msg) -> None:
        try:
            U = vec(msg.torque)
            if msg.agent_id != aid or U.shape != (self.torque_size[aid],) or not np.all(np.isfinite(U)):
                raise ValueError
        except (ValueError, TypeError):
            self.dropped[aid] += 1
            return
        if aid in self.lost:
            self.take_back(aid)          # it answers: its controller is back
        if aid in self.cut:
            return                      # its state was lost on the link: no command this step
        if self.drop_p and self.link_rng[aid].random() < self.drop_p:
            self.cut.add(aid)           # the command is lost on the link
            self.link_drops[aid] += 1
            return
        if int(msg.step) == self.k and aid not in self.cmd:
            self.cmd[aid] = U
            self.rtt_us.append((time.perf_counter() - self.t_published.get(aid, 0.0)) * 1e6)

    def check_liveliness(self, final: bool = False) -> None:
        """Mark lost the agents of a command subscription with fewer live writers than it had, that
        have not answered this step within `grace` of the states (`final`: the step's wait is over);
        take back the agents of one whose live writers are as many again (N39)."""
        now = time.perf_counter()
        for i, alive in enumerate(self.cmd_in.alive_counts()):
            agents = self.cmd_in.sub_agents[i]
            if alive >= self.peak_alive[i]:
                self.peak_alive[i] = alive
                for aid in agents:
                    if aid in self.lost:
                        self.take_back(aid)
            elif final or now - self.step_t0 >= self.grace:
                for aid in agents:
                    if aid not in self.lost and aid not in self.cmd and aid not in self.cut:
                        self.lose(aid, f"{self.peak_alive[i] - alive} of {self.peak_alive[i]} command writers "
                                       f"on its topic lost liveliness")

    def lose(self, aid: str, why: str) -> None:
        self.lost[aid] = self.k
        self.lost_events[aid] += 1
        self.node.get_logger().warning(
            f"{aid}: controller lost at step {self.k} ({why}); not waited for, its last torque held for "
            f"{self.hold_steps} steps, then {'the safe input' if self.fallback_kind == 'safe_input' else 'still held'}")

    def take_back(self, aid: str) -> None:
        k0 = self.lost.pop(aid)
        self.node.get_logger().info(f"{aid}: controller back at step {self.k} (lost for {self.k - k0} steps); waited for again")

    def on_external(self, aid: str, msg) -> None:
        """A coupled agent simulated by another process: its state by step (the other simulator
        may already be one step ahead)."""
        X = vec(msg.state)
        if X.size and np.all(np.isfinite(X)):
            by_step = self.ext.setdefault(aid, {})
            by_step[int(msg.step)] = X
            for old in [k for k in by_step if k < self.k - 2]:
                del by_step[old]

    def _state(self, a):
        """The AgentState of agent `a` at the current step."""
        f, sim = self.f, self.sim
        return f.State(header=f.header(sim.t), run_id=self.run.id, agent_id=a.agent_id, team=a.team, index=a.index,
                       role=role_code(a.role), step=sim.k,
                       status=STATUS_FROZEN if a.agent_id in sim.failed else self.input_status[a.agent_id],
                       state=f.floats(sim.X[a.agent_id]))

    def publish_states(self) -> None:
        f = self.f
        self.clock_pub.publish(f.Clock(clock=f.time(self.sim.t)))
        out, sent = self.state_out, []
        for a in self.sim.agents:
            if a.agent_id in self.cut:
                continue                # lost on the link
            out.put(a.agent_id, self._state(a))
            self.t_published[a.agent_id] = time.perf_counter()     # per agent: published now
            sent.append(a.agent_id)
        if out.flush():                 # per team: published now
            now = time.perf_counter()
            for aid in sent:
                self.t_published[aid] = now
        if self.shared_out is not None:
            for a in self.shared_agents:
                self.shared_out.put(a.agent_id, self._state(a))

    def run_step(self, timeout: float, wall_deadline: float | None = None) -> None:
        """One step: states out, commands in (or held), exogenous terms, integration. Lock-step:
        wait for every command up to `timeout`; free-running (`wall_deadline` given): wait until
        the step's wall-clock deadline and hold whatever did not arrive (a deadline miss)."""
        sim = self.sim
        self.k = sim.k
        self.grace = min(0.1, timeout)
        self.cmd = {}
        self.cut = self._link_cuts()
        t0 = time.perf_counter()
        self.publish_states()
        t1 = self.step_t0 = time.perf_counter()
        need_ext = sim.needs_external()
        exo, queue = None, []
        if not need_ext:   # the exogenous terms need only the states at t_k: published while the controllers work
            exo, queue = self.injected()
        t_inj = time.perf_counter() - t1
        deadline = time.monotonic() + timeout if wall_deadline is None else wall_deadline
        self._wait_commands(deadline, need_ext, queue)
        self._apply_commands()
        self._apply_external(need_ext)
        t2 = time.perf_counter()
        if exo is None:                # per-team split: with the other teams' leader states of step k
            exo, queue = self.injected()
            self._publish_injected(queue)
        t3 = time.perf_counter()
        sim.advance(exo)
        ph = self.phase_s
        ph["publish_states"] += t1 - t0
        ph["publish_injected"] += t_inj + t3 - t2
        ph["wait_commands"] += t2 - t1 - t_inj
        ph["integrate"] += time.perf_counter() - t3

    def _link_cuts(self) -> set:
        """The agents whose state or command is lost on the link this step (links.drop, N25)."""
        cut = set()
        if self.drop_p:
            for a in self.sim.agents:
                if self.link_rng[a.agent_id].random() < self.drop_p:
                    cut.add(a.agent_id)
                    self.link_drops[a.agent_id] += 1
        return cut

    def _publish_injected(self, queue: list) -> None:
        for aid, msg in queue:
            self.inj_out.put(aid, msg)
        self.inj_out.flush()

    def _wait_commands(self, deadline: float, need_ext: list, queue: list) -> None:
        """Spin until every agent has answered (or is cut or lost) and every needed partner state of
        this step is in, or until `deadline`; the ground-truth `queue` goes out a few at a time
        meanwhile, the rest after the wait (N27)."""
        sim, cmd, cut, lost = self.sim, self.cmd, self.cut, self.lost
        agents = [a.agent_id for a in sim.agents]

        def complete():
            return (all(a in cmd or a in cut or a in lost for a in agents)
                    and all(sim.k in self.ext.get(e, {}) for e in need_ext))
        while not complete() and time.monotonic() < deadline and self.node.ok():
            if time.perf_counter() >= self.next_liveliness_check:
                self.next_liveliness_check = time.perf_counter() + 0.01
                self.check_liveliness()
            if queue:                  # commands that are in first, then a few ground-truth messages
                self.node.spin_once(0.0)
                for aid, msg in queue[:3]:
                    self.inj_out.put(aid, msg)
                del queue[:3]
                if not queue:
                    self.inj_out.flush()
            else:
                self.node.spin_once(min(0.05, max(0.0, deadline - time.monotonic())))
        if not complete():              # timed out, or the real-time deadline: a lapsed writer's agents
            self.check_liveliness(final=True)           # are lost, not missed
        self._publish_injected(queue)

    def _apply_commands(self) -> None:
        """Each agent's input for the step: its command, or under the failure policy (N39) the held
        last one or the safe input; a miss (timeout) is counted."""
        sim = self.sim
        for a in sim.agents:
            aid = a.agent_id
            if aid in self.cmd:
                sim.set_command(aid, self.cmd[aid])
                self.input_status[aid] = STATUS_INTEGRATED
            elif aid in self.lost:                     # controller gone (N39): the failure policy
                self.lost_steps[aid] += 1
                if sim.k - self.lost[aid] >= self.hold_steps and self.fallback_kind == "safe_input":
                    sim.set_command(aid, self.safe_input.torque(a.role, sim.X[aid]))
                    self.input_status[aid] = STATUS_FALLBACK
                else:
                    self.input_status[aid] = STATUS_HELD
            elif aid not in self.cut:
                self.misses[aid] += 1                  # hold the last command (timeout)
                self.input_status[aid] = STATUS_HELD
            else:
                self.input_status[aid] = STATUS_HELD   # lost on the link: held

    def _apply_external(self, need_ext: list) -> None:
        """Partner states simulated elsewhere (per-team split): this step's, else the latest heard."""
        for e in need_ext:
            by_step = self.ext.get(e, {})
            if self.sim.k in by_step:
                self.sim.external[e] = by_step[self.sim.k]
            elif by_step:                              # not heard this step: its latest state
                self.sim.external[e] = by_step[max(by_step)]
                self.ext_misses += 1

    def injected(self) -> tuple:
        """The step's exogenous terms (drawn once) and their ground-truth messages to publish."""
        sim, f = self.sim, self.f
        exo, t = sim.exogenous(), sim.t
        wanted = self.inj_out.subscribed           # built only when someone listens (N27)
        msgs = [(aid, f.Injected(header=f.header(t), run_id=self.run.id, agent_id=aid, step=sim.k,
                                 disturbance=f.floats(v), coupling=f.floats(c)))
                for aid, (v, c) in exo.items() if wanted(aid)]
        return exo, msgs


def _wait_start_line(timeout: float) -> bool:
    r, _, _ = select.select([sys.stdin], [], [], timeout)
    return bool(r) and sys.stdin.readline().strip() == "start"


def _wait_until_matched(node, host, t_wait: float) -> int | None:
    """Wait for every endpoint, then half a second of discovery; an exit code if the run cannot
    start (4: unmatched or another node set on the domain, 130: stopped), else None."""
    while not host.matched() and node.ok():
        if time.monotonic() > t_wait:
            print("plant_simulator: error: endpoints not matched within lockstep.start_timeout", file=sys.stderr)
            return 4
        node.spin_once(0.05)
    if not node.ok():
        return 130
    spin_until_quiet = time.monotonic() + 0.5            # discovery of what else is on the domain
    while time.monotonic() < spin_until_quiet and node.ok():
        node.spin_once(0.05)
    if host.check_foreign_sets():
        print(f"plant_simulator: error: another node set is running on this ROS domain: /clock has "
              f"{host.clock_probe.matched_count()} publishers, this set has {host.clock_writers_expected} "
              f"simulator(s); run one node set per domain (ROS_DOMAIN_ID)", file=sys.stderr)
        return 4
    return None


def _step_to_end(node, sc, sim, host) -> None:
    """Step the run to its end (or until SIGINT/SIGTERM), printing progress ten times; in
    `realtime` mode each step keeps its wall-clock deadline."""
    n = sc.n_steps
    wall0 = time.perf_counter()
    report_every = max(1, n // 10)
    timeout = sc.lockstep.timeout
    realtime = sc.lockstep.mode == "realtime"
    mono0 = time.monotonic()
    next_probe = mono0 + 0.5
    while sim.k < n and node.ok():             # SIGINT / SIGTERM end the run early
        if time.monotonic() >= next_probe:
            next_probe += 0.5
            if host.check_foreign_sets() and not host.warned_foreign:
                host.warned_foreign = True
                node.get_logger().error("another node set's /clock publisher appeared on this ROS domain "
                                        "during the run: its messages may mix with this run's")
        if realtime:
            host.run_step(timeout, wall_deadline=mono0 + (sim.k + 1) * sc.control_period)
            lag = time.monotonic() - (mono0 + sim.k * sc.control_period)
            if lag < 0:
                time.sleep(-lag)
        else:
            host.run_step(timeout)
        if sim.k % report_every == 0:
            el = time.perf_counter() - wall0
            print(f"plant_simulator: t = {sim.t:7.2f} / {sc.duration:g} s  ({100 * sim.k / n:3.0f} %, "
                  f"real-time factor {sim.t / max(el, 1e-9):.2f}, misses {sum(host.misses.values())})", flush=True)


def run_summary(sc, sim, host, wall: float) -> dict:
    """The SUMMARY line's content: steps, timing, misses, drops, foreign messages, lost controllers."""
    rtt = host.rtt_us
    return {"steps": sim.k, "t_end": sim.t, "wall_s": wall, "real_time_factor": sim.t / max(wall, 1e-9),
            "misses": host.misses, "dropped_commands": host.dropped, "link_drops": host.link_drops,
            "external_state_misses": host.ext_misses, "foreign_commands": host.foreign_commands,
            "foreign_clock_publishers": host.foreign_clock_writers,
            "run_id": host.run.id, "foreign_run_messages": host.run.foreign,
            "foreign_run_ids": sorted(host.run.foreign_runs),
            "lost_controllers": {a: {"events": n, "steps": host.lost_steps[a]}
                                 for a, n in host.lost_events.items() if n},
            "lost_at_end": sorted(host.lost),
            "failed": sim.failed, "topics": sc.processes.topics,
            "completed": sim.k >= sc.n_steps, "mode": sc.lockstep.mode,
            "step_phase_us": {k: 1e6 * v / max(sim.k, 1) for k, v in host.phase_s.items()},
            "round_trip_us": {"median": float(np.median(rtt)) if rtt else None,
                              "p99": float(np.percentile(rtt, 99)) if rtt else None, "n": len(rtt)}}


def run_lockstep(node, sc, sim, host, wait_for_start: bool = False, summary_path=None) -> int:
    """Wait until matched (and, with `wait_for_start`, for a 'start' line on stdin: the launcher's
    go), then step the run to its end; prints READY, progress and the SUMMARY line. Returns the exit
    code: 0 completed, 4 not started (unmatched, or another node set on the domain), 5 stopped early."""
    t_wait = time.monotonic() + sc.lockstep.start_timeout
    rc = _wait_until_matched(node, host, t_wait)
    if rc is not None:
        return rc
    print(f"READY plant_simulator {len(sim.agents)} agents", flush=True)
    if wait_for_start:
        while not _wait_start_line(0.1):
            node.spin_once(0.0)
            if not node.ok() or time.monotonic() > t_wait:
                return 4
    wall0 = time.perf_counter()
    try:
        _step_to_end(node, sc, sim, host)
    except KeyboardInterrupt:                  # rclpy's SIGINT outside spin_once: the run
        pass                                   # ends here and is still summarized
    except Exception:                          # noqa: BLE001 - e.g. rclpy's "context is invalid" from a
        if node.ok():                          # publish racing the SIGINT: a stop, summarized; any
            raise                              # other error while running is a crash
    host.k, host.cut = sim.k, set()
    try:
        if node.ok():
            host.publish_states()              # the final state
    except Exception:                          # noqa: BLE001 - as above: a stop racing the publish
        if node.ok():
            raise
    summary = run_summary(sc, sim, host, time.perf_counter() - wall0)
    if summary_path:
        with open(summary_path, "w") as fh:
            json.dump(summary, fh, indent=1)
    print("SUMMARY " + json.dumps(summary), flush=True)
    return 0 if summary["completed"] else 5
