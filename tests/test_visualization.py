"""The visualizer's logic (issue 17) on synthetic states, without DDS: the frames and transforms
(world -> base_link equal to the state's pose to 1e-12, the trailer through the hitch at the
trailer pose), joint states, markers (obstacles, references, paths), the tick rate in simulated
time, determinism whatever order the agents' states arrive in, malformed states dropped and
counted; the robot descriptions (prefixed URDFs); the scenario section and its wiring (node set,
state readers, recorder topics, stamps, QoS, replay of latched topics, the launch file)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.models.biped import Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario
from hybrid_team_control.transport import cdr, to_dict
from hybrid_team_sim.urdf_frames import RobotTree, compose, quat_mul, rotate, rpy_quat
from hybrid_team_sim.visualization import BASE_JOINT, Visualizer

REPO = Path(__file__).resolve().parents[1]
SMALL = REPO / "tests" / "data" / "scenario_small.yaml"
OBSTACLES = [{"center": [20.0, 20.0], "radius": 0.4}, {"center": [-15.0, 3.0], "radius": 0.25}]
DT_NS = 10_000_000


def _scenario(tmp_path, **vis):
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(REPO / "design" / "gains")
    cfg["formation"]["obstacles"] = OBSTACLES
    if vis:
        cfg["visualization"] = vis
    p = tmp_path / "scenario.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return load_scenario(p, check_gain_files=False)


@pytest.fixture(scope="module")
def sc(tmp_path_factory):
    return _scenario(tmp_path_factory.mktemp("vis"), enabled=True, rate=30.0)


def _states(sc, steps: int, seed: int = 3) -> dict:
    """agent id -> [(t_ns, X)]: the initial states moved along smoothly, random joint angles."""
    rng = np.random.default_rng(seed)
    plan = sc.plan()
    out = {}
    for a in sc.agents:
        x0 = sc.initial_state(a, plan)
        rows = []
        for k in range(steps):
            x = x0.copy()
            if a.role == "leader":
                x[:4] += [0.01 * k, 0.005 * k, 0.3 * math.sin(0.05 * k), -0.2 + 0.01 * k]
                x[4:] = [0.15, 0.05 * math.cos(0.1 * k)]
            else:
                x[:12] += rng.normal(0.0, 0.05, 12)
                x[12:15] += [0.01 * k, -0.002 * k, 0.03 * k]
                x[15:] = rng.normal(0.0, 0.02, 12)
            rows.append((k * DT_NS, x))
        out[a.agent_id] = rows
    return out


def _feed(viz, states: dict, order: str = "step") -> list:
    """Every state into the visualizer, step by step (all agents) or agent by agent in bursts."""
    out = []
    ids = list(states)
    n = len(states[ids[0]])
    if order == "step":
        seq = [(aid, k) for k in range(n) for aid in ids]
    else:                                               # bursts of 37 steps per agent, interleaved
        seq = [(aid, k) for s in range(0, n, 37) for aid in reversed(ids) for k in range(s, min(n, s + 37))]
    for aid, k in seq:
        t, x = states[aid][k]
        out += viz.on_state(aid, t, x)
    return out + viz.flush()


@pytest.fixture(scope="module")
def fed(sc):
    viz = Visualizer.from_scenario(sc)
    states = _states(sc, 301)
    return viz, states, _feed(viz, states)


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def test_ticks_are_due_at_the_rate_in_simulated_time(fed):
    viz, _, out = fed
    stamps = [m.transforms[0].header.stamp for t, m in out if t == "/tf"]
    ns = [s.sec * 10 ** 9 + s.nanosec for s in stamps]
    assert len(ns) == 91 and viz.stats["ticks"] == 91 and viz.stats["incomplete_ticks"] == 0
    # the first state at or after each boundary k / 30 s on the 100 Hz grid
    assert ns == [math.ceil(k / 30 * 100 - 1e-9) * DT_NS for k in range(91)]
    assert ns[:5] == [0, 40 * 10 ** 6, 70 * 10 ** 6, 100 * 10 ** 6, 140 * 10 ** 6]
    per_tick = [t for t, _ in out[:8]]
    assert per_tick == ["/tf"] + [f"/{a}/joint_states" for a in viz.tracks] + ["/formation/markers"]


def test_every_agent_has_its_frames_and_base_link_equals_its_pose(sc, fed):
    viz, states, out = fed
    d = load_tractor_trailer().d
    tfs = [m for t, m in out if t == "/tf"]
    for tf in tfs:
        stamp = tf.transforms[0].header.stamp
        t_ns = stamp.sec * 10 ** 9 + stamp.nanosec
        by_child = {tr.child_frame_id: tr for tr in tf.transforms}
        assert len(by_child) == len(tf.transforms)                # one parent per frame
        for a in sc.agents:
            x = dict(states[a.agent_id])[t_ns]
            base = by_child[f"{a.agent_id}/base_link"]
            assert base.header.frame_id == "world" and base.header.stamp == stamp
            p, q = base.transform.translation, base.transform.rotation
            if a.role == "leader":
                want = (x[0] + d * math.cos(x[2]), x[1] + d * math.sin(x[2]), x[3])
            else:
                want = (x[12], x[13], x[14])
            assert abs(p.x - want[0]) < 1e-12 and abs(p.y - want[1]) < 1e-12 and p.z == 0.0
            assert abs(math.remainder(_yaw(q) - want[2], 2 * math.pi)) < 1e-12 and q.x == q.y == 0.0


def _pose_through(tf, frame: str) -> tuple:
    """(xyz, quat) of `frame` in world, composing the message's transforms."""
    by_child = {tr.child_frame_id: tr for tr in tf.transforms}
    chain = []
    while frame != "world":
        tr = by_child[frame]
        chain.append(((tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z),
                      (tr.transform.rotation.x, tr.transform.rotation.y, tr.transform.rotation.z,
                       tr.transform.rotation.w)))
        frame = tr.header.frame_id
    pose = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    for step in reversed(chain):
        pose = compose(pose, step)
    return pose


