"""`hybrid-team view` (issue 17 item 5): the Foxglove WebSocket bridge, hybrid_team_sim.foxglove_bridge.

The channel table (MCAP's ros2msg profile: the concatenated .msg text, CDR messages) and the
default topics of a scenario; a port in use is one line, no traceback. On each backend: the bridge
as its own process on a fresh domain, a TFMessage published on /tf by this process, a WebSocket
client (foxglove.websocket.v1) that subscribes, receives it and decodes its CDR to the published
values; a robot description published once (transient local) before the bridge started reaches
that client and, re-sent by the bridge, a second client that subscribes later.
"""
from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hybrid_team_control.transport import cdr, msg_defs
from hybrid_team_sim import foxglove_bridge as fb

REPO = Path(__file__).resolve().parents[1]
SMALL = REPO / "tests" / "data" / "scenario_small.yaml"
T_TF, T_STRING = "tf2_msgs/msg/TFMessage", "std_msgs/msg/String"
DESC = "/team1/leader/robot_description"
MESSAGE_DATA = struct.Struct("<BIQ")          # opcode 1, subscription id, receive time (ns)


def _have(type_name: str) -> bool:
    try:
        msg_defs.load(type_name)
        return True
    except ValueError:
        return False


def test_channel_table_is_the_ros2msg_profile():
    (ch,) = fb.channel_table([("/chatter", "std_msgs/String")])
    assert ch == {"topic": "/chatter", "encoding": "cdr", "schemaName": T_STRING, "schemaEncoding": "ros2msg",
                  "schema": msg_defs.schema_text(T_STRING)}
    if _have(T_TF):
        (tf,) = fb.channel_table([("/tf", T_TF)])
        assert tf["schemaName"] == T_TF and "\nMSG: geometry_msgs/TransformStamped\n" in tf["schema"]
    with pytest.raises(fb.ViewError, match="listed twice"):
        fb.channel_table([("/a", T_STRING), ("/a", T_STRING)])
    with pytest.raises(fb.ViewError, match="no X.msg"):
        fb.channel_table([("/a", "nope_msgs/msg/X")])


def test_topics_of_a_scenario_and_of_the_command_line():
    assert fb.default_topics() == [("/tf", T_TF), ("/formation/markers", "visualization_msgs/msg/MarkerArray")]
    topics = dict(fb.default_topics(SMALL))
    for aid in ("team1/leader", "team1/follower2", "team2/follower1"):
        assert topics[f"/{aid}/joint_states"] == "sensor_msgs/msg/JointState"
        assert topics[f"/{aid}/robot_description"] == T_STRING
        assert topics[f"/{aid}/state"] == "hybrid_team_msgs/msg/AgentState"
    assert len(topics) == 2 + 3 * 6
    assert fb.is_latched(DESC) and not fb.is_latched("/tf")
    assert fb.reader_qos(DESC).durability == "transient_local"
    assert fb.reader_qos("/tf").reliability == "best_effort"
    assert fb.parse_topic("/tf") == ("/tf", T_TF)
    assert fb.parse_topic("/x:std_msgs/msg/String") == ("/x", T_STRING)
    with pytest.raises(fb.ViewError, match="unknown type"):
        fb.parse_topic("/nope")


def test_a_port_in_use_is_one_clear_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "hybrid_team_sim.foxglove_bridge", "--port", str(port),
                            "--topics", "/tf", "--duration", "5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r
    assert f"hybrid-team view: error: port {port} on 127.0.0.1 is in use" in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


# ----------------------------------------------------------------------------- live, per backend
def _start_bridge(backend: str, dom: int, topics) -> tuple:
    """(process, its output lines so far, port) once it printed READY."""
    proc = subprocess.Popen([sys.executable, "-m", "hybrid_team_sim.foxglove_bridge", "--port", "0",
                             "--backend", backend, "--domain-id", str(dom), "--duration", "180",
                             "--topics", *topics], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "ROS_DOMAIN_ID": str(dom)})
    lines = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    end = time.monotonic() + 90
    while time.monotonic() < end and proc.poll() is None:
        ready = [ln for ln in lines if ln.startswith("READY foxglove_bridge")]
        if ready:
            return proc, lines, int(re.search(r"ws://127\.0\.0\.1:(\d+)", ready[0])[1])
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"the bridge did not get ready (exit {proc.poll()}): {''.join(lines)[-3000:]}")


