"""The fast bag loader (raw MCAP records + the transport CDR codec) against the reference path
(rosbags AnyReader / record scan + rosbags typestore): same RunData field by field, same
iter_messages dicts, on complete, truncated, lz4/uncompressed files, with malformed rows, several
channels on one topic, log-time ties, and types the codec does not know (rosbags fallback)."""
import dataclasses
import struct

import numpy as np
import pytest

from hybrid_team_control.transport import msg_defs
from hybrid_team_sim.recording import bag, codec_decoder
from hybrid_team_sim.recording.bag import BagError, iter_messages, load_run
from hybrid_team_sim.recording.mcap_writer import BagWriter
from hybrid_team_sim.recording.run_data import RunData

from test_recording import AGENTS, DT_NS, STEPS, T0, hdr, stamp, write_run

DIAG = "hybrid_team_msgs/msg/ControllerDiagnostics"
STATE = "hybrid_team_msgs/msg/AgentState"


def assert_same(a, b, path="run"):
    """Equal value by value, with the same types, dtypes, shapes and dict key order."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), f"{path}: {a!r} != {b!r}"
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{k}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{path}: {type(b)}"
        assert (a.dtype, a.shape) == (b.dtype, b.shape), f"{path}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        assert a.tobytes() == b.tobytes(), f"{path}: values differ"          # bit for bit (NaN too)
    elif isinstance(a, float):
        assert type(b) is float and struct.pack("<d", a) == struct.pack("<d", b), f"{path}: {a!r} != {b!r}"
    else:
        assert type(a) is type(b) and a == b, f"{path}: {a!r} != {b!r}"


def both(path):
    fast, ref = load_run(path), load_run(path, decoder="rosbags")
    assert isinstance(fast, RunData)
    assert_same(fast, ref)
    return fast


def messages_both(path, **kw):
    fast = list(iter_messages(path, **kw))
    ref = list(iter_messages(path, decoder="rosbags", **kw))
    assert_same(fast, ref, "messages")
    return fast


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("loader") / "run.mcap"
    write_run(path)
    return path


@pytest.fixture()
def tables(monkeypatch):
    """Records which kind of table (column-wise / message by message) each channel got."""
    seen = []
    orig = bag._table

    def spy(codec, datas, decode_all):
        tab = orig(codec, datas, decode_all)
        seen.append(type(tab).__name__)
        return tab
    monkeypatch.setattr(bag, "_table", spy)
    return seen


def test_codec_loader_equals_rosbags_on_a_recorded_run(run_file, tables):
    run = both(run_file)
    assert set(tables) == {"_ColTable"}                  # every channel decoded column-wise
    assert not run.truncated and run.dropped == {}
    assert run.agents["team1/follower1"].state.shape == (STEPS, 27)
    assert np.isnan(run.agents["team1/leader"].compute_cpu_us).sum() == 0    # field present
    # every channel of the file went through the codec (no rosbags fallback)
    raw, _ = bag._read_raw(run_file, True)
    dec = bag._Decoders(run_file, raw)
    for cid in raw.channels:
        dec.channel(cid)
    assert set(dec.via.values()) == {"codec"}


def test_message_by_message_path_equals_rosbags_too(run_file, monkeypatch, tables):
    def no_columns(*a, **k):
        raise ValueError("disabled")
    monkeypatch.setattr(codec_decoder, "_Columns", no_columns)
    both(run_file)
    assert set(tables) == {"_ObjTable"}


def test_columnar_path_sorts_and_checks_like_the_reference(tmp_path, tables):
    """Uniform messages (column-wise path) with steps out of order and repeated, log-time ties,
    non-finite values, and a reference whose agents come in another order in one message (same
    sizes, other strings: the per-message path takes over for it)."""
    path = tmp_path / "c.mcap"
    w = BagWriter(path, chunk_size=1500, flush_interval_s=None)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    w.add_topic("/formation/reference", "hybrid_team_msgs/msg/FormationReference")
    w.add_topic("/team1/leader/state", STATE)
    w.add_topic("/team1/leader/diagnostics", DIAG)
    steps = [3, 1, 2, 2, 0, 7, 5, 6, 4, 4, 9, 8]
    special = [np.nan, -0.0, np.inf, -np.inf, 1e-310, 5e-324]
    for k, s in enumerate(steps):
        t = T0 + (k // 4) * DT_NS
        w.write("/clock", {"clock": {"sec": 1_700_000_000 + k, "nanosec": 999_999_999 - k}}, t)
        x = np.full(6, k + 0.1)
        x[k % 6] = special[k % 6]
        w.write("/team1/leader/state", {"header": hdr(s), "agent_id": "team1/leader", "team": 1,
                                        "index": 0, "role": 0, "step": s, "state": x}, t)
        w.write("/team1/leader/diagnostics", {
            "header": {"stamp": {"sec": -1 if k == 3 else s, "nanosec": 123_456_789}, "frame_id": "w"},
            "agent_id": "team1/leader", "step": s, "tracking_error": x, "position_error": special[k % 6],
            "reference_state": np.arange(9.0) * k, "error_state": np.zeros(15), "feedback": -x[:2],
            "compute_time_us": 1.0 / (k + 1), "compute_cpu_us": 0.5, "dropped_inputs": 2**32 - 1 - k,
            "lost_inputs": 0, "stale_reference_steps": k}, t)
        ids = ["team2/leader", "team1/leader"] if k == 5 else ["team1/leader", "team2/leader"]
        w.write("/formation/reference", {"header": hdr(20 - k), "r01": np.full(9, k * 1.5),
                                         "offsets": [{"agent_id": a, "offset": np.full(9, i + k * 0.5)}
                                                     for i, a in enumerate(ids)]}, t)
    w.close()
    run = both(path)
    assert sorted(tables) == ["_ColTable"] * 3 + ["_ObjTable"]   # the reference: strings differ
    k5 = int(np.flatnonzero(np.isclose(run.reference_t, 0.15))[0])      # the message of k = 5
    assert run.offsets["team2/leader"][k5, 0] == 2.5 and run.offsets["team1/leader"][k5, 0] == 3.5
    a = run.agents["team1/leader"]
    np.testing.assert_array_equal(a.diag_step, sorted(steps))
    assert a.diag_t.min() < 0                             # a negative stamp (sec = -1)
    assert np.isnan(a.state).any() and np.isinf(a.state).any()
    messages_both(path)


def test_iter_messages_codec_equals_rosbags(run_file):
    msgs = messages_both(run_file)
    assert len(msgs) == STEPS * (1 + 8) + STEPS // 50
    assert msgs[0][3] == {"clock": {"sec": 0, "nanosec": 0}}
    lo, hi = T0 + 100 * DT_NS, T0 + 110 * DT_NS
    sel = messages_both(run_file, topics=["/team1/leader/state", "/formation/reference", "/clock"],
                        start=lo, end=hi)
    assert {s[0] for s in sel} == {"/team1/leader/state", "/clock", "/formation/reference"}
    assert all(lo <= s[2] <= hi for s in sel)
    ref = next(m for tp, _, _, m in sel if tp == "/formation/reference")
    assert isinstance(ref["offsets"], list) and ref["offsets"][0]["agent_id"] == "team1/leader"
    assert ref["r01"].dtype == np.float64 and ref["header"]["stamp"] == stamp(100)
    assert messages_both(run_file, topics=["/nothing"]) == []
    assert messages_both(run_file, start=T0 + 10**15) == []


@pytest.mark.parametrize("compression", ["lz4", None])
def test_other_chunk_compressions(tmp_path, compression):
    path = tmp_path / "c.mcap"
    write_run(path, compression=compression)
    run = both(path)
    assert run.agents["team1/leader"].state.shape == (STEPS, 6)


def test_truncated_and_corrupt_files_load_the_same(tmp_path, run_file):
    from mcap.reader import make_reader
    with open(run_file, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = run_file.read_bytes()
    for k in (0, len(chunks) // 2, len(chunks) - 1):
        c = chunks[k]
        cut = tmp_path / f"cut{k}.mcap"
        cut.write_bytes(data[:c.chunk_start_offset + c.chunk_length // 2])   # torn in chunk k
        run = both(cut)
        assert run.truncated
        assert sum(run.message_counts.values()) < sum(load_run(run_file).message_counts.values())
        messages_both(cut)
    # a corrupt chunk (flipped byte in its compressed data) in a file without footer: both stop there
    k = len(chunks) // 2
    c = chunks[k]
    bad = bytearray(data[:chunks[-1].chunk_start_offset])
    bad[c.chunk_start_offset + c.chunk_length - 20] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    run = both(tmp_path / "bad.mcap")
    assert run.truncated
    scan = bag._scan(tmp_path / "bad.mcap")
    assert scan.torn == 1 and "corrupt" in scan.problem
    assert sum(run.message_counts.values()) == len(scan.messages) < \
        sum(load_run(tmp_path / f"cut{len(chunks) - 1}.mcap").message_counts.values())
    # a file cut right after the header: nothing but flags
    (tmp_path / "head.mcap").write_bytes(data[:40])
    run = both(tmp_path / "head.mcap")
    assert run.truncated and run.agents == {} and run.message_counts == {}


def test_malformed_rows_duplicates_and_missing_offsets(tmp_path):
    """Rows of another length dropped (counted), duplicate steps, steps out of order, a reference
    sample without one agent and with an offset of another length: same handling in both paths."""
    path = tmp_path / "m.mcap"
    w = BagWriter(path, chunk_size=2048, flush_interval_s=None)
    w.add_topic("/formation/reference", "hybrid_team_msgs/msg/FormationReference")
    for a in AGENTS:
        for kind, typ in (("state", STATE), ("diagnostics", DIAG),
                          ("command", "hybrid_team_msgs/msg/AgentCommand"),
                          ("injected", "hybrid_team_msgs/msg/InjectedTerms")):
            w.add_topic(f"/{a}/{kind}", typ)
    steps = [0, 1, 2, 2, 5, 3, 4, 6, 7, 8, 9, 9]
    for k, s in enumerate(steps):
        t = T0 + (k // 3) * DT_NS                      # log-time ties across topics and messages
        for i, (a, d) in enumerate(AGENTS.items()):
            n = d["n"] if k not in (4, 7) else 3
            w.write(f"/{a}/state", {"header": hdr(s), "agent_id": a, "team": 1, "index": d["index"],
                                    "role": d["role"], "step": s, "state": np.full(n, k + 0.5)}, t)
            w.write(f"/{a}/command", {"header": hdr(s), "agent_id": a, "step": s,
                                      "torque": np.arange(d["nu"] if k != 5 else 1) * 1.0}, t)
            w.write(f"/{a}/injected", {"header": hdr(s), "agent_id": a, "step": s,
                                       "disturbance": np.full(d["n"], 0.1 * k),
                                       "coupling": np.full(d["n"] if k != 8 else 2, 0.2 * k)}, t)
            w.write(f"/{a}/diagnostics", {
                "header": hdr(s), "agent_id": a, "step": s, "tracking_error": np.full(d["n"], k * 1.0),
                "position_error": 0.01 * k, "reference_state": np.full(9 if k != 9 else 8, 1.0 * k),
                "error_state": np.zeros(d["ne"]), "feedback": np.ones(d["nu"]), "compute_time_us": 1.5 * k,
                "compute_cpu_us": 1.0 * k, "dropped_inputs": k, "lost_inputs": 0, "stale_reference_steps": k % 2}, t)
        offs = [{"agent_id": a, "offset": np.full(9 if (k, a) != (6, "team1/leader") else 4, 1.0 * k)}
                for a in AGENTS if (k, a) != (3, "team1/follower1")]
        w.write("/formation/reference", {"header": hdr(len(steps) - k), "r01": np.full(9 if k != 2 else 3, k * 1.0),
                                         "offsets": offs}, t - 5)
    w.close()
    run = both(path)
    assert run.dropped                                   # the malformed rows were counted
    assert "/team1/leader/state state" in run.dropped
    np.testing.assert_array_equal(run.agents["team1/leader"].state_step, [0, 1, 2, 2, 3, 4, 7, 8, 9, 9])
    assert np.isnan(run.offsets["team1/follower1"]).any()
    messages_both(path)


def _custom_file(path, schemas: dict, messages: list, chunked: bool = True):
    """An MCAP written with mcap's own Writer: schemas {type: ros2msg text}, messages
    [(topic, type, log_time, msg dict)] serialized with a rosbags typestore of those schemas
    (two channels for /team1/leader/state, messages alternating between them)."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    ts = get_typestore(Stores.EMPTY)
    types = {}
    for name, text in schemas.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)

    def obj(typ, d):
        cls = ts.types[typ]
        fields = dict(ts.fielddefs[typ][1])
        kw = {}
        for k, v in d.items():
            node = fields[k]
            if node[0] == 2:                            # nested message
                kw[k] = obj(node[1], v) if not isinstance(v, (list, tuple)) else v
            elif node[0] in (3, 4) and node[1][0][0] == 2:   # sequence of messages
                kw[k] = [obj(node[1][0][1], x) for x in v]
            else:
                kw[k] = v
        return cls(**kw)

    sids, cids = {}, {}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=1024, use_chunking=chunked)
        w.start(profile="ros2", library="test")
        for name, text in schemas.items():
            sids[name] = w.register_schema(name, "ros2msg", text.encode())
        for n, (topic, typ, t, msg) in enumerate(messages):
            key = (topic, typ, n % 2 if topic == "/team1/leader/state" else 0)   # 2 channels there
            if key not in cids:
                cids[key] = w.register_channel(topic, "cdr", sids[typ])
            w.add_message(cids[key], log_time=t, data=bytes(ts.serialize_cdr(obj(typ, msg), typ)),
                          publish_time=t)
        w.finish()