def test_the_trailer_hangs_on_the_hitch_at_the_trailer_pose_and_the_soles_touch_the_ground(sc, fed):
    _, states, out = fed
    tf = [m for t, m in out if t == "/tf"][-1]
    stamp = tf.transforms[0].header.stamp
    t_ns = stamp.sec * 10 ** 9 + stamp.nanosec
    for a in sc.agents:
        x = dict(states[a.agent_id])[t_ns]
        if a.role == "leader":
            (px, py, pz), q = _pose_through(tf, f"{a.agent_id}/trailer_link")
            assert abs(px - x[0]) < 1e-12 and abs(py - x[1]) < 1e-12 and pz == 0.0
            assert abs(math.remainder(2 * math.atan2(q[2], q[3]) - x[2], 2 * math.pi)) < 1e-12
        else:                                       # the torso above X_R: soles on z = 0 when standing
            (px, py, pz), _ = _pose_through(tf, f"{a.agent_id}/torso")
            assert abs(px - x[12]) < 1e-12 and abs(py - x[13]) < 1e-12 and 0.3 < pz < 0.4
    tree = RobotTree.packaged("biped.urdf")
    names = [j.name for j in tree.movable]
    from hybrid_team_control.models.biped import PIN_OF_PAPER
    standing = {names[int(PIN_OF_PAPER[k])]: v for k, v in enumerate(load_biped().standing_posture)}
    height = next(j for j in Visualizer.from_scenario(sc).tracks["team1/follower1"].robot.joints
                  if j.name == BASE_JOINT).xyz[2]
    assert abs(tree.link_pose("left_sole", standing)[0][2] + height) < 1e-12


