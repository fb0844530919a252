"""The visualizer in a launched node set (issue 17), on each backend: the reduced scenario (with two
obstacles) recorded with `visualization.enabled`, malformed states injected during the run, read
back with rosbags (not our reader); then the recording replayed with --clock to a subscriber.

Checked: the run and the recording complete (the visualizer's PUBLISHED counts against the
recorder's); one tick per 1/30 s of simulated time; every follower's world -> base_link transform
equals its recorded AgentState pose to 1e-9 at the same stamp and the leaders' base_link the
tractor point; joint_states carry the states' q; the markers carry the scenario's obstacles; the
robot descriptions are recorded once each, transient local; the injected states are counted, not
fatal; replay --clock --start republishes /tf and serves the robot description (played first, as
the window cut it) to a late subscriber.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from conftest import fresh_domain_id
from hybrid_team_sim.launcher import launch

REPO = Path(__file__).resolve().parents[1]
SMALL = REPO / "tests" / "data" / "scenario_small.yaml"
OBSTACLES = [{"center": [20.0, 20.0], "radius": 0.4}, {"center": [-15.0, 3.0], "radius": 0.25}]
DURATION = 4.0
pytestmark = pytest.mark.slow


def _read(path: Path) -> tuple:
    """(topic -> decoded messages, topic -> (log times, offered QoS)) via rosbags."""
    out, meta = {}, {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
            meta.setdefault(conn.topic, ([], conn.ext.offered_qos_profiles))[0].append(t)
    return out, meta


def _inject(dom: int) -> None:
    """Once the run is past 1 s: a NaN and a short state on /team1/follower1/state (of this run)."""
    from hybrid_team_control.runtime.messages import T_STATE, Factory
    from hybrid_team_control.transport.node import create_node, shutdown
    node = create_node("injector", domain_id=dom)
    try:
        f = Factory(node)
        pub = node.create_publisher(T_STATE, "/team1/follower1/state")
        seen, run = [], []
        node.create_subscription("rosgraph_msgs/msg/Clock", "/clock", lambda m: seen.append(m.clock.sec))
        node.create_subscription(T_STATE, "/team1/leader/state", lambda m: run.append(int(m.run_id)))
        assert node.wait_for(lambda: seen and seen[-1] >= 1 and run, 180.0)
        for bad in ([float("nan")] * 27, [0.0] * 5):
            pub.publish(f.State(header=f.header(1.0), run_id=run[-1], agent_id="team1/follower1", team=1,
                                index=1, role=1, step=10 ** 6, state=bad))
        node.wait_for_acks(2.0)
    finally:
        node.destroy()
        shutdown()


@pytest.fixture(scope="module")
def vis_run(tmp_path_factory, module_backend):
    d = tmp_path_factory.mktemp("visrun")
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["gains"]["dir"] = str((REPO / "design" / "gains").resolve())
    cfg["duration"] = DURATION
    cfg["formation"]["obstacles"] = OBSTACLES
    scen = d / "scenario.yaml"
    scen.write_text(yaml.safe_dump(cfg, sort_keys=False))
    bag, dom, res = d / "vis.mcap", fresh_domain_id(), {}
    th = threading.Thread(target=lambda: res.update(launch(
        scen, record=str(bag), domain_id=dom, localhost=True, log=lambda m: None, backend=module_backend,
        visualize=True)))
    th.start()
    _inject(dom)
    th.join(300)
    assert not th.is_alive()
    msgs, meta = _read(bag)
    return res, bag, msgs, meta


def _states(msgs) -> dict:
    """(agent id, stamp ns) -> state of every well-formed recorded AgentState."""
    out = {}
    for topic, lst in msgs.items():
        if topic.endswith("/state"):
            for m in lst:
                x = np.asarray(m.state, dtype=float)
                if x.size in (6, 27) and np.all(np.isfinite(x)):
                    out.setdefault((m.agent_id, m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec), x)
    return out


def _ns(stamp) -> int:
    return stamp.sec * 10 ** 9 + stamp.nanosec


def test_the_run_and_its_recording_are_complete(vis_run):
    res, _, msgs, _ = vis_run
    s = res["summary"]
    assert s["completed"] and res["died"] == [] and res["exit_codes"]["visualizer"] == 0
    assert res["recording"]["complete"], (res["recording"], res["output_tails"].get("recorder"))
    line = [ln for ln in res["output_tails"]["visualizer"] if ln.startswith("visualizer: ")][-1]
    stats = json.loads(line[len("visualizer: "):])
    ticks = int(round(DURATION * 30)) + 1
    assert stats["ticks"] == ticks and stats["incomplete_ticks"] == 0, stats
    assert stats["dropped"] == {"non_finite": 1, "malformed": 1}, stats        # the injected two
    assert len(msgs["/tf"]) == ticks and len(msgs["/formation/markers"]) == ticks
    stamps = [_ns(m.transforms[0].header.stamp) for m in msgs["/tf"]]
    assert stamps == [math.ceil(k / 30 * 100 - 1e-9) * 10 ** 7 for k in range(ticks)]


def test_tf_base_links_equal_the_recorded_poses(vis_run):
    _, _, msgs, _ = vis_run
    states = _states(msgs)
    from hybrid_team_control.models.params import load_tractor_trailer
    dd = load_tractor_trailer().d
    checked = 0
    for tf in msgs["/tf"]:
        for tr in tf.transforms:
            if tr.header.frame_id != "world":
                continue
            aid = tr.child_frame_id[:-len("/base_link")]
            x = states[(aid, _ns(tr.header.stamp))]
            p, q = tr.transform.translation, tr.transform.rotation
            want = (x[12], x[13], x[14]) if x.size == 27 else (
                x[0] + dd * math.cos(x[2]), x[1] + dd * math.sin(x[2]), x[3])
            assert abs(p.x - want[0]) < 1e-9 and abs(p.y - want[1]) < 1e-9 and p.z == 0.0, aid
            assert abs(math.remainder(2 * math.atan2(q.z, q.w) - want[2], 2 * math.pi)) < 1e-9, aid
            checked += x.size == 27
    assert checked == 4 * len(msgs["/tf"])                      # every follower at every tick


def test_joint_states_match_the_states_q(vis_run):
    _, _, msgs, _ = vis_run
    states = _states(msgs)
    for aid in ("team1/follower1", "team2/follower2"):
        js = msgs[f"/{aid}/joint_states"]
        assert len(js) == len(msgs["/tf"]) and len(js[0].name) == 12
        for m in js:
            assert np.array_equal(m.position, states[(aid, _ns(m.header.stamp))][:12])
            assert len(m.velocity) == 12
    hitch = msgs["/team1/leader/joint_states"][-1]
    assert set(hitch.name) == {"hitch_joint", "left_wheel_joint", "right_wheel_joint"}


def test_markers_carry_the_obstacles(vis_run):
    _, _, msgs, _ = vis_run
    first = {(mk.ns, mk.id): mk for mk in msgs["/formation/markers"][0].markers}
    for k, ob in enumerate(OBSTACLES):
        mk = first[("obstacles", k)]
        assert mk.type == 3 and (mk.pose.position.x, mk.pose.position.y) == tuple(ob["center"])
        assert mk.scale.x == 2 * ob["radius"]
    assert {("reference", 1), ("reference", 2), ("formation", 1), ("planned_path", 2)} <= set(first)


def test_robot_descriptions_are_recorded_once_transient_local(vis_run):
    _, _, msgs, meta = vis_run
    for aid in ("team1/leader", "team2/follower1"):
        topic = f"/{aid}/robot_description"
        assert len(msgs[topic]) == 1 and f'name="{aid}/base_link"' in msgs[topic][0].data
        assert [q.durability.name for q in meta[topic][1]] == ["TRANSIENT_LOCAL"]


def test_replay_clock_serves_tf_and_a_cut_robot_description(vis_run, module_backend):
    from hybrid_team_control.transport import qos
    from hybrid_team_control.transport.node import create_node, shutdown
    _, bag, msgs, meta = vis_run
    dom = fresh_domain_id()          # not the run's: this process had a participant there (the injector)
    desc = "/team1/follower1/robot_description"
    tf_t = meta["/tf"][0]                    # a window that cuts the description off and keeps
    start_ns = min(tf_t) + (max(tf_t) - min(tf_t)) // 3    # 2/3 of /tf, however fast the run went
    t0 = min(min(t) for t, _ in meta.values())
    want = [m for m, t in zip(msgs["/tf"], meta["/tf"][0]) if t >= start_ns]
    node = create_node("viewer", domain_id=dom)
    got = {"tf": [], "desc": [], "late": []}
    try:
        latched = qos.QosProfile(durability="transient_local", depth=1)
        node.create_subscription("tf2_msgs/msg/TFMessage", "/tf", got["tf"].append, qos.QosProfile(depth=1000))
        node.create_subscription("std_msgs/msg/String", desc, got["desc"].append, latched)
        node.create_subscription("rosgraph_msgs/msg/Clock", "/clock", lambda m: None, qos.CLOCK)
        proc = subprocess.Popen([sys.executable, "-m", "hybrid_team_sim.nodes.replay", str(bag), "--clock",
                                 "--topics", "/tf", desc, "--start", f"{(start_ns - t0) / 1e9:.6f}",
                                 "--wait-matched", "30"], env={**os.environ, "ROS_DOMAIN_ID": str(dom)},
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if not node.wait_for(lambda: len(got["tf"]) >= 3, 60.0):
            proc.kill()
            pytest.fail(f"no /tf from the replay: {proc.communicate()[0]}")
        node.create_subscription("std_msgs/msg/String", desc, got["late"].append, latched)   # joins late
        assert node.wait_for(lambda: got["late"], 10.0)
        out, _ = proc.communicate(timeout=120)
        node.wait_for(lambda: len(got["tf"]) >= len(want), 5.0)
    finally:
        node.destroy()
        shutdown()
    assert proc.returncode == 0, out
    assert [m.data for m in got["desc"]] == [msgs[desc][0].data] == [m.data for m in got["late"]]
    assert len(got["tf"]) == len(want)
    a, b = got["tf"][0].transforms[3], want[0].transforms[3]
    assert (a.child_frame_id, a.transform.translation.x) == (b.child_frame_id, b.transform.translation.x)
