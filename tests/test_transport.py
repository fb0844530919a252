"""Transport layer: generated DDS types, the node wrapper across OS processes, and the wire format
seen by a raw Cyclone DDS participant that knows nothing of our code (rmw_cyclonedds_cpp's
conventions: `rt/` topics, `pkg::msg::dds_::Name_` types, plain little-endian CDR).

Every networked test uses its own ROS_DOMAIN_ID in 100..200 (conftest.fresh_domain_id) and ROS_LOCALHOST_ONLY=1.
"""

import json
import os
import random
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.idl.annotations import final

from hybrid_team_control.transport import idl, msg_defs, node as node_mod, qos
from hybrid_team_control.transport import (BackendUnavailable, create_node, from_dict,
                                           message_type, select_backend, to_dict)
from conftest import fresh_domain_id

MSG_DIR = Path(__file__).resolve().parents[1] / "ros_ws" / "src" / "hybrid_team_msgs" / "msg"
OUR_TYPES = sorted(f"hybrid_team_msgs/msg/{p.stem}" for p in MSG_DIR.glob("*.msg"))
TOPIC = "/team1/leader/state"


# --------------------------------------------------------------------------------------------
# (a) generated types

def test_dds_type_names_and_final_cdr():
    names = {t: message_type(t).__idl_typename__ for t in OUR_TYPES}
    assert names["hybrid_team_msgs/msg/AgentState"] == "hybrid_team_msgs::msg::dds_::AgentState_"
    assert message_type("std_msgs/Header").__idl_typename__ == "std_msgs::msg::dds_::Header_"
    assert message_type("builtin_interfaces/Time").__idl_typename__ == "builtin_interfaces::msg::dds_::Time_"
    assert message_type("rosgraph_msgs/Clock").__idl_typename__ == "rosgraph_msgs::msg::dds_::Clock_"
    for t in OUR_TYPES + ["rosgraph_msgs/msg/Clock"]:
        cls = message_type(t)
        assert cls.__idl_annotations__["extensibility"] == "final"
        assert cls.__idl__.keyless and cls.__idl__.default_version == 1       # XCDR1 = ROS 2 CDR
        assert cls().serialize()[:4] == b"\x00\x01\x00\x00"                   # CDR_LE, no DHEADER
    assert message_type("hybrid_team_msgs/AgentState") is message_type("hybrid_team_msgs/msg/AgentState")


def test_constants_and_defaults():
    A = message_type("hybrid_team_msgs/AgentState")
    assert (A.ROLE_LEADER, A.ROLE_FOLLOWER) == (0, 1)
    m = A(agent_id="x")
    assert (m.agent_id, m.team, m.index, m.role, m.step, m.state) == ("x", 0, 0, 0, 0, [])
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (0, 0, "")
    assert A().state is not A().state and A().header is not A().header       # no shared defaults
    F = message_type("hybrid_team_msgs/FormationReference")()
    assert F.offsets == [] and F.r01 == []


def _sample(type_name: str, rng: random.Random):
    """A message with every field set to a non-default value, from the .msg layout."""
    mdef = msg_defs.load(type_name)
    values = {}
    for f in mdef.fields:
        def one():
            if not f.is_primitive:
                return _sample(f.type, rng)
            if f.type.startswith("float"):
                return rng.uniform(-1e3, 1e3)
            if f.type == "string":
                return f"{f.name}-{rng.randint(0, 999)}"
            if f.type == "bool":
                return True
            bits = {"byte": 8, "char": 8}.get(f.type) or int(f.type.lstrip("uint"))
            return rng.randint(1, 2 ** (bits - 1) - 1)
        values[f.name] = [one() for _ in range(f.array_size or rng.randint(1, 13))] if f.is_array else one()
    return message_type(type_name)(**values)


@pytest.mark.parametrize("type_name", OUR_TYPES)
def test_round_trip_every_message(type_name):
    rng = random.Random(type_name)
    cls = message_type(type_name)
    msg = _sample(type_name, rng)
    data = msg.serialize()
    assert cls.deserialize(data) == msg
    d = to_dict(msg)
    json.dumps(d)                                   # plain values only
    assert from_dict(type_name, d) == msg
    assert to_dict(from_dict(type_name, json.loads(json.dumps(d)))) == d