def test_joint_states_carry_the_urdf_names_q_and_the_joint_rates(sc, fed):
    _, states, out = fed
    biped = Biped()
    movable = {j.name for j in RobotTree.packaged("biped.urdf").movable}
    joints = [(t, m) for t, m in out if t.endswith("/joint_states")]
    assert len(joints) == 91 * len(sc.agents)
    for topic, js in joints:
        aid = topic[1:-len("/joint_states")]
        t_ns = js.header.stamp.sec * 10 ** 9 + js.header.stamp.nanosec
        x = dict(states[aid])[t_ns]
        if "follower" in aid:
            assert set(js.name) == movable and len(js.name) == 12
            assert js.name[:4] == ["left_hip_yaw", "right_hip_yaw", "left_hip_roll", "right_hip_roll"]
            assert list(js.position) == list(x[:12])                       # q, in the paper's order
            assert np.allclose(js.velocity, biped.joint_velocity(x[:12], x[15:]), rtol=0, atol=1e-12)
        else:
            pos = dict(zip(js.name, js.position))
            vel = dict(zip(js.name, js.velocity))
            assert set(js.name) == {"hitch_joint", "left_wheel_joint", "right_wheel_joint"}
            assert abs(pos["hitch_joint"] - math.remainder(x[2] - x[3], 2 * math.pi)) < 1e-12
            p = load_tractor_trailer()
            assert abs(vel["left_wheel_joint"] - (x[4] - p.b * x[5]) / p.r) < 1e-12
            assert abs(vel["hitch_joint"] - (math.sin(x[3] - x[2]) * x[4] / p.d - x[5])) < 1e-12


def test_wheel_angles_integrate_the_wheel_speeds():
    sc_ = load_scenario(SMALL, check_gain_files=False)
    viz = Visualizer(sc_.agents[:1], sc_.plan(), 2.0, rate=10.0)
    r = load_tractor_trailer().r
    x = sc_.initial_state(sc_.agents[0])
    x[4:] = [0.2, 0.0]
    out = []
    for k in range(101):
        out += viz.on_state("team1/leader", k * DT_NS, x)
    last = [m for t, m in out if t.endswith("joint_states")][-1]
    pos = dict(zip(last.name, last.position))
    assert abs(pos["left_wheel_joint"] - 0.2 / r * 1.0) < 1e-12 and abs(pos["right_wheel_joint"] - 0.2 / r) < 1e-12


def test_markers_carry_the_obstacles_references_paths_and_team_lines(sc, fed):
    _, states, out = fed
    arrays = [m for t, m in out if t == "/formation/markers"]
    first = {(mk.ns, mk.id): mk for mk in arrays[0].markers}
    obstacles = sorted((k for k in first if k[0] == "obstacles"))
    assert obstacles == [("obstacles", 0), ("obstacles", 1)]
    for k, ob in enumerate(OBSTACLES):
        mk = first[("obstacles", k)]
        assert mk.type == mk.CYLINDER and mk.header.frame_id == "world"
        assert (mk.pose.position.x, mk.pose.position.y) == tuple(ob["center"])
        assert mk.scale.x == mk.scale.y == 2 * ob["radius"]
    assert {k for k in first if k[0] == "planned_path"} == {("planned_path", 1), ("planned_path", 2)}
    assert first[("planned_path", 1)].type == first[("planned_path", 1)].LINE_STRIP
    # paths and obstacles again every simulated second, references and team lines every tick
    with_static = [i for i, arr in enumerate(arrays) if any(mk.ns == "obstacles" for mk in arr.markers)]
    assert with_static == [0, 30, 60, 90]
    plan, d = sc.plan(), load_tractor_trailer().d
    for arr in arrays:
        t = arr.markers[0].header.stamp.sec + arr.markers[0].header.stamp.nanosec * 1e-9
        by = {(mk.ns, mk.id): mk for mk in arr.markers}
        ref = by[("reference", 2)]
        r0 = plan.leader_input(2, t)
        assert ref.type == ref.SPHERE_LIST and len(ref.points) == 3
        assert abs(ref.points[0].x - (r0[0] + d * math.cos(r0[2]))) < 1e-9
        assert abs(ref.points[2].y - plan.follower_input(2, 2, t)[1]) < 1e-9
        line = by[("formation", 1)]
        assert line.type == line.LINE_LIST and len(line.points) == 4        # leader-follower pairs


