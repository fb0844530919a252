"""The distributed closed loop (issue 4): the reduced scenario launched as separate OS processes,
on each transport backend (native Cyclone DDS, rclpy) and on a mixed set, recorded, and read back
with `rosbags` (not our reader).

Thresholds (measured on this 2-core machine, with margin): see each assertion.
"""
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from hybrid_team_sim.launcher import launch
from conftest import BACKENDS, fresh_domain_id

SMALL = Path("tests/data/scenario_small.yaml")
pytestmark = pytest.mark.slow



def _read(path: Path) -> dict:
    """topic -> list of decoded messages, via rosbags with the schemas stored in the file."""
    out = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def _scenario(tmp_path, **top) -> Path:
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(Path("design/gains").resolve())
    cfg.update(top)
    p = tmp_path / "scenario.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


@pytest.fixture(scope="module")
def small_run(tmp_path_factory, module_backend):
    d = tmp_path_factory.mktemp("run")
    bag = d / "small.mcap"
    res = launch(_scenario(d), record=str(bag), domain_id=fresh_domain_id(), localhost=True, log=lambda m: None,
                 backend=module_backend)
    assert res["backend"] == module_backend
    return res, bag, _read(bag)


def test_every_agent_commanded_every_step_without_timeouts(small_run):
    res, _, msgs = small_run
    s = res["summary"]
    assert s["completed"] and res["died"] == [] and not s["failed"]
    assert sum(s["misses"].values()) == 0                     # no step timed out
    # every sample the nodes published is in the file (their PUBLISHED counts vs the recorder's)
    assert res["recording"]["complete"], (res["recording"], res["output_tails"].get("recorder"))
    n = s["steps"]
    agents = [t.split("/")[1] + "/" + t.split("/")[2] for t in msgs if t.endswith("/command")]
    assert len(agents) == 6
    for a in agents:
        steps = [m.step for m in msgs[f"/{a}/command"]]
        assert set(range(n)) <= set(steps), a                  # commanded at the control rate
        st = msgs[f"/{a}/state"]
        assert [m.step for m in st] == list(range(n + 1))
        dt = np.diff([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in st])
        assert np.allclose(dt, 0.01, atol=1e-9)                # 100 Hz simulated time
    assert len(msgs["/clock"]) >= n


def test_formation_errors_fall_below_thresholds(small_run):
    _, _, msgs = small_run
    for topic, diag in msgs.items():
        if not topic.endswith("/diagnostics"):
            continue
        t = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in diag])
        pos = np.array([m.position_error for m in diag])
        late = t >= 8.0                                        # after the transient
        # 0.15 m for leaders and followers alike (measured max 0.09-0.12 m after 8 s on this machine)
        assert pos[late].max() < 0.15, (topic, pos[late].max())
        assert pos[late].max() < pos[t < 1.0].max() + 0.05, topic   # it does not grow
        assert all(m.dropped_inputs == 0 for m in diag)


MIXED = {"plant_simulator": "dds", "recorder": "dds", "leader_reference": "rclpy", "agent_controller": "rclpy"}


@pytest.fixture(scope="module")
def seeded_runs(tmp_path_factory):
    """The same 2 s scenario and seed: twice on each backend, once on a mixed set (simulator and
    recorder native, reference and controllers on rclpy): recorded states per run."""
    d = tmp_path_factory.mktemp("seeded")
    sc = _scenario(d, duration=2.0)
    runs = {}
    for label, backend, mixed in [*((f"{b}{k}", b, None) for b in BACKENDS for k in (0, 1)), ("mixed", None, MIXED)]:
        bag = d / f"{label}.mcap"
        res = launch(sc, record=str(bag), domain_id=fresh_domain_id(), localhost=True, log=lambda m: None,
                     backend=backend or "dds", node_backends=mixed)
        assert res["summary"]["completed"] and not res["died"], label
        assert sum(res["summary"]["misses"].values()) == 0, label
        runs[label] = {t: [(m.step, list(m.state)) for m in v] for t, v in _read(bag).items() if t.endswith("/state")}
    return runs


@pytest.mark.parametrize("backend", BACKENDS)
def test_same_seed_gives_identical_recorded_states(seeded_runs, backend):
    a, b = seeded_runs[f"{backend}0"], seeded_runs[f"{backend}1"]
    assert a.keys() == b.keys() and len(a) == 6
    for topic in a:
        assert len(a[topic]) == 201 and a[topic] == b[topic], topic     # bit-identical


@pytest.mark.parametrize("other", ["rclpy0", "mixed"])
def test_other_backends_give_the_native_runs_trajectories_bit_for_bit(seeded_runs, other):
    """rclpy nodes, and a set mixing both backends, integrate exactly the native run."""
    a, b = seeded_runs["dds0"], seeded_runs[other]
    assert a.keys() == b.keys() and len(a) == 6
    for topic in a:
        assert a[topic] == b[topic], (other, topic)