def test_to_dict_accepts_array_likes():
    import array
    A = message_type("hybrid_team_msgs/AgentState")
    m = A(state=array.array("d", [1.0, 2.0]))       # rosidl gives array.array for float64[]
    assert to_dict(m, "hybrid_team_msgs/msg/AgentState")["state"] == [1.0, 2.0]


# --------------------------------------------------------------------------------------------
# Child processes (our wrapper, DDS backend)

CHILD = r"""
import json, sys, time
from hybrid_team_control.transport import create_node, qos
mode = sys.argv[1]
node = create_node("child_" + mode, args=[])
S, F = "hybrid_team_msgs/msg/AgentState", "hybrid_team_msgs/msg/FormationReference"
if mode == "pub":                      # publish AgentState every 20 ms until killed
    State = node.message_type(S)
    pub = node.create_publisher(S, sys.argv[2], qos.STATE)
    msg = State(agent_id="team1/leader", run_id=123456789, team=1, index=0, role=State.ROLE_LEADER,
                state=[0.5 * i - 1.0 for i in range(6)])
    msg.header.frame_id = "world"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345678901
    end = time.monotonic() + 25
    while time.monotonic() < end:
        if pub.matched_count():
            msg.step += 1
            pub.publish(msg)
        node.spin_once(0.02)
elif mode == "sub":                    # print the first N AgentStates as JSON lines
    from hybrid_team_control.transport import to_dict
    n, got = int(sys.argv[3]), []
    node.create_subscription(S, sys.argv[2], lambda m: got.append(to_dict(m)), qos.STATE)
    node.wait_for(lambda: len(got) >= n, 15)
    for d in got[:n]:
        print(json.dumps(d), flush=True)
elif mode == "latched_pub":            # one FormationReference, transient local, then stay alive
    Ref = node.message_type(F)
    Off = node.message_type("hybrid_team_msgs/msg/AgentOffset")
    pub = node.create_publisher(F, "/formation/reference", qos.LATCHED)
    pub.publish(Ref(r01=[float(i) for i in range(9)], offsets=[Off(agent_id="team1/follower1", offset=[1.5] * 9)]))
    print("published", flush=True)
    node.wait_for(lambda: False, 20)
elif mode == "late_sub":               # a latched reader joining after the publication
    latched = []
    a = node.create_subscription(F, "/formation/reference", latched.append, qos.LATCHED)
    node.wait_for(lambda: latched, 10)
    node.spin_once(0.3)
    print(json.dumps({"latched": [list(m.r01) for m in latched], "matched": a.matched_count(),
                      "offsets": [o.agent_id for m in latched for o in m.offsets]}), flush=True)
"""


