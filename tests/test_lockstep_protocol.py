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

    def __init__(self, sc, n_steps, pending_timeout=1.0, reference_until=None):
        from hybrid_team_control.control import follower_kernels, leader_kernels
        follower_kernels.warm_up()                 # as the nodes do before READY
        leader_kernels.warm_up()
        self.bus = bus = Bus()
        self.sim = PlantSimulator(sc)
        self.host = SimulatorHost(bus.node("plant_simulator"), self.sim)
        ref_node = bus.node("leader_reference")
        f, ref = Factory(ref_node), LeaderReference(sc.plan(), sc.control_period,
                                                    int(sc.cfg["rates"]["reference_lookahead"]), n_steps)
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
                pub.publish(f.Ref(header=f.header(t), r01=f.floats(r01),
                                  offsets=[f.Offset(agent_id=a, offset=f.floats(v)) for a, v in offs.items()]))
        ref_node.loop.append(publish_due)
        self.hosts = []
        n = int(sc.cfg["processes"]["agents_per_process"])
        for g in range(0, len(sc.agent_ids), n):
            node = bus.node(f"agent_controllers_{g}")
            h = ControllerHost(node, sc, sc.agent_ids[g:g + n], sc.gain_kind, pending_timeout)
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
