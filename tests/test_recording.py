"""Recording: MCAP writer (ROS 2 CDR, ros2msg schemas), reading back (rosbags, mcap_ros2, load_run),
crash safety (SIGKILL, torn chunks), the Recorder core and the pure replay schedule."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hybrid_team_sim.recording import mcap_writer
from hybrid_team_sim.recording.bag import BagError, bag_info, iter_messages, load_run, recover
from hybrid_team_sim.recording.mcap_writer import BagWriteError, BagWriter, CdrEncodeError
from hybrid_team_sim.recording.recorder import Recorder, run_topics
from hybrid_team_sim.recording.replay import Replayer, ReplaySchedule, qos_from_yaml

AGENTS = {"team1/leader": dict(index=0, role=0, n=6, nu=2, ne=15),
          "team1/follower1": dict(index=1, role=1, n=27, nu=12, ne=36)}
STEPS = 300
DT_NS = 10_000_000
T0 = 1_700_000_000_000_000_000
SCENARIO = "teams:\n  - leader: tractor\n    followers: 1\n"


def stamp(k):
    ns = k * DT_NS
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def hdr(k):
    return {"stamp": stamp(k), "frame_id": "world"}


def val(aidx, k, n, kind):
    return aidx * 1000.0 + k + np.arange(n) / 100.0 + {"state": 0, "torque": 0.1, "dist": 0.2,
                                                      "coup": 0.3, "err": 0.4, "ref": 0.5}[kind]


def offset(aidx, k):
    return np.full(9, (aidx + 1) * (1.0 if k < 150 else 2.0))


def write_run(path, chunk_size=16 * 1024, compression=mcap_writer.DEFAULT_COMPRESSION):
    """Synthetic 2-agent run of every run topic; diagnostics are written in reverse step order per
    block of 10 steps (load_run must sort by step). Returns the BagWriter (closed)."""
    w = BagWriter(path, chunk_size=chunk_size, compression=compression, flush_interval_s=None)
    w.add_scenario(SCENARIO)
    for topic, typ in run_topics(list(AGENTS)):
        w.add_topic(topic, typ)
    pending = []
    for k in range(STEPS):
        t = T0 + k * DT_NS
        w.write("/clock", {"clock": stamp(k)}, t)
        if k % 50 == 0:
            w.write("/formation/reference", {
                "header": hdr(k), "r01": np.arange(9.0) + k,
                "offsets": [{"agent_id": a, "offset": offset(i, k)} for i, a in enumerate(AGENTS)]},
                t + 10)
        for i, (a, d) in enumerate(AGENTS.items()):
            w.write(f"/{a}/state", {"header": hdr(k), "agent_id": a, "team": 1, "index": d["index"],
                                    "role": d["role"], "step": k, "state": val(i, k, d["n"], "state")},
                    t + 100 + i)
            w.write(f"/{a}/injected", {"header": hdr(k), "agent_id": a, "step": k,
                                       "disturbance": val(i, k, d["n"], "dist"),
                                       "coupling": val(i, k, d["n"], "coup")}, t + 200 + i)
            w.write(f"/{a}/command", {"header": hdr(k), "agent_id": a, "step": k,
                                      "torque": val(i, k, d["nu"], "torque").tolist()},
                    t + 2_000_000 + i)
            pending.append((i, a, d, k))
        if k % 10 == 9:
            for j, (i, a, d, kk) in enumerate(reversed(pending)):
                w.write(f"/{a}/diagnostics", {
                    "header": hdr(kk), "agent_id": a, "step": kk,
                    "tracking_error": val(i, kk, d["n"], "err"), "position_error": 0.01 * kk,
                    "reference_state": val(i, kk, 9, "ref"), "error_state": np.zeros(d["ne"]) + kk,
                    "feedback": -val(i, kk, d["nu"], "torque"), "compute_time_us": 12.5,
                    "dropped_inputs": kk // 100, "stale_reference_steps": 0}, t + 3_000_000 + j)
            pending = []
    w.close()
    return w


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    w = write_run(path)
    return path, w


# ------------------------------------------------------------------------------------------
# Independent readers
# ------------------------------------------------------------------------------------------
def test_rosbags_reads_the_file_with_its_own_schemas(run_file):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability
    path, w = run_file
    with AnyReader([path]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(w.message_counts)
        assert conns["/team1/follower1/state"].msgtype == "hybrid_team_msgs/msg/AgentState"
        assert {c.topic: c.msgcount for c in reader.connections} == w.message_counts
        assert reader.message_count == STEPS * (1 + 8) + STEPS // 50
        qos = conns["/formation/reference"].ext.offered_qos_profiles
        assert qos[0].durability == QosDurability.TRANSIENT_LOCAL
        assert conns["/team1/leader/state"].ext.offered_qos_profiles[0].durability == QosDurability.VOLATILE
        seen = {}
        last_t = -1
        for conn, t, raw in reader.messages():
            assert t >= last_t
            last_t = t
            assert raw[:4] == b"\x00\x01\x00\x00"
            if conn.topic in seen:
                continue
            seen[conn.topic] = reader.deserialize(raw, conn.msgtype)
            # our CDR is byte for byte what rosbags' own serializer produces
            assert reader.typestore.serialize_cdr(seen[conn.topic], conn.msgtype) == raw, conn.topic
    s = seen["/team1/follower1/state"]
    assert (s.agent_id, s.team, s.index, s.role, s.step) == ("team1/follower1", 1, 1, 1, 0)
    assert s.header.frame_id == "world" and s.header.stamp.sec == 0
    np.testing.assert_array_equal(s.state, val(1, 0, 27, "state"))
    ref = seen["/formation/reference"]
    np.testing.assert_array_equal(ref.r01, np.arange(9.0))
    assert [o.agent_id for o in ref.offsets] == list(AGENTS)
    d = seen["/team1/leader/diagnostics"]
    assert d.step == 9 and d.dropped_inputs == 0 and d.compute_time_us == 12.5
    assert seen["/clock"].clock.nanosec == 0


def test_mcap_ros2_reads_the_file(run_file):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    path, w = run_file
    with open(path, "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        summary = r.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        assert summary.statistics.chunk_count > 5          # chunked
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros_msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/team1/leader/command" and ros_msg.step == 7:
                np.testing.assert_allclose(ros_msg.torque, val(0, 7, 2, "torque"))
                assert message.publish_time == T0 + 7 * DT_NS + 2_000_000
            if channel.topic == "/team1/follower1/injected" and ros_msg.step == 3:
                np.testing.assert_allclose(ros_msg.coupling, val(1, 3, 27, "coup"))
    assert counts == w.message_counts


def test_load_run_arrays(run_file):
    path, w = run_file
    run = load_run(path)
    assert not run.truncated and run.dropped == {}
    assert list(run.agents) == ["team1/leader", "team1/follower1"]
    assert run.metadata["hybrid_team"]["scenario_yaml"] == SCENARIO
    assert run.message_counts == w.message_counts
    steps = np.arange(STEPS)
    for i, (aid, d) in enumerate(AGENTS.items()):
        a = run.agents[aid]
        assert (a.team, a.index, a.role) == (1, d["index"], "leader" if d["role"] == 0 else "follower")
        assert a.state.shape == (STEPS, d["n"]) and a.torque.shape == (STEPS, d["nu"])
        assert a.disturbance.shape == a.coupling.shape == (STEPS, d["n"])
        assert a.error_state.shape == (STEPS, d["ne"]) and a.reference_state.shape == (STEPS, 9)
        for arr in (a.state_step, a.command_step, a.diag_step, a.injected_step):
            np.testing.assert_array_equal(arr, steps)
        np.testing.assert_allclose(a.state_t, steps * 0.01, atol=1e-12)
        np.testing.assert_allclose(a.diag_t, steps * 0.01, atol=1e-12)   # sorted although written reversed
        np.testing.assert_array_equal(a.state[123], val(i, 123, d["n"], "state"))
        np.testing.assert_array_equal(a.coupling[5], val(i, 5, d["n"], "coup"))
        np.testing.assert_array_equal(a.feedback[42], -val(i, 42, d["nu"], "torque"))
        np.testing.assert_allclose(a.position_error, 0.01 * steps)
        np.testing.assert_array_equal(a.dropped_inputs, steps // 100)
        assert a.dropped_inputs.dtype == np.int64 and a.state_step.dtype == np.int64
    np.testing.assert_allclose(run.reference_t, np.arange(0, STEPS, 50) * 0.01)
    assert run.r01.shape == (STEPS // 50, 9)
    assert set(run.offsets) == set(AGENTS)
    np.testing.assert_array_equal(run.offsets["team1/follower1"][:, 0], [2, 2, 2, 4, 4, 4])
    np.testing.assert_allclose(run.clock, steps * 0.01)
    assert len(run.leaders()) == 1 and len(run.followers()) == 1


def test_iter_messages_order_and_filters(run_file):
    path, _ = run_file
    times = [t for _, _, t, _ in iter_messages(path)]
    assert times == sorted(times)
    lo, hi = T0 + 100 * DT_NS, T0 + 110 * DT_NS
    sel = list(iter_messages(path, topics=["/team1/leader/state", "/clock"], start=lo, end=hi))
    assert {s[0] for s in sel} == {"/team1/leader/state", "/clock"}
    assert all(lo <= s[2] <= hi for s in sel)
    assert [m["step"] for tp, _, _, m in sel if tp == "/team1/leader/state"] == list(range(100, 110))
    assert sum(tp == "/clock" for tp, *_ in sel) == 11                     # both ends inclusive
    topic, typ, _, msg = sel[0]
    assert typ == "rosgraph_msgs/msg/Clock" and msg == {"clock": {"sec": 1, "nanosec": 0}}
    info = bag_info(path)
    assert info.topics["/formation/reference"].durability == "transient_local"
    assert info.topics["/clock"].type_name == "rosgraph_msgs/msg/Clock"
    assert info.start_ns == T0 and not info.truncated


# ------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------
def test_clear_errors_for_bad_files(tmp_path):
    with pytest.raises(BagError, match=r"nothere\.mcap: no such file"):
        load_run(tmp_path / "nothere.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(BagError, match=r"empty\.mcap: empty file"):
        load_run(tmp_path / "empty.mcap")
    (tmp_path / "text.mcap").write_text("hello, this is not an MCAP file at all")
    with pytest.raises(BagError, match=r"text\.mcap: not an MCAP file"):
        list(iter_messages(tmp_path / "text.mcap"))


def test_encoder_is_strict_and_matches_rosbags():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    from hybrid_team_control.transport import msg_defs
    typ = "hybrid_team_msgs/msg/FormationReference"
    ts = get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg(msg_defs.schema_text(typ), typ))
    for msg in ({"header": hdr(3), "r01": [], "offsets": [{"agent_id": "a", "offset": [1.0]}]},
                {"header": hdr(0), "r01": np.ones(9), "offsets": []}):
        raw = mcap_writer.serialize_cdr(typ, msg)
        assert raw == ts.serialize_cdr(ts.deserialize_cdr(raw, typ), typ)
    st = "hybrid_team_msgs/msg/AgentState"
    good = {"header": hdr(0), "agent_id": "x", "team": 1, "index": 0, "role": 0, "step": 1, "state": [0.0]}
    mcap_writer.serialize_cdr(st, good)
    for bad, what in (({**good, "stat": [1.0]}, "unknown field"), ({**good, "team": 70000}, "out of uint16"),
                      ({**good, "step": 1.5}, "expected an integer"), ({**good, "state": ["a"]}, "expected a number"),
                      ({**good, "agent_id": 3}, "expected a str"), ({**good, "state": 1.0}, "sequence")):
        with pytest.raises(CdrEncodeError, match=what):
            mcap_writer.serialize_cdr(st, bad)
    with pytest.raises(CdrEncodeError, match=r"AgentState\.header\.frame: unknown field"):
        mcap_writer.serialize_cdr(st, {**good, "header": {"frame": "world"}})
    with pytest.raises(CdrEncodeError, match=r"FormationReference\.offsets\[1\]\.offst: unknown field"):
        mcap_writer.serialize_cdr(typ, {"offsets": [{"agent_id": "a"}, {"agent_id": "b", "offst": [1.0]}]})


def test_writer_errors_raise_and_close_is_idempotent(tmp_path):
    w = BagWriter(tmp_path / "a.mcap", chunk_size=512, flush_interval_s=None)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    with pytest.raises(CdrEncodeError, match=r"/clock .*unknown field"):
        w.write("/clock", {"clock": stamp(1), "x": 1}, T0)
    with pytest.raises(ValueError, match="not added"):
        w.write("/other", {}, T0)
    w.write("/clock", {"clock": stamp(1)}, T0)           # the failed write left the writer intact
    w.close()
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write("/clock", {"clock": stamp(2)}, T0)
    assert load_run(tmp_path / "a.mcap").clock.tolist() == [0.01]
    if os.path.exists("/dev/full"):
        with pytest.raises(BagWriteError, match="/dev/full"):
            BagWriter("/dev/full")
    # an I/O error in the middle of a recording raises (and keeps raising)
    w = BagWriter(tmp_path / "b.mcap", chunk_size=256, flush_interval_s=None)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    os.close(w._file.fd)
    w._file.fd = os.open("/dev/null", os.O_RDONLY)       # writes now fail with EBADF
    with pytest.raises(BagWriteError):
        for k in range(100):
            w.write("/clock", {"clock": stamp(k)}, T0 + k)
    with pytest.raises(BagWriteError, match="failed earlier"):
        w.write("/clock", {"clock": stamp(0)}, T0)
    w.close()


# ------------------------------------------------------------------------------------------
# Crash safety
# ------------------------------------------------------------------------------------------
def _messages_before(data: bytes, offset: int) -> int:
    """Messages in the complete chunks before byte `offset`, counted by mcap's own stream reader
    (log times can tie across a chunk boundary, so a time cut-off would be ambiguous)."""
    import io
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data[:offset]), skip_magic=False).records:
            n += isinstance(rec, Message)
    except Exception:  # noqa: BLE001 - the stream ends without a footer
        pass
    return n


def test_torn_file_reads_all_complete_chunks_and_recovers(tmp_path, run_file):
    from mcap.reader import make_reader
    path, w = run_file
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = path.read_bytes()
    total = sum(w.message_counts.values())
    for k in (3, len(chunks) // 2, len(chunks) - 1):
        c = chunks[k]
        cut = tmp_path / f"cut{k}.mcap"
        cut.write_bytes(data[:c.chunk_start_offset + c.chunk_length // 2])   # torn in chunk k
        expected = _messages_before(data, c.chunk_start_offset)   # all of chunks 0..k-1 (mcap's reader)
        run = load_run(cut)
        assert run.truncated
        assert sum(run.message_counts.values()) == expected < total
        steps = run.agents["team1/leader"].state_step
        np.testing.assert_array_equal(steps, np.arange(len(steps)))         # a prefix, in order
        assert run.metadata["hybrid_team"]["scenario_yaml"] == SCENARIO
        info = bag_info(cut)
        assert info.truncated and info.chunks_dropped == 1 and info.message_count == expected
    # recover() turns the torn file into a complete one that rosbags opens
    from rosbags.highlevel import AnyReader
    fixed = recover(cut, tmp_path / "fixed.mcap")
    assert fixed.truncated
    with AnyReader([tmp_path / "fixed.mcap"]) as reader:
        assert reader.message_count == expected
    assert not load_run(tmp_path / "fixed.mcap").truncated


_KILL_CHILD = r"""
import sys, time
import numpy as np
from hybrid_team_sim.recording.mcap_writer import BagWriter
w = BagWriter(sys.argv[1], chunk_size=4096, flush_interval_s=None)
w.add_scenario("killed: true\n")
w.add_topic("/team1/leader/state", "hybrid_team_msgs/msg/AgentState")
chunks, k = 0, 0
while True:
    w.write("/team1/leader/state", {"header": {"stamp": {"sec": k, "nanosec": 0}, "frame_id": "world"},
            "agent_id": "team1/leader", "team": 1, "index": 0, "role": 0, "step": k,
            "state": np.full(6, float(k))}, 1_000_000_000 + k)
    k += 1
    if w._chunks_seen != chunks:
        chunks = w._chunks_seen
        print(chunks, k if w._chunk_builder.num_messages == 0 else k - 1, flush=True)
    if k % 50 == 0:
        time.sleep(0.001)
