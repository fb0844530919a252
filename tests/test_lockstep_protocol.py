"""The lock-step protocol (hybrid_team_sim.lockstep.SimulatorHost), the link model and the
controllers' hold/retry policy (runtime.controller_host.ControllerHost) as pure classes, on the
in-memory transport of tests/fake_transport.py: the simulator, the controllers and the reference
broadcaster of a node set in one process, deterministic, no DDS (issue 14 item 3)."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.runtime.controller_host import ControllerHost
from hybrid_team_control.runtime.leader_reference import LeaderReference
from hybrid_team_control.runtime.messages import REFERENCE_QOS, T_CLOCK, T_REF, Factory, stamp_seconds
from hybrid_team_control.runtime.scenario import load_scenario
from hybrid_team_sim.inprocess import run_inprocess
from hybrid_team_sim.lockstep import SimulatorHost
from hybrid_team_sim.plant import PlantSimulator
from fake_transport import Bus

SMALL = Path("tests/data/scenario_small.yaml")


def _scenario(tmp_path, **top):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(cfg.get(k), dict):
            cfg[k].update(v)
        else:
            cfg[k] = v
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return load_scenario(p)


class NodeSet:
    """The node set of a scenario on one Bus: a simulator, the reference broadcaster (as the
    leader_reference node's loop does it) and one ControllerHost per `processes.agents_per_process`."""

    def __init__(self, sc, n_steps, pending_timeout=1.0, reference_until=None, run_id=0, controller_run_id=None,
                 reference_run_id=None):
        from hybrid_team_control.control import follower_kernels, leader_kernels
        follower_kernels.warm_up()                 # as the nodes do before READY
        leader_kernels.warm_up()
        self.bus = bus = Bus()
        self.sim = PlantSimulator(sc)
        self.host = SimulatorHost(bus.node("plant_simulator"), self.sim, run_id=run_id)
        ref_run = run_id if reference_run_id is None else reference_run_id
        ref_node = bus.node("leader_reference")
        f, ref = Factory(ref_node), LeaderReference(sc.plan(), sc.control_period,
                                                    sc.rates.reference_lookahead, n_steps)
        pub = ref_node.create_publisher(T_REF, "/formation/reference", REFERENCE_QOS)
        clock = {"t": None}

        def on_clock(msg):
            clock["t"] = stamp_seconds(msg.clock)
        ref_node.create_subscription(T_CLOCK, "/clock", on_clock)

        def publish_due():
            for k in ref.due(clock["t"]):
                if reference_until is not None and k > reference_until:
                    continue                        # the broadcaster is down from here on
                t, r01, offs = ref.sample(k)
                pub.publish(f.Ref(header=f.header(t), run_id=ref_run, r01=f.floats(r01),
                                  offsets=[f.Offset(agent_id=a, offset=f.floats(v)) for a, v in offs.items()]))
        ref_node.loop.append(publish_due)
        self.hosts = []
        n = sc.processes.agents_per_process
        for g in range(0, len(sc.agent_ids), n):
            node = bus.node(f"agent_controllers_{g}")
            h = ControllerHost(node, sc, sc.agent_ids[g:g + n], sc.gain_kind, pending_timeout,
                               run_id=run_id if controller_run_id is None else controller_run_id)
            node.loop.append(lambda h=h: (h.retry() if h.pending else None,
                                          h.flush_diagnostics() if h.diag_queue else None))
            self.hosts.append(h)
        publish_due()                              # the first window, before the clock starts
        self.states = {a: [self.sim.X[a].copy()] for a in sc.agent_ids}

    def run(self, n_steps, timeout=30.0):       # timing is not what these tests are about
        for _ in range(n_steps):
            self.host.run_step(timeout)
            for a in self.states:
                self.states[a].append(self.sim.X[a].copy())

    def ctrl(self, aid):
        return next(h.ctrl[aid] for h in self.hosts if aid in h.ctrl)


@pytest.mark.parametrize("topics", ["per_agent", "per_team"])
def test_the_protocol_reproduces_the_in_process_loop_bit_for_bit(tmp_path, topics):
    sc = _scenario(tmp_path, processes={"topics": topics, "agents_per_process": 3})
    n = 60
    ns = NodeSet(sc, n)
    ns.run(n)
    ref = run_inprocess(sc, n)
    for a in sc.agent_ids:
        np.testing.assert_array_equal(np.array(ns.states[a]), ref["states"][a], err_msg=a)
    assert sum(ns.host.misses.values()) == 0 and not ns.sim.failed
    cmd_topic = "/team1/commands" if topics == "per_team" else "/team1/leader/command"
    assert len(ns.bus.sent[cmd_topic]) == n                 # one command (array) per step


def test_a_failed_control_step_holds_the_last_torque_for_that_step(tmp_path):
    sc = _scenario(tmp_path)
    ns = NodeSet(sc, 40)
    ns.run(10)
    c = ns.ctrl("team1/follower1")
    real_step = c.step

    def failing(step, t, X, allow_stale=False):
        if step in (10, 11):
            raise np.linalg.LinAlgError("J_b is singular (test)")
        return real_step(step, t, X, allow_stale)
    c.step = failing
    ns.run(5)
    cmds = [m for m in ns.bus.sent["/team1/follower1/command"]]
    by_step = {m.step: list(m.torque) for m in cmds}
    assert by_step[10] == by_step[9] and by_step[11] == by_step[9]       # held, explicitly, per step
    assert by_step[12] != by_step[9]
    assert sum(ns.host.misses.values()) == 0                             # the lock-step went on
    host = next(h for h in ns.hosts if "team1/follower1" in h.ctrl)
    assert host.failures == 2 and c.dropped == 2 and "control step 11 failed" in c.last_error
    assert [lvl for lvl, text in host.node.log if "control step" in text] == ["warning"]    # 1st logged


def test_without_a_reference_the_controllers_use_the_latest_earlier_sample_and_count_it(tmp_path):
    sc = _scenario(tmp_path)
    ns = NodeSet(sc, 60, pending_timeout=0.0, reference_until=30)
    ns.bus.node("probe").create_subscription("hybrid_team_msgs/msg/ControllerDiagnostics",
                                             "/team1/follower1/diagnostics", lambda m: None)   # built when subscribed
    ns.run(45)
    for a in sc.agent_ids:
        c = ns.ctrl(a)
        assert c.stale_steps == 45 - 31, a                                # steps 31..44
        assert c.refs.latest_before(44 * sc.control_period).t == pytest.approx(30 * sc.control_period)
    assert sum(ns.host.misses.values()) == 0 and not ns.sim.failed
    diag = ns.bus.sent["/team1/follower1/diagnostics"]
    assert diag[-1].stale_reference_steps == 14 and diag[30].stale_reference_steps == 0


def test_lossy_links_drop_states_and_commands_reproducibly_and_count_them(tmp_path):
    sc = _scenario(tmp_path, links={"drop": 0.2})
    runs = []
    for _ in range(2):
        ns = NodeSet(sc, 50)
        ns.run(50)
        runs.append(ns)
    a, b = runs
    assert a.host.link_drops == b.host.link_drops and sum(a.host.link_drops.values()) > 10
    for aid in sc.agent_ids:
        np.testing.assert_array_equal(np.array(a.states[aid]), np.array(b.states[aid]))
    assert sum(a.host.misses.values()) == 0          # a cut link is not a timeout
    lost = sum(a.ctrl(aid).lost for aid in sc.agent_ids)
    assert lost > 0                                  # the controllers saw the gaps in the step sequence


def test_a_command_for_another_step_or_agent_is_not_used(tmp_path):
    sc = _scenario(tmp_path)
    ns = NodeSet(sc, 20)
    ns.run(5)
    f = Factory(ns.host.node)
    stray = ns.bus.node("stray")
    pub = stray.create_publisher("hybrid_team_msgs/msg/AgentCommand", "/team1/leader/command")
    big = [1e3, -1e3]
    # queued before step 5's states go out: an old step, and one for step 5 under another agent's name
    pub.publish(f.Command(header=f.header(0.04), agent_id="team1/leader", step=4, torque=big))
    pub.publish(f.Command(header=f.header(0.05), agent_id="team2/leader", step=5, torque=big))
    pub.publish(f.Command(header=f.header(0.05), agent_id="team1/leader", step=5, torque=[float("nan"), 0.0]))
    ns.run(1)
    assert list(ns.sim.U["team1/leader"]) != big
    assert np.all(np.isfinite(ns.sim.U["team1/leader"]))
    assert ns.host.dropped["team1/leader"] == 2                  # wrong agent id, NaN


def _sent(bus, topic, field=None):
    """The messages sent on a topic, array elements unpacked."""
    out = []
    for m in bus.sent[topic]:
        out += list(getattr(m, field)) if field else [m]
    return out


@pytest.mark.parametrize("topics", ["per_agent", "per_team"])
def test_messages_of_another_run_are_dropped_and_counted_and_the_run_is_unchanged(tmp_path, topics):
    """Run identity (N40): a stray node of another run (run_id 78) sends a command for the current
    step, a state and a reference into a run 77. The simulator and the controllers drop and count
    them; nothing of theirs is used (the run stays bit-identical to the in-process loop) nor
    answered; every message of the run carries 77."""
    sc = _scenario(tmp_path, processes={"topics": topics, "agents_per_process": 3})
    n = 30
    ns = NodeSet(sc, n, run_id=77)
    ns.run(5)
    f = Factory(ns.host.node)
    stray = ns.bus.node("stray")
    big = [1e3, -1e3]
    cmd = f.Command(header=f.header(0.05), run_id=78, agent_id="team1/leader", step=5, torque=big)
    state = f.State(header=f.header(0.05), run_id=78, agent_id="team1/follower1", team=1, index=1, role=1,
                    step=10 ** 6, state=[0.0] * 27)
    ref = f.Ref(header=f.header(0.5), run_id=78, r01=[1e6] * 9, offsets=[])
    if topics == "per_team":
        stray.create_publisher("hybrid_team_msgs/msg/AgentCommandArray", "/team1/commands").publish(
            stray.message_type("hybrid_team_msgs/msg/AgentCommandArray")(header=cmd.header, commands=[cmd]))
        stray.create_publisher("hybrid_team_msgs/msg/AgentStateArray", "/team1/states").publish(
            stray.message_type("hybrid_team_msgs/msg/AgentStateArray")(header=state.header, states=[state]))
    else:
        stray.create_publisher("hybrid_team_msgs/msg/AgentCommand", "/team1/leader/command").publish(cmd)
        stray.create_publisher("hybrid_team_msgs/msg/AgentState", "/team1/follower1/state").publish(state)
    stray.create_publisher(T_REF, "/formation/reference", REFERENCE_QOS).publish(ref)
    ns.run(n - 5)
    assert ns.host.run.foreign == 1 and ns.host.run.foreign_runs == {78}
    hosts = [h for h in ns.hosts if "team1/follower1" in h.ctrl]
    assert hosts[0].run.foreign == 2                               # its state and the reference
    assert all(h.run.foreign == 1 for h in ns.hosts if h is not hosts[0])     # the reference
    assert ns.host.dropped["team1/leader"] == 0 and sum(ns.host.misses.values()) == 0
    want = run_inprocess(sc, n)
    for a in sc.agent_ids:
        np.testing.assert_array_equal(np.array(ns.states[a]), want["states"][a], err_msg=a)
    per_team = topics == "per_team"
    states = _sent(ns.bus, "/team1/states", "states") if per_team else _sent(ns.bus, "/team1/leader/state")
    cmds = _sent(ns.bus, "/team1/commands", "commands") if per_team else _sent(ns.bus, "/team1/follower1/command")
    assert {int(m.run_id) for m in states if m.run_id != 78} == {77}
    assert {int(m.run_id) for m in cmds if m.run_id != 78} == {77}
    assert all(int(m.step) < 10 ** 6 for m in cmds)                # the stray state was not answered
    diags = _sent(ns.bus, "/team1/diagnostics", "diagnostics") if per_team else \
        _sent(ns.bus, "/team1/leader/diagnostics")
    assert {int(m.run_id) for m in diags} <= {77}


def test_controllers_started_without_a_run_id_join_the_simulators_run(tmp_path):
    """A controller without run_id binds to the run of the first state it gets (N40); a reference
    broadcaster without one (0) is accepted; a later state of another run is then dropped."""
    sc = _scenario(tmp_path, processes={"agents_per_process": 3})
    ns = NodeSet(sc, 20, run_id=55, controller_run_id=0, reference_run_id=0)
    assert all(h.run.id == 0 for h in ns.hosts)
    ns.run(20)
    assert all(h.run.id == 55 and h.run.foreign == 0 for h in ns.hosts)
    assert {int(m.run_id) for m in _sent(ns.bus, "/team1/leader/command")} == {55}
    assert sum(ns.host.misses.values()) == 0 and ns.host.run.foreign == 0
    f = Factory(ns.host.node)
    h = next(h for h in ns.hosts if "team1/leader" in h.ctrl)
    h.state_in._on_one("team1/leader", f.State(header=f.header(0.2), run_id=56, agent_id="team1/leader", step=20))
    assert h.run.foreign == 1 and "team1/leader" not in h.pending


def test_a_dead_controller_is_not_waited_for_held_then_safe_input_then_taken_back(tmp_path):
    """Liveliness (N39) on the in-memory bus: the process of team 1's controllers dies at step 10.
    With a 30 s lock-step timeout the run goes on without waiting for it (no miss counted): the team's
    agents hold their last torque for failure.hold_steps, then get the safe input, and the state
    messages say so (AgentState.status); team 2 is waited for and controlled throughout. A
    respawned controller process is waited for again and its commands are used."""
    from hybrid_team_sim.lockstep import STATUS_FALLBACK, STATUS_HELD, STATUS_INTEGRATED
    sc = _scenario(tmp_path, processes={"topics": "per_team", "agents_per_process": 3},
                   failure={"hold_steps": 5, "fallback": "safe_input"})
    ns = NodeSet(sc, 80)
    ns.run(10)
    team1 = sorted(a for a in sc.agent_ids if a.startswith("team1/"))
    dead = ns.hosts[0]
    assert sorted(dead.ctrl) == sorted(team1)
    held = {a: ns.sim.U[a].copy() for a in team1}
    dead.node.die()
    t0 = __import__("time").monotonic()
    ns.run(20)                                       # steps 10..29
    assert __import__("time").monotonic() - t0 < 10.0                 # not 30 s per step
    h = ns.host
    assert sorted(h.lost) == team1 and all(h.lost[a] == 10 for a in team1)
    assert sum(h.misses.values()) == 0
    assert all(h.lost_events[a] == 1 and h.lost_steps[a] == 20 for a in team1)
    assert all(h.lost_events[a] == 0 for a in sc.agent_ids if a not in team1)
    states = {}
    for arr in ns.bus.sent["/team1/states"]:
        for m in arr.states:
            states.setdefault(m.agent_id, {})[int(m.step)] = int(m.status)
    for a in team1:
        st = states[a]
        assert all(st[k] == STATUS_INTEGRATED for k in range(1, 11)), a     # controlled up to step 10
        assert all(st[k] == STATUS_HELD for k in range(11, 16)), a          # 5 steps held
        assert all(st[k] == STATUS_FALLBACK for k in range(16, 30)), a      # then the safe input
    for arr in ns.bus.sent["/team2/states"]:
        assert all(int(m.status) == STATUS_INTEGRATED for m in arr.states if m.step > 0)
    leader = "team1/leader"
    assert not np.array_equal(ns.sim.U[leader], held[leader])             # the safe input, not the hold
    np.testing.assert_allclose(ns.sim.U[leader], h.safe_input.torque("leader", ns.sim.X[leader]), rtol=0.5, atol=5.0)
    assert abs(ns.sim.X[leader][4]) < abs(ns.states[leader][16][4]) + 1e-9  # braking
    # respawn: a new process for team 1's agents (it gets the reference history, as the
    # transient-local /formation/reference gives a late joiner)
    node = ns.bus.node("agent_controllers_respawned")
    new = ControllerHost(node, sc, team1, sc.gain_kind, 1.0)
    node.loop.append(lambda: (new.retry() if new.pending else None,
                              new.flush_diagnostics() if new.diag_queue else None))
    for msg in ns.bus.sent["/formation/reference"]:
        new.on_reference(msg)
    ns.hosts[0] = new
    n_cmd = len(ns.bus.sent["/team1/commands"])
    ns.run(10)
    assert h.lost == {} and all(h.lost_events[a] == 1 for a in team1)
    assert len(ns.bus.sent["/team1/commands"]) > n_cmd
    last = {m.agent_id: int(m.status) for m in ns.bus.sent["/team1/states"][-1].states}
    assert all(last[a] == STATUS_INTEGRATED for a in team1)
    assert sum(h.misses.values()) <= len(team1)      # at most the step it was first waited for again


@pytest.mark.slow
@pytest.mark.parametrize("fallback", ["safe_input", "hold"])
def test_a_follower_whose_controller_dies_at_any_gait_phase_is_not_lost_to_the_simulation(tmp_path, fallback):
    """N39, N53: the controller of team 1's follower 1 dies at every 5th step over two gait cycles
    (2 x 0.4 s steps), in mid-swing or mid-stance. Its last torque is held for 20 steps, then
    (safe_input) the standing-posture input brings the biped back to q* within 1.5 s; with
    `hold` the torque stays held and the joints rest against their stops. Either way the
    simulated state stays finite and bounded: no agent is frozen as diverged."""
    sc = _scenario(tmp_path, processes={"agents_per_process": 1},
                   failure={"hold_steps": 20, "fallback": fallback})
    victim = "team1/follower1"
    kills = range(160, 320, 5) if fallback == "safe_input" else range(160, 320, 20)
    after = 150 if fallback == "safe_input" else 300
    for K in kills:
        ns = NodeSet(sc, K + after)
        ns.run(K)
        next(h for h in ns.hosts if victim in h.ctrl).node.die()
        ns.run(after)
        assert not ns.sim.failed, (K, ns.sim.failed)
        assert ns.host.lost_steps[victim] == after, K
        q = np.array(ns.states[victim])[K:, :12]
        p = ns.sim.models["follower"].params
        assert np.all(q > p.joint_lower - 0.3) and np.all(q < p.joint_upper + 0.3), K
        if fallback == "safe_input":
            assert np.abs(q[-1] - p.standing_posture).max() < 0.1, (K, q[-1] - p.standing_posture)