def test_the_output_does_not_depend_on_the_order_states_arrive_in(sc, fed):
    _, states, out = fed
    again = _feed(Visualizer.from_scenario(sc), states, order="bursts")
    assert [t for t, _ in again] == [t for t, _ in out]
    assert all(cdr.encode(a) == cdr.encode(b) for (_, a), (_, b) in zip(again, out))


def test_malformed_states_are_dropped_counted_and_change_nothing(sc, fed):
    _, states, out = fed
    viz = Visualizer.from_scenario(sc)
    bad = [("team1/follower1", 10 * DT_NS, np.full(27, np.nan)), ("team1/follower1", 10 * DT_NS, np.zeros(5)),
           ("team9/leader", 10 * DT_NS, np.zeros(6)), ("team1/leader", 10 * DT_NS, np.r_[np.zeros(5), np.inf])]
    got = []
    for k in range(len(states["team1/leader"])):
        for aid, rows in states.items():
            got += viz.on_state(aid, *rows[k])
        if k == 20:
            for b in bad:
                got += viz.on_state(*b)
            got += viz.on_state("team1/leader", *states["team1/leader"][5])      # older than its last
            M = cdr.message_class("hybrid_team_msgs/msg/AgentState")
            got += viz.on_message("team1/leader", M(agent_id="team2/leader"))      # another agent's
            got += viz.on_message("team1/leader", object())                        # not a state at all
    got += viz.flush()
    assert viz.stats["dropped"] == {"non_finite": 2, "malformed": 2, "unknown_agent": 1, "out_of_order": 1,
                                    "wrong_agent": 1}
    assert [cdr.encode(m) for _, m in got] == [cdr.encode(m) for _, m in out]


def test_a_silent_agent_holds_the_tick_until_the_flush(sc):
    viz = Visualizer.from_scenario(sc)
    states = _states(sc, 20)
    out = []
    for aid, rows in states.items():
        if aid != "team2/follower2":
            for t, x in rows:
                out += viz.on_state(aid, t, x)
    assert out == []                                   # every tick waits for team2/follower2
    out = viz.flush()                                  # the ticks of 0, 40, 70, 100, 140, 170 ms
    assert viz.stats["incomplete_ticks"] == viz.stats["ticks"] == 6
    tfs = [m for t, m in out if t == "/tf"]
    assert len(tfs) == 6 and "/team2/follower2/joint_states" not in {t for t, _ in out}
    assert not any(tr.child_frame_id.startswith("team2/follower2/") for tf in tfs for tr in tf.transforms)


def test_robot_descriptions_prefix_every_link_and_keep_the_joint_names(sc):
    viz = Visualizer.from_scenario(sc)
    descs = dict(viz.robot_descriptions())
    assert set(descs) == {f"/{a}/robot_description" for a in sc.agent_ids}
    for topic, msg in descs.items():
        aid = topic[1:-len("/robot_description")]
        tree = RobotTree(msg.data, topic)
        assert tree.root == f"{aid}/base_link"
        assert all(link.startswith(aid + "/") for link in tree.links)
        plain = RobotTree.packaged("tractor_trailer.urdf" if "leader" in aid else "biped.urdf")
        assert {link[len(aid) + 1:] for link in tree.links} == set(plain.links) | {"base_link"}
        assert {j.name for j in tree.joints} == {j.name for j in plain.joints} | (
            set() if "leader" in aid else {BASE_JOINT})
    # the frames /tf names are the description's links
    fed_frames = {tr.child_frame_id for tr in _feed(viz, _states(sc, 2))[0][1].transforms}
    links = {link for msg in descs.values() for link in RobotTree(msg.data).links}
    assert fed_frames == links