"""


def test_sigkill_while_writing_loses_at_most_the_last_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILL_CHILD, str(path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        last = None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            last = [int(x) for x in line.split()]
            if last[0] >= 8:
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
    assert last is not None and last[0] >= 8, "writer did not produce chunks"
    in_complete_chunks = last[1]           # messages in chunks the child had written when it reported
    run = load_run(path)
    assert run.truncated
    a = run.agents["team1/leader"]
    assert len(a.state_step) >= in_complete_chunks
    np.testing.assert_array_equal(a.state_step, np.arange(len(a.state_step)))
    np.testing.assert_array_equal(a.state[:, 0], a.state_step.astype(float))
    assert run.metadata["hybrid_team"]["scenario_yaml"] == "killed: true\n"
    # our fallback reads it message by message too (rosbags needs the footer: see recover())
    assert sum(1 for _ in iter_messages(path)) == len(a.state_step)


def test_dropped_rows_are_counted(tmp_path):
    w = BagWriter(tmp_path / "m.mcap")
    w.add_topic("/team1/leader/state", "hybrid_team_msgs/msg/AgentState")
    for k in range(5):
        n = 6 if k != 2 else 3                          # an injected malformed state
        w.write("/team1/leader/state", {"header": hdr(k), "agent_id": "team1/leader", "team": 1,
                                        "index": 0, "role": 0, "step": k, "state": np.ones(n)}, T0 + k)
    w.close()
    run = load_run(tmp_path / "m.mcap")
    np.testing.assert_array_equal(run.agents["team1/leader"].state_step, [0, 1, 3, 4])
    assert run.dropped == {"/team1/leader/state state": 1}


# ------------------------------------------------------------------------------------------
# Recorder core
# ------------------------------------------------------------------------------------------
def test_recorder_writes_transport_messages(tmp_path):
    from hybrid_team_control.transport import idl
    now = [T0]
    w = BagWriter(tmp_path / "r.mcap")
    rec = Recorder(w, run_topics(["team1/leader"]), clock=lambda: now[0], log=lambda s: None)
    State = idl.message_type("hybrid_team_msgs/msg/AgentState")
    for k in range(3):
        now[0] += DT_NS
        msg = idl.from_dict("hybrid_team_msgs/msg/AgentState", {
            "header": hdr(k), "agent_id": "team1/leader", "team": 1, "step": k, "state": [1.0] * 6})
        assert isinstance(msg, State)
        rec.callback("/team1/leader/state")(msg)
    rec.on_message("/clock", {"clock": stamp(5)})
    assert not rec.on_message("/team1/leader/command", {"header": hdr(0), "torque": ["bad"]})
    s = rec.close()
    assert rec.close() == s
    assert s["written"]["/team1/leader/state"] == 3 and s["received"]["/team1/leader/command"] == 1
    assert s["failed"] == {**{t: 0 for t in s["failed"]}, "/team1/leader/command": 1}
    msgs = list(iter_messages(tmp_path / "r.mcap"))
    assert [m[2] for m in msgs] == [T0 + DT_NS, T0 + 2 * DT_NS, T0 + 3 * DT_NS, T0 + 3 * DT_NS]
    from mcap.reader import make_reader
    with open(tmp_path / "r.mcap", "rb") as f:
        pubs = [m.publish_time for _, _, m in make_reader(f).iter_messages()]
    assert pubs == [0, DT_NS, 2 * DT_NS, 5 * DT_NS]          # header stamps / clock field
    assert load_run(tmp_path / "r.mcap").agents["team1/leader"].state.shape == (3, 6)


# ------------------------------------------------------------------------------------------
# Replay schedule (pure)
# ------------------------------------------------------------------------------------------
def _msgs():
    # bag starts with /clock at t=0; /a every 100 ms from 50 ms; /b at 0.2 s and 0.75 s
    out = [("/clock", "rosgraph_msgs/msg/Clock", T0, {"clock": stamp(0)})]
    out += [("/a", "x/msg/A", T0 + 50_000_000 + i * 100_000_000, {"i": i}) for i in range(10)]
    out += [("/b", "x/msg/B", T0 + ns, {"ns": ns}) for ns in (200_000_000, 750_000_000)]
    return out[::-1]                                          # any input order


def test_schedule_timing_rate_window_filter():
    s = ReplaySchedule(_msgs())
    assert len(s) == 13 and s.bag_start_ns == T0
    offs = s.offsets()
    assert np.all(np.diff(offs) >= 0) and offs[0] == 0.0 and offs[-1] == pytest.approx(0.95)
    assert s.duration_s == pytest.approx(0.95)
    fast = ReplaySchedule(_msgs(), rate=2.0)
    np.testing.assert_allclose(fast.offsets(), offs / 2)
    w = ReplaySchedule(_msgs(), start=0.3, end=0.6, topics=["/a"])
    assert [e.message["i"] for e in w.entries] == [3, 4, 5]
    np.testing.assert_allclose(w.offsets(), [0.05, 0.15, 0.25])   # relative to the window start
    assert w.recorded_time_ns(0.1) == T0 + 400_000_000
    assert w.recorded_time_ns(10.0) == T0 + 300_000_000 + 250_000_000   # holds at the last message
    slow = ReplaySchedule(_msgs(), start=0.3, end=0.6, topics=["/a"], rate=0.5)
    np.testing.assert_allclose(slow.offsets(), [0.1, 0.3, 0.5])
    assert slow.recorded_time_ns(0.3) == T0 + 450_000_000
    assert [e.topic for e in ReplaySchedule(_msgs(), exclude_topics=["/clock", "/a"]).entries] == ["/b", "/b"]
    assert len(ReplaySchedule(_msgs(), start=5.0)) == 0
    for bad in (dict(rate=0), dict(rate=-1), dict(start=-1), dict(start=0.5, end=0.2)):
        with pytest.raises(ValueError):
            ReplaySchedule(_msgs(), **bad)


def test_schedule_loop():
    s = ReplaySchedule(_msgs(), topics=["/b"], loop=True, start=0.1)
    it = iter(s)
    got = [next(it) for _ in range(5)]
    assert [(k, e.message["ns"]) for _, k, e in got] == [(0, 2e8), (0, 7.5e8), (1, 2e8), (1, 7.5e8), (2, 2e8)]
    assert s.period_s == pytest.approx(0.65)
    np.testing.assert_allclose([d for d, _, _ in got], [0.1, 0.65, 0.75, 1.3, 1.4])
    assert s.recorded_time_ns(0.65 + 0.05) == T0 + 150_000_000            # wrapped to the start
    assert len(list(ReplaySchedule(_msgs(), topics=["/b"]))) == 2         # no loop: one pass


class _FakePub:
    def __init__(self, log, topic, qos):
        self.log, self.topic, self.qos = log, topic, qos

    def publish(self, msg):
        self.log.append((self.topic, msg))

    def matched_count(self):
        return 1


class _FakeNode:
    def __init__(self):
        self.sent, self.pubs = [], {}

    def create_publisher(self, typ, topic, qos):
        self.pubs[topic] = _FakePub(self.sent, topic, qos)
        return self.pubs[topic]

    def message_type(self, typ):
        from hybrid_team_control.transport import idl
        return idl.message_type(typ)


class _FakeTime:
    def __init__(self):
        self.t = 100.0

    def now(self):
        return self.t

    def sleep(self, dt):
        assert dt >= 0
        self.t += dt


def test_replayer_publishes_in_order_with_recorded_qos_and_clock(run_file):
    from hybrid_team_control.transport import qos
    path, _ = run_file
    info = bag_info(path)
    topics = ["/formation/reference", "/team1/leader/state", "/clock"]
    sched = ReplaySchedule(iter_messages(path, topics=topics, end=T0 + 60 * DT_NS + 500),
                           bag_start_ns=info.start_ns, exclude_topics=["/clock"])
    node, ft = _FakeNode(), _FakeTime()
    rp = Replayer(node, sched, recorded_qos={t: i.offered_qos_profiles for t, i in info.topics.items()},
                  clock_hz=100.0, now=ft.now, sleep=ft.sleep, linger_s=0)
    stats = rp.run()
    assert node.pubs["/formation/reference"].qos == qos.LATCHED
    assert node.pubs["/team1/leader/state"].qos == qos.STREAM       # what the simulator offered
    assert node.pubs["/clock"].qos == qos.CLOCK_PUBLISHER
    data = [(t, m) for t, m in node.sent if t != "/clock"]
    assert [t for t, _ in data][:3] == ["/formation/reference", "/team1/leader/state", "/team1/leader/state"]
    assert [m.step for t, m in data if t.endswith("state")] == list(range(61))
    assert stats.published == {"/formation/reference": 2, "/team1/leader/state": 61}
    assert ft.t - 100.0 == pytest.approx(0.6, abs=0.011)
    clocks = [m.clock.sec * 1e9 + m.clock.nanosec - T0 for t, m in node.sent if t == "/clock"]
    assert stats.clock_published == len(clocks) >= 60 and np.all(np.diff(clocks) >= 0)
    assert max(clocks) == pytest.approx(0.6e9 + 100, abs=1e7)


def test_qos_from_yaml():
    from hybrid_team_control.transport import qos
    assert qos_from_yaml(mcap_writer.default_qos_yaml("/formation/reference")) == qos.LATCHED
    assert qos_from_yaml(mcap_writer.qos_profile_yaml("best_effort", depth=5)) == qos.QosProfile("best_effort", depth=5)
    v8 = "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n"     # rosbag2 <= v8 ints
    assert qos_from_yaml(v8) == qos.LATCHED
    assert qos_from_yaml("", "/formation/reference") == qos.LATCHED


def test_time_based_flush_puts_quiet_topics_on_disk(tmp_path):
    path = tmp_path / "quiet.mcap"
    w = BagWriter(path, chunk_size=10 * 1024 * 1024, flush_interval_s=0.05)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    w.write("/clock", {"clock": stamp(1)}, T0)
    assert not w.flush_if_due()
    assert list(iter_messages(path)) == []               # still in the open chunk
    time.sleep(0.06)
    assert w.flush_if_due()
    got = list(iter_messages(path))                      # readable without close (as after SIGKILL)
    assert [m[3] for m in got] == [{"clock": {"sec": 0, "nanosec": 10_000_000}}]
    w.write("/clock", {"clock": stamp(2)}, T0 + 1)
    time.sleep(0.06)
    w.write("/clock", {"clock": stamp(3)}, T0 + 2)       # write() also writes a chunk that got old
    assert len(list(iter_messages(path))) == 3
    w.close()
    assert not bag_info(path).truncated and bag_info(path).message_count == 3