def test_unknown_and_older_types_fall_back_to_rosbags(tmp_path):
    old_diag = "\n".join(line for line in msg_defs.schema_text(DIAG).splitlines()
                         if "compute_cpu_us" not in line) + "\n"          # an older ControllerDiagnostics
    state_text = msg_defs.schema_text(STATE).replace("# State of one agent", "# reworded comment")
    custom = "float64 x\nstring s\nint32[] v\n"
    schemas = {DIAG: old_diag, STATE: state_text, "custom_msgs/msg/Thing": custom}
    msgs = []
    for k in range(20):
        t = T0 + (k // 2) * DT_NS - (3 * DT_NS if k == 7 else 0)            # one out of order
        msgs.append(("/team1/leader/diagnostics", DIAG, t, {
            "header": {"stamp": stamp(k), "frame_id": "world"}, "run_id": 7, "agent_id": "team1/leader", "step": k,
            "tracking_error": np.full(6, k * 1.0), "position_error": 0.5 * k,
            "reference_state": np.arange(9.0) + k, "error_state": np.zeros(15), "feedback": np.ones(2),
            "compute_time_us": 3.0, "dropped_inputs": 0, "lost_inputs": 0, "stale_reference_steps": 0}))
        msgs.append(("/team1/leader/state", STATE, t, {
            "header": {"stamp": stamp(k), "frame_id": "world"}, "run_id": 7, "agent_id": "team1/leader", "team": 1,
            "index": 0, "role": 0, "step": k, "status": 0, "state": np.full(6, k + 0.25)}))
        msgs.append(("/custom", "custom_msgs/msg/Thing", t, {"x": k / 3, "s": f"n{k}",
                                                              "v": np.arange(k % 4, dtype=np.int32)}))
    path = tmp_path / "u.mcap"
    _custom_file(path, schemas, msgs)
    assert codec_decoder._codec_for(DIAG, "ros2msg", old_diag.encode()) is None        # layout differs
    assert codec_decoder._codec_for(STATE, "ros2msg", state_text.encode()) is not None  # comments only
    assert codec_decoder._codec_for("custom_msgs/msg/Thing", "ros2msg", custom.encode()) is None
    run = both(path)
    a = run.agents["team1/leader"]
    assert np.isnan(a.compute_cpu_us).all() and a.position_error.size == 20
    np.testing.assert_array_equal(a.state_step, np.arange(20))
    assert run.message_counts["/custom"] == 20
    got = messages_both(path)
    thing = {m["s"]: m for tp, _, _, m in got if tp == "/custom"}
    assert thing["n5"]["x"] == 5 / 3 and thing["n5"]["v"].dtype == np.int32
    assert [m["s"] for tp, _, _, m in got if tp == "/custom"][:3] == ["n0", "n1", "n7"]   # time, then file order
    assert "compute_cpu_us" not in next(m for tp, _, _, m in got if tp.endswith("diagnostics"))


def test_unchunked_file_and_a_corrupt_chunk(tmp_path, run_file):
    msgs = [("/team1/leader/state", STATE, T0 + k * DT_NS, {
        "header": {"stamp": stamp(k), "frame_id": "world"}, "run_id": 7, "agent_id": "team1/leader", "team": 1,
        "index": 0, "role": 0, "step": k, "status": 0, "state": np.full(6, k * 1.0)}) for k in range(30)]
    _custom_file(tmp_path / "flat.mcap", {STATE: msg_defs.schema_text(STATE)}, msgs, chunked=False)
    run = both(tmp_path / "flat.mcap")
    assert not run.truncated and run.agents["team1/leader"].state.shape == (30, 6)
    messages_both(tmp_path / "flat.mcap")
    # a complete file with a damaged chunk: a clear error, not a silently shorter run
    from mcap.reader import make_reader
    with open(run_file, "rb") as f:
        c = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[2]
    data = bytearray(run_file.read_bytes())
    data[c.chunk_start_offset + c.chunk_length - 20] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(BagError, match=f"corrupt chunk at byte {c.chunk_start_offset}"):
        load_run(tmp_path / "bad.mcap")


def test_decoder_argument_is_checked(run_file):
    with pytest.raises(ValueError, match="decoder"):
        load_run(run_file, decoder="fast")
    with pytest.raises(ValueError, match="decoder"):
        list(iter_messages(run_file, decoder="x"))
    with pytest.raises(BagError, match="no such file"):
        load_run(run_file.parent / "missing.mcap")


def test_figure_thinning_keeps_extremes_and_gaps():
    """Drawing-only thinning of long lines (report/figures.py): short series untouched; long ones
    keep the first/last sample, every local extreme per bucket and the samples around NaN gaps."""
    from hybrid_team_sim.report.figures import _thin
    assert _thin(100, [np.arange(100.0)], 200) is None
    n = 100_000
    rng = np.random.default_rng(0)
    y = rng.normal(size=n)
    y[12_345], y[67_890] = 50.0, -50.0                    # spikes
    y[40_000:40_010] = np.nan                             # a gap
    idx = _thin(n, [y], 4000)
    assert len(idx) <= 4000 + 2 + 12 and np.all(np.diff(idx) > 0)
    assert {0, n - 1, 12_345, 67_890, 39_999, 40_010} <= set(idx.tolist())
    assert set(range(40_000, 40_010)) <= set(idx.tolist())
    x2 = np.cos(np.linspace(0, 20, n))
    idx2 = _thin(n, [x2, y], 4000)                        # a planar path: extremes of both
    assert np.nanmax(y[idx2]) == np.nanmax(y) and x2[idx2].min() == x2.min()


@pytest.mark.parametrize("per_team", [False, True], ids=["per_agent", "per_team"])
def test_messages_of_another_run_are_left_out_and_counted(tmp_path, per_team):
    """A recording of run 77 (metadata hybrid_team/run_id, N40) that also holds a stray node's
    messages of run 78 for the same agent and steps: the loader keeps run 77's (both decoders),
    and counts the others in `dropped`."""
    path = tmp_path / "r.mcap"
    w = BagWriter(path, chunk_size=4096, flush_interval_s=None)
    w.add_metadata("hybrid_team", {"run_id": "77"})
    aid = "team1/leader"
    topic = "/team1/states" if per_team else f"/{aid}/state"
    w.add_topic(topic, STATE + "Array" if per_team else STATE)
    ctopic = f"/{aid}/command"
    w.add_topic(ctopic, "hybrid_team_msgs/msg/AgentCommand")
    for s in range(10):
        for run in (77, 78) if s % 3 == 0 else (77,):
            st = {"header": hdr(s), "run_id": run, "agent_id": aid, "team": 1, "index": 0, "role": 0, "step": s,
                  "state": np.full(6, s + (0.5 if run == 77 else 1e3))}
            w.write(topic, {"header": hdr(s), "states": [st]} if per_team else st, T0 + s * DT_NS)
            w.write(ctopic, {"header": hdr(s), "run_id": run, "agent_id": aid, "step": s,
                             "torque": np.full(2, 1.0 if run == 77 else 1e3)}, T0 + s * DT_NS)
    w.close()
    run = both(path)
    a = run.agents[aid]
    np.testing.assert_array_equal(a.state_step, np.arange(10))
    assert np.all(a.state < 100) and np.all(a.torque == 1.0)
    assert run.dropped == {f"/{aid}/state other run": 4, f"/{aid}/command other run": 4}
    assert bag.recorded_run_id(run.metadata) == 77