async def _receive(port: int, topics, timeout: float = 60.0) -> tuple:
    """Connect, subscribe to `topics`, return (server info, channels by topic, topic -> the first
    (receive time, payload) of each)."""
    from websockets.asyncio.client import connect
    async with connect(f"ws://127.0.0.1:{port}", subprotocols=[fb.SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == fb.SUBPROTOCOL
        info = json.loads(await ws.recv())
        adv = json.loads(await ws.recv())
        assert (info["op"], adv["op"]) == ("serverInfo", "advertise")
        chans = {c["topic"]: c for c in adv["channels"]}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 10 + i, "channelId": chans[t]["id"]} for i, t in enumerate(topics)]}))
        got, end = {}, time.monotonic() + timeout
        while len(got) < len(topics):
            m = await asyncio.wait_for(ws.recv(), max(0.1, end - time.monotonic()))
            assert isinstance(m, bytes), m                    # a status message would be text
            op, sub, t = MESSAGE_DATA.unpack_from(m)
            assert op == 1
            got.setdefault(topics[sub - 10], (t, m[MESSAGE_DATA.size:]))
        return info, chans, got


def _tf_message():
    return cdr.from_mapping(T_TF, {"transforms": [{
        "header": {"stamp": {"sec": 12, "nanosec": 340000000}, "frame_id": "world"},
        "child_frame_id": "team1/follower1/base_link",
        "transform": {"translation": {"x": 1.25, "y": -2.5, "z": 0.0},
                      "rotation": {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8}}}]})


def _in_thread(coro) -> dict:
    out = {}

    def run():
        try:
            out["value"] = asyncio.run(coro)
        except BaseException as exc:          # noqa: BLE001 - re-raised by the test
            out["error"] = exc
    th = threading.Thread(target=run, daemon=True)
    th.start()
    out["thread"] = th
    return out


def _stop(proc, lines) -> dict:
    """SIGTERM the bridge; its stats line."""
    proc.send_signal(signal.SIGTERM)
    proc.wait(30)
    end = time.monotonic() + 5
    while time.monotonic() < end and not any(ln.startswith("foxglove_bridge: ") for ln in lines):
        time.sleep(0.05)                          # the reader thread's last lines
    assert proc.returncode == 0, "".join(lines)[-3000:]
    (stats,) = [ln for ln in lines if ln.startswith("foxglove_bridge: ")]
    return json.loads(stats[len("foxglove_bridge: "):])


@pytest.mark.skipif(not _have(T_TF), reason="tf2_msgs/msg/TFMessage is not built in this environment "
                                           "(ros_ws/tools/build_msgs.sh builds it): no /tf to serve")
def test_a_client_receives_tf_and_a_late_robot_description(backend):
    from hybrid_team_control.transport import qos
    from hybrid_team_control.transport.node import create_node, shutdown
    dom = int(os.environ["ROS_DOMAIN_ID"])
    node = create_node("view_test", domain_id=dom)
    proc = None
    try:
        tf_pub = node.create_publisher(T_TF, "/tf", qos.STATE)
        desc_pub = node.create_publisher(T_STRING, DESC, qos.LATCHED)
        desc_pub.publish(cdr.from_mapping(T_STRING, {"data": '<robot name="team1/leader"/>'}))
        proc, lines, port = _start_bridge(backend, dom, ["/tf", DESC])
        t0 = time.time_ns()
        first = _in_thread(_receive(port, ["/tf", DESC]))
        while first["thread"].is_alive():           # best effort: publish until one arrives
            tf_pub.publish(_tf_message())
            node.spin_once(0.1)
        assert "error" not in first, (first["error"], "".join(lines)[-3000:])
        info, chans, got = first["value"]
        late = _in_thread(_receive(port, [DESC], timeout=20.0))
        late["thread"].join(30)
        assert "error" not in late, (late["error"], "".join(lines)[-3000:])
        stats = _stop(proc, lines)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        node.destroy()
        shutdown()
    assert chans["/tf"]["schemaName"] == T_TF and chans["/tf"]["schemaEncoding"] == "ros2msg"
    assert chans["/tf"]["encoding"] == "cdr" and chans["/tf"]["schema"] == msg_defs.schema_text(T_TF)
    t, payload = got["/tf"]
    assert t0 <= t <= time.time_ns()                          # the bridge's receive time
    (tr,) = cdr.codec(T_TF).decode(payload).transforms
    assert (tr.header.frame_id, tr.child_frame_id) == ("world", "team1/follower1/base_link")
    assert (tr.header.stamp.sec, tr.header.stamp.nanosec) == (12, 340000000)
    v, q = tr.transform.translation, tr.transform.rotation
    assert (v.x, v.y, v.z, q.x, q.y, q.z, q.w) == (1.25, -2.5, 0.0, 0.0, 0.0, 0.6, 0.8)
    for _, data in (got[DESC], late["value"][2][DESC]):
        assert cdr.codec(T_STRING).decode(data).data == '<robot name="team1/leader"/>'
    assert stats["received"][DESC] == 1 and stats["received"]["/tf"] >= 1 and stats["dropped"] == 0
    assert info["name"] == "hybrid-team view"