def test_malformed_inputs_are_dropped_counted_and_the_node_keeps_running(tmp_path, backend):
    from hybrid_team_control.runtime.messages import T_STATE, Factory
    from hybrid_team_control.transport.node import create_node, shutdown

    dom = fresh_domain_id()
    bag = tmp_path / "bad.mcap"
    result = {}
    th = threading.Thread(target=lambda: result.update(launch(
        _scenario(tmp_path, duration=5.0), record=str(bag), domain_id=dom, localhost=True, log=lambda m: None,
        backend=backend)))
    th.start()
    node = create_node("injector", domain_id=dom)
    f = Factory(node)
    pub = node.create_publisher(T_STATE, "/team1/follower1/state")
    seen, run = [], []
    node.create_subscription("rosgraph_msgs/msg/Clock", "/clock", lambda m: seen.append(m.clock.sec))
    node.create_subscription(T_STATE, "/team1/leader/state", lambda m: run.append(int(m.run_id)))
    assert node.wait_for(lambda: seen and seen[-1] >= 1 and run, 120.0)  # the run is going (t >= 1 s)
    aid = "team1/follower1"
    for bad in ([float("nan")] * 27, [0.0] * 5):           # malformed, of this run (N40: another's is foreign)
        pub.publish(f.State(header=f.header(1.0), run_id=run[-1], agent_id=aid, team=1, index=1, role=1,
                            step=10 ** 6, state=bad))
    th.join(120)
    node.destroy()
    shutdown()
    assert result["summary"]["completed"] and result["died"] == []
    diag = _read(bag)[f"/{aid}/diagnostics"]
    assert diag[-1].dropped_inputs >= 2                         # both counted
    assert diag[-1].step >= 399                                 # and it kept controlling


def test_controllers_keep_the_last_reference_through_a_broadcast_gap():
    """In one process (same classes as the nodes): no reference sample for 2.6 s. Every controller
    keeps stepping on the newest sample it has (counted as stale), so no biped is left open-loop
    on a held torque; the buffer never prunes that last sample away."""
    from hybrid_team_control.runtime.controller import AgentController, ReferenceBuffer, ReferenceSample
    from hybrid_team_control.runtime.leader_reference import LeaderReference
    from hybrid_team_control.runtime.scenario import load_scenario
    from hybrid_team_sim.plant import PlantSimulator

    buf = ReferenceBuffer()
    for k in range(3):
        buf.add(ReferenceSample(0.01 * k, np.zeros(9), np.zeros(9)))
    buf.prune_before(1.0)
    assert len(buf) == 1 and buf.latest_before(1.0).t == pytest.approx(0.02)

    sc = load_scenario(SMALL, check_gain_files=False)
    sim = PlantSimulator(sc)
    ref = LeaderReference(sc.plan(), sc.control_period, 20, sc.n_steps)
    ctrl = {a.agent_id: AgentController.create(a.agent_id, a.role, a.gains[sc.gain_kind], sc.control_period)
            for a in sc.agents}
    gap = range(140, 400)
    for k in range(600):
        t, r01, offs = ref.sample(k)
        for aid, c in ctrl.items():
            if k not in gap:
                c.on_reference(t, r01, offs)
            out = c.step(k, t, sim.X[aid], allow_stale=True)
            assert out is not None, (aid, k)
            sim.set_command(aid, out.torque)
        sim.advance(sim.exogenous())
    assert sim.failed == {}
    assert all(c.stale_steps == len(gap) for c in ctrl.values())


def test_reference_buffer_keeps_time_order_and_prunes_like_the_definition():
    """add() keeps the samples sorted even when one arrives late; prune_before(t) leaves every
    sample at or after t plus the newest one before t (the stale fallback)."""
    from hybrid_team_control.runtime.controller import ReferenceBuffer, ReferenceSample
    rng = np.random.default_rng(3)
    for _ in range(50):
        times = list(np.round(rng.choice(np.arange(0, 2, 0.02), size=25, replace=False), 9))
        if rng.random() < 0.5:
            times.sort()
        buf = ReferenceBuffer()
        for t in times:
            buf.add(ReferenceSample(float(t), np.zeros(9), np.zeros(9)))
        assert list(buf._by_t) == sorted(times)
        cut = float(rng.choice(times)) + float(rng.choice([0.0, 0.01]))
        buf.prune_before(cut)
        before = [t for t in times if t < cut - 1e-9]
        want = sorted([t for t in times if t >= cut - 1e-9] + ([max(before)] if before else []))
        assert list(buf._by_t) == want