def test_urdf_helpers():
    q = rpy_quat(0.3, -0.2, 1.1)
    v = (0.4, -1.0, 2.0)
    c, s = math.cos, math.sin
    Rz = np.array([[c(1.1), -s(1.1), 0], [s(1.1), c(1.1), 0], [0, 0, 1]])
    Ry = np.array([[c(-0.2), 0, s(-0.2)], [0, 1, 0], [-s(-0.2), 0, c(-0.2)]])
    Rx = np.array([[1, 0, 0], [0, c(0.3), -s(0.3)], [0, s(0.3), c(0.3)]])
    assert np.allclose(rotate(q, v), Rz @ Ry @ Rx @ np.array(v), atol=1e-14)
    assert np.allclose(quat_mul(q, (-q[0], -q[1], -q[2], q[3])), (0, 0, 0, 1), atol=1e-15)
    with pytest.raises(ValueError, match="one root"):
        RobotTree('<robot name="x"><link name="a"/><link name="b"/></robot>')
    with pytest.raises(ValueError, match="type 'floating'"):
        RobotTree('<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="floating">'
                  '<parent link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(ValueError, match="not valid XML"):
        RobotTree("<robot")


# ----------------------------------------------------------------------------- the wiring
def test_the_scenario_section_is_off_by_default_and_validated(tmp_path):
    plain = load_scenario(SMALL, check_gain_files=False)
    assert (plain.visualization.enabled, plain.visualization.rate) == (False, 30.0)
    assert plain.visualization_topics() == [] and "/tf" not in dict(plain.topics())
    on = plain.with_overrides(visualize=True)
    assert on.visualization.enabled and not plain.visualization.enabled
    topics = dict(on.topics())
    assert topics["/tf"] == "tf2_msgs/msg/TFMessage"
    assert topics["/formation/markers"] == "visualization_msgs/msg/MarkerArray"
    assert topics["/team2/follower1/joint_states"] == "sensor_msgs/msg/JointState"
    assert topics["/team1/leader/robot_description"] == "std_msgs/msg/String"
    assert len(topics) == len(dict(plain.topics())) + 2 + 2 * 6
    for vis, match in (({"enabled": "yes"}, "visualization.enabled"), ({"rate": 0}, "visualization.rate"),
                       ({"rate": 500.0}, "above the control rate"), ({"hz": 3}, "visualization: unknown key 'hz'")):
        with pytest.raises(ScenarioError, match=match):
            _scenario(tmp_path, **vis)


def test_the_node_set_adds_the_visualizer_and_the_simulator_waits_for_it(sc):
    from hybrid_team_sim.node_set import node_set, state_readers
    plain = load_scenario(SMALL, check_gain_files=False)
    assert "visualizer" not in [n.executable for n in node_set(plain, "s.yaml", "r.mcap")]
    assert state_readers(plain, True) == "2" and state_readers(sc, True) == "3" and state_readers(sc, False) == "2"
    nodes = {n.executable: n for n in node_set(sc, "s.yaml", "r.mcap", run_id=7)}
    v = nodes["visualizer"]
    assert (v.package, v.name, v.namespace, v.module) == ("hybrid_team_sim", "visualizer", "/",
                                                          "hybrid_team_sim.nodes.visualizer")
    assert v.parameters == {"scenario": "s.yaml", "readers": 1, "run_id": 7}
    assert nodes["plant_simulator"].parameters["expected_readers"] == "3"
    assert node_set(sc, "s.yaml", None)[1].parameters["readers"] == 0


def test_per_team_state_readers_count_the_visualizer(tmp_path):
    from hybrid_team_sim.node_set import state_readers
    sc_ = _scenario(tmp_path, enabled=True)
    cfg = yaml.safe_load(sc_.path.read_text())
    cfg["processes"] = {"topics": "per_team", "agents_per_process": 3}
    p = tmp_path / "team.yaml"
    p.write_text(yaml.safe_dump(cfg))
    team = load_scenario(p, check_gain_files=False)
    assert state_readers(team, True) == "1=3,2=3"


def test_the_recorder_records_the_visualizer_topics_with_their_stamps_and_qos(sc):
    from hybrid_team_sim.nodes import recorder as recorder_node
    from hybrid_team_sim.recording.mcap_writer import default_qos_yaml
    from hybrid_team_sim.recording.recorder import _raw_stamp_ns, stamp_offset, topic_type
    specs = recorder_node.select_topics(teams=[1, 2], visualized=sc)
    assert set(sc.visualization_topics()) <= set(specs) and len(specs) == len(set(specs))
    assert recorder_node.select_topics(scenario=sc) == sc.topics()
    plain = load_scenario(SMALL, check_gain_files=False)
    assert not any(t == "/tf" for t, _ in recorder_node.select_topics(scenario=plain))
    for topic, typ in sc.visualization_topics():
        assert topic_type(topic) == typ
    assert (stamp_offset("tf2_msgs/msg/TFMessage"), stamp_offset("visualization_msgs/msg/MarkerArray"),
            stamp_offset("sensor_msgs/msg/JointState"), stamp_offset("rosgraph_msgs/msg/Clock"),
            stamp_offset("std_msgs/msg/String")) == (8, 8, 4, 4, None)
    viz = Visualizer.from_scenario(sc)
    (_, tf), *_ = _feed(viz, _states(sc, 30))[-8:]
    raw = cdr.encode(tf, pad=True)
    s = tf.transforms[0].header.stamp
    assert _raw_stamp_ns(raw, 8) == s.sec * 10 ** 9 + s.nanosec
    assert _raw_stamp_ns(cdr.encode(viz.m.TFMessage(transforms=[]), pad=True), 8) is None
    assert "durability: transient_local" in default_qos_yaml("/team1/leader/robot_description")
    assert "durability: volatile" in default_qos_yaml("/tf")
    assert to_dict(tf)["transforms"][0]["header"]["frame_id"] == "world"


def test_replay_serves_a_latched_topic_cut_by_the_window_first():
    from hybrid_team_sim.recording.replay import ReplaySchedule, qos_from_yaml
    msgs = [("/a/robot_description", "std_msgs/msg/String", 5, {"data": "x"}),
            ("/tf", "tf2_msgs/msg/TFMessage", 10, {"transforms": []}),
            ("/a/robot_description", "std_msgs/msg/String", 15, {"data": "y"}),
            ("/tf", "tf2_msgs/msg/TFMessage", 2_000_000_010, {"transforms": []})]
    s = ReplaySchedule(msgs, start=1.0, bag_start_ns=0, latched=["/a/robot_description"])
    assert [(e.topic, e.message, e.offset_s) for e in s.entries] == [
        ("/a/robot_description", {"data": "y"}, 0.0), ("/tf", {"transforms": []}, pytest.approx(1.0))]
    assert [e.topic for e in ReplaySchedule(msgs, start=1.0, bag_start_ns=0).entries] == ["/tf"]
    assert qos_from_yaml("", "/a/robot_description").durability == "transient_local"


def test_the_launch_file_starts_the_visualizer_of_an_enabled_scenario(tmp_path):
    from test_launch_files import LAUNCH_DIR, _console_scripts, _run_launch_file
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str(REPO / "design" / "gains")
    cfg["visualization"] = {"enabled": True, "rate": 20.0}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(cfg))
    got = _run_launch_file(LAUNCH_DIR / "scenario.launch.py", {"scenario": str(p), "record": str(tmp_path / "r.mcap")})
    assert got["heavy"] == []
    vis = [n for n in got["nodes"] if n["executable"] == "visualizer"]
    assert len(vis) == 1 and vis[0]["package"] == "hybrid_team_sim" and "visualizer" in _console_scripts("hybrid_team_sim")
    assert vis[0]["parameters"][0]["readers"] == 1