def _child(*args, env_extra=None) -> subprocess.Popen:
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.Popen([sys.executable, "-c", CHILD, *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _finish(p: subprocess.Popen, timeout=20):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return out, err


def _stop(p: subprocess.Popen):
    if p.poll() is None:
        p.terminate()
    return _finish(p, 5)


# --------------------------------------------------------------------------------------------
# (b) two processes; late joiner on a latched topic

def test_two_processes_exchange_agent_state(backend):
    sub = _child("sub", TOPIC, "5")
    pub = _child("pub", TOPIC)
    try:
        out, err = _finish(sub)
        assert sub.returncode == 0, err
        got = [json.loads(line) for line in out.splitlines()]
        assert len(got) == 5, err
        steps = [d["step"] for d in got]
        assert steps == list(range(steps[0], steps[0] + 5))      # reliable, in order
        d = got[0]
        assert (d["agent_id"], d["team"], d["role"]) == ("team1/leader", 1, 0)
        assert d["state"] == [0.5 * i - 1.0 for i in range(6)]
        assert d["header"] == {"stamp": {"sec": 12, "nanosec": 345678901}, "frame_id": "world"}
    finally:
        _stop(pub)


def test_late_joiner_receives_latched_reference(backend):
    pub = _child("latched_pub")
    try:
        assert pub.stdout.readline().strip() == "published", _stop(pub)[1]
        late = _child("late_sub")
        out, err = _finish(late)
        assert late.returncode == 0, err
        r = json.loads(out)
        assert r["latched"] == [[float(i) for i in range(9)]]
        assert r["offsets"] == ["team1/follower1"]
        assert r["matched"] == 1
    finally:
        _stop(pub)


# --------------------------------------------------------------------------------------------
# (c) the wire, seen by a raw Cyclone DDS participant with hand-written types

# The layout of hybrid_team_msgs/AgentState as ROS 2 generates its IDL, written by hand (not from
# our generator): a raw DDS application's view of the topic.
_RAW: list = []


@dataclass
@final
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@dataclass
@final
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_
    frame_id: str


@dataclass
@final
class AgentState_(IdlStruct, typename="hybrid_team_msgs::msg::dds_::AgentState_"):
    header: Header_
    run_id: t.uint32
    agent_id: str
    team: t.uint16
    index: t.uint16
    role: t.uint8
    step: t.uint64
    status: t.uint8
    state: t.sequence[t.float64]

    @classmethod
    def deserialize(cls, data, **kw):               # keep the serialized bytes as received
        _RAW.append(bytes(data))
        return super().deserialize(data, **kw)


def _check_agent_state_cdr_by_hand(data: bytes, s) -> None:
    """Decode the AgentState sample's CDR bytes by hand and compare with the sample `s` the raw
    reader decoded: encapsulation CDR_LE, then plain CDR aligned from byte 4."""
    assert data[:4] == b"\x00\x01\x00\x00"
    body, pos = data[4:], 0

    def take(fmt, align):
        nonlocal pos
        pos += -pos % align
        vals = struct.unpack_from("<" + fmt, body, pos)
        pos += struct.calcsize("<" + fmt)
        return vals if len(vals) > 1 else vals[0]

    def string():
        nonlocal pos
        n = take("I", 4)                               # length includes the NUL
        text = body[pos:pos + n]
        pos += n
        assert text.endswith(b"\0")
        return text[:-1].decode()

    assert take("iI", 4) == (12, 345678901)            # header.stamp sec, nanosec
    assert string() == "world"                          # header.frame_id
    assert take("I", 4) == 123456789                    # run_id (N40)
    assert string() == "team1/leader"                   # agent_id
    assert take("H", 2) == 1 and take("H", 2) == 0      # team, index
    assert take("B", 1) == 0                            # role
    step = take("Q", 8)                                 # step: uint64, 8-aligned in XCDR1
    assert step == s.step and step >= 1
    assert take("B", 1) == 0                            # status: STATUS_INTEGRATED
    n = take("I", 4)
    assert n == 6 and list(take(f"{n}d", 8)) == [0.5 * i - 1.0 for i in range(6)]
    assert len(body) - pos < 4                          # only padding to 4 bytes remains


def test_raw_dds_reader_sees_ros2_names_and_cdr(domain):
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    raw = _RAW
    raw.clear()

    # rmw_cyclonedds_cpp's localhost-only discovery settings, written out here on purpose
    config = ("<CycloneDDS><Domain><General><AllowMulticast>false</AllowMulticast></General>"
              "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32"
              "</MaxAutoParticipantIndex><Peers><Peer address=\"localhost\"/></Peers></Discovery>"
              "</Domain></CycloneDDS>")
    dom = Domain(domain, config)
    dp = DomainParticipant(domain)
    pub = _child("pub", TOPIC)
    try:
        builtin = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
        reader = DataReader(dp, Topic(dp, "rt/team1/leader/state", AgentState_), qos=Qos(
            Policy.Reliability.Reliable(duration(infinite=True)), Policy.History.KeepLast(10),
            Policy.DataRepresentation(use_cdrv0_representation=True)))
        endpoints, samples, end = {}, [], time.monotonic() + 15
        while time.monotonic() < end and not (samples and "rt" + TOPIC in endpoints):
            for ep in builtin.take(N=50):
                if getattr(ep, "topic_name", None):
                    endpoints[ep.topic_name] = ep
            samples += [s for s in reader.take(N=10) if isinstance(s, AgentState_)]
            time.sleep(0.02)
        assert samples, f"nothing received; publisher stderr: {_stop(pub)[1]}"

        ep = endpoints["rt/team1/leader/state"]
        assert ep.type_name == "hybrid_team_msgs::msg::dds_::AgentState_"
        assert ep.qos[Policy.Reliability.Reliable] == Policy.Reliability.Reliable(duration(infinite=True))
        assert ep.qos[Policy.History.KeepLast] == Policy.History.KeepLast(10)
        assert ep.qos[Policy.Durability.Volatile] == Policy.Durability.Volatile
        assert ep.qos[Policy.DataRepresentation] == Policy.DataRepresentation(use_cdrv0_representation=True)
        assert not any(n.startswith("team1") or n == TOPIC for n in endpoints)   # always the rt/ form

        s = samples[0]
        assert (s.run_id, s.agent_id, s.team, s.index, s.role) == (123456789, "team1/leader", 1, 0, 0)
        assert s.header.frame_id == "world" and s.state == [0.5 * i - 1.0 for i in range(6)]

        _check_agent_state_cdr_by_hand(raw[0], s)
    finally:
        _stop(pub)
        for e in (dp, dom):
            e.__del__()


# --------------------------------------------------------------------------------------------
# (d) backend selection

@pytest.fixture
def no_rclpy(monkeypatch):
    monkeypatch.setitem(sys.modules, "rclpy", None)        # import rclpy -> ImportError
    monkeypatch.setattr(node_mod, "_rclpy_error", [])
    monkeypatch.delenv(node_mod.ENV_BACKEND, raising=False)


def test_backend_auto_falls_back_to_dds(no_rclpy):
    assert select_backend() == "dds"
    assert select_backend("dds") == "dds"


def test_forced_rclpy_without_rclpy_is_a_clear_error(no_rclpy, monkeypatch):
    with pytest.raises(BackendUnavailable, match=r"'rclpy' was requested \(backend argument\).*"
                                                  r"cannot be imported.*HYBRID_TEAM_BACKEND=dds"):
        create_node("n", backend="rclpy")
    monkeypatch.setenv(node_mod.ENV_BACKEND, "rclpy")
    with pytest.raises(BackendUnavailable, match="HYBRID_TEAM_BACKEND"):
        create_node("n")
    monkeypatch.setenv(node_mod.ENV_BACKEND, "dds")
    assert select_backend() == "dds"
    monkeypatch.setenv(node_mod.ENV_BACKEND, "zenoh")
    with pytest.raises(ValueError, match="unknown transport backend 'zenoh'"):
        select_backend()


def test_rclpy_not_imported_by_the_dds_path():
    code = ("import sys; from hybrid_team_control.transport import create_node; "
            "n = create_node('x', backend='dds', args=[]); n.destroy(); "
            "print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30,
                         env=dict(os.environ, ROS_LOCALHOST_ONLY="1",
                                  ROS_DOMAIN_ID=str(fresh_domain_id())))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------------------------
# (e) domain isolation; in-process behaviour of the DDS node

def test_domain_isolation(backend):
    pub = _child("pub", TOPIC)
    try:
        same = create_node("same", args=[])
        other = create_node("other", args=[], domain_id=fresh_domain_id())
        got_same, got_other = [], []
        s1 = same.create_subscription("hybrid_team_msgs/AgentState", TOPIC, got_same.append)
        s2 = other.create_subscription("hybrid_team_msgs/AgentState", TOPIC, got_other.append)
        assert same.wait_for(lambda: len(got_same) >= 3, 15), _stop(pub)[1]
        other.spin_once(0.2)
        assert not got_other and s2.matched_count() == 0 and s1.matched_count() == 1
        same.destroy()
        other.destroy()
    finally:
        _stop(pub)


def test_a_domain_held_by_a_raw_participant_is_a_clear_error(domain):
    """A raw cyclonedds participant already holds the domain in this process: the wrapper cannot
    create it again with the discovery settings, and says so (not the 32-participant hint)."""
    from cyclonedds.domain import DomainParticipant
    dp = DomainParticipant(domain)
    try:
        with pytest.raises(RuntimeError, match=f"cannot join DDS domain {domain}: .*created outside this wrapper"):
            create_node("late", args=[])
    finally:
        dp.__del__()                     # cyclonedds deletes the entity here; the domain goes with it
    node = create_node("after", args=[])  # the domain is free again
    node.destroy()


def test_composition_timers_names_and_parameters(backend):
    a = create_node("ctrl", namespace="team1", args=["prog", "--ros-args", "-p", "gain:=2.5", "-p", "n:=3",
                                                     "-p", "flag:=true", "-p", "undeclared:=1",
                                                     "-r", "other:__ns:=/x"],
                    parameters={"gain": 1.0, "agent_id": "team1/follower1", "n": 0, "flag": False})
    b = create_node("sim", args=[])
    try:
        assert a.backend == b.backend == backend
        if backend == "dds":
            assert a._domain is b._domain                   # one participant per process
        else:
            import rclpy.node
            assert isinstance(a, rclpy.node.Node)           # a real rclpy node
            assert a.get_parameter("gain").value == 2.5     # rclpy's own parameter API agrees
        assert (a.name, a.namespace, a.fully_qualified_name) == ("ctrl", "/team1", "/team1/ctrl")
        assert a.param("gain") == 2.5 and a.param("n") == 3 and a.param("flag") is True
        assert a.param("agent_id") == "team1/follower1"
        with pytest.raises(KeyError, match="'undeclared' was not declared"):
            a.param("undeclared")                           # an override does not declare
        assert a.resolve_topic("state") == "/team1/state"
        assert a.resolve_topic("~/diag") == "/team1/ctrl/diag"
        assert a.resolve_topic("/clock") == "/clock"
        with pytest.raises(ValueError):
            a.resolve_topic("bad//name")

        got, ticks = [], []
        a.create_subscription("rosgraph_msgs/Clock", "/clock", got.append, qos.CLOCK)
        pub = b.create_publisher("rosgraph_msgs/Clock", "/clock", qos.CLOCK_PUBLISHER)
        assert b.wait_for(lambda: pub.matched_count() == 1, 5)
        Clock = b.message_type("rosgraph_msgs/Clock")
        pub.publish(Clock(clock=b.message_type("builtin_interfaces/Time")(sec=3, nanosec=4)))
        assert a.wait_for(lambda: got, 5) and got[0].clock.sec == 3

        timer = a.create_timer(0.01, lambda: ticks.append(time.monotonic()))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.25:
            a.spin_once(0.1)
        assert 10 <= len(ticks) <= 26                      # 10 ms timer over 0.25 s
        timer.cancel()
        t0 = time.monotonic()
        assert a.spin_once(0.05) == 0 and time.monotonic() - t0 >= 0.045
    finally:
        a.destroy()
        b.destroy()
        node_mod.shutdown()
    if backend == "dds":
        assert node_mod._Domain._all.get(node_mod.domain_id_from_env()) is None


@pytest.mark.parametrize("override, error", [("n:=2.5", "is a float, but the parameter is a int"),
                                              ("name:=3", "is a int, but the parameter is a str"),
                                              ("flag:=1", "is a int, but the parameter is a bool")])
def test_a_wrong_typed_parameter_override_is_refused(backend, override, error):
    """As rclpy refuses it (InvalidParameterTypeException), with the parameter named."""
    with pytest.raises(ValueError, match=f"parameter '{override.split(':')[0]}'"):
        create_node("typed", args=["prog", "--ros-args", "-p", override],
                    parameters={"n": 1, "name": "x", "flag": False})
    node_mod.shutdown()
    if backend == "dds":     # our message; rclpy's own follows ours there
        with pytest.raises(ValueError, match=error):
            create_node("typed", args=["prog", "--ros-args", "-p", override],
                        parameters={"n": 1, "name": "x", "flag": False})




def test_discovery_config_follows_rmw_cyclonedds():
    f = node_mod.discovery_config
    assert f({}) is None                                               # SUBNET default: untouched
    lo = f({"ROS_LOCALHOST_ONLY": "1", "ROS_STATIC_PEERS": "10.0.0.9", "CYCLONEDDS_URI": "file:///u.xml"})
    assert "<AllowMulticast>false</AllowMulticast>" in lo and '<Peer address="localhost"/>' in lo
    assert "10.0.0.9" not in lo and lo.endswith(",file:///u.xml")      # user config kept, last
    assert f({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}) == f({"ROS_LOCALHOST_ONLY": "1"})
    assert '<Peer address="10.0.0.9"/>' in f({"ROS_STATIC_PEERS": "10.0.0.9"})
    assert "<Tag>ros_discovery_off_" in f({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"})
    assert f({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"}) is None
    assert node_mod.domain_id_from_env({"ROS_DOMAIN_ID": "42"}) == 42
    with pytest.raises(ValueError):
        node_mod.domain_id_from_env({"ROS_DOMAIN_ID": "300"})


def test_ros_args_params_file_and_remaps(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    rate: 100\n    gains: {kp: 1.0}\n"
                 "/team2/ctrl:\n  ros__parameters:\n    rate: 50\n")
    argv = ["prog", "--ros-args", "--params-file", str(f), "-r", "__ns:=/team2", "-p", "x:=true",
            "--", "--not-ros", "-p", "ignored:=1"]
    name, ns, params = node_mod.parse_ros_args(argv, "ctrl", "")
    assert (name, ns) == ("ctrl", "/team2")
    assert params == {"rate": 50, "gains.kp": 1.0, "x": True}
