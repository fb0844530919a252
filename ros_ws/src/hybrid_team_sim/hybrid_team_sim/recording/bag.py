"""Reading recorded runs back: `load_run` (RunData arrays), `iter_messages` (for replay), `bag_info`.

A complete file (footer present) is read with `rosbags.highlevel.AnyReader` using only the schemas
stored in the file (no type registry).  A file without summary/footer — the writer was killed — is
scanned record by record: every complete record is parsed with `mcap`'s record classes, chunks
are CRC-checked and decompressed, the torn tail is dropped, and messages are decoded with a
`rosbags` typestore built from the schemas found in the file.  Results are flagged `truncated`.

Message dicts: nested dicts; sequences of messages as lists; numeric/bool arrays as numpy arrays;
strings as str; builtin_interfaces/Time as {"sec", "nanosec"}.
"""
from __future__ import annotations

import io
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .run_data import AgentSeries, RunData

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4                       # opcode, length, 2 offsets, crc
_AGENT_TOPIC = re.compile(r"^/(?P<agent>.+)/(?P<kind>state|injected|command|diagnostics)$")
_AGENT_ID = re.compile(r"^team(?P<team>\d+)/(?:(?P<leader>leader)|follower(?P<j>\d+))$")


class BagError(ValueError):
    """The file cannot be read as a recorded run (message names the file and the problem)."""


@dataclass
class TopicInfo:
    topic: str
    type_name: str
    message_count: int
    offered_qos_profiles: str = ""      # rosbag2 YAML as stored in the channel metadata

    @property
    def durability(self) -> str:
        return _qos_value(self.offered_qos_profiles, "durability", "volatile",
                          {"1": "transient_local", "2": "volatile"})

    @property
    def reliability(self) -> str:
        return _qos_value(self.offered_qos_profiles, "reliability", "reliable",
                          {"1": "reliable", "2": "best_effort"})


@dataclass
class BagInfo:
    path: str
    topics: dict                        # topic -> TopicInfo
    metadata: dict                      # name -> {key: value}
    truncated: bool
    start_ns: int | None
    end_ns: int | None
    message_count: int
    chunks_dropped: int = 0             # torn records at the end of a truncated file (0 or 1)


def _qos_value(text: str, key: str, default: str, ints: dict) -> str:
    """First publisher's `key` from rosbag2 offered_qos_profiles YAML (strings or v8 ints)."""
    if not text:
        return default
    try:
        import yaml
        items = yaml.safe_load(text) or []
        value = str(items[0][key]).lower()
    except Exception:
        return default
    return ints.get(value, value)


# ----------------------------------------------------------------------------------------------
# File classification
# ----------------------------------------------------------------------------------------------
def _check_file(path) -> tuple:
    """-> (Path, complete). Raises BagError for a missing / empty / non-MCAP file."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such file")
    if p.is_dir():
        mcaps = sorted(p.glob("*.mcap"))
        if len(mcaps) == 1:                           # a rosbag2 directory with one MCAP file
            p = mcaps[0]
        else:
            raise BagError(f"{p}: is a directory with {len(mcaps)} .mcap files; pass the file")
    size = p.stat().st_size
    if size == 0:
        raise BagError(f"{p}: empty file (0 bytes), not an MCAP recording")
    with p.open("rb") as f:
        head = f.read(8)
        if head != MCAP_MAGIC[:len(head)] or len(head) < 8:
            raise BagError(f"{p}: not an MCAP file (bad magic {head[:8]!r})")
        complete = False
        if size >= 8 + _FOOTER_LEN + 8:
            f.seek(size - _FOOTER_LEN - 8)
            tail = f.read()
            complete = tail[-8:] == MCAP_MAGIC and tail[0] == 0x02 and \
                struct.unpack_from("<Q", tail, 1)[0] == 20
    return p, complete


# ----------------------------------------------------------------------------------------------
# Conversion of decoded rosbags objects to dicts
# ----------------------------------------------------------------------------------------------
class _Converter:
    def __init__(self, typestore):
        self.ts = typestore
        self.cache = {}

    def fields(self, msgtype):
        names = self.cache.get(msgtype)
        if names is None:
            names = [name for name, _ in self.ts.fielddefs[msgtype][1]]
            self.cache[msgtype] = names
        return names

    def __call__(self, obj):
        msgtype = getattr(obj, "__msgtype__", None)
        if msgtype is None:
            return obj
        out = {}
        for name in self.fields(msgtype):
            v = getattr(obj, name)
            if isinstance(v, np.ndarray):
                v = np.array(v)                       # own the memory (decoders return views)
            elif isinstance(v, list):
                v = [self(x) for x in v]
            elif hasattr(v, "__msgtype__"):
                v = self(v)
            out[name] = v
        return out


def _typestore_from_schemas(schemas: dict):
    """rosbags typestore from {type_name: ros2msg text} (as stored in the file)."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    types = {}
    for name, text in schemas.items():
        types.update(get_types_from_msg(text, name))
    ts = get_typestore(Stores.EMPTY)
    ts.register(types)
    return ts


# ----------------------------------------------------------------------------------------------
# Complete files: mcap summary for info, rosbags for messages
# ----------------------------------------------------------------------------------------------
def _info_complete(p: Path) -> BagInfo:
    from mcap.reader import make_reader
    try:
        with p.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception as exc:
        raise BagError(f"{p}: cannot read the MCAP summary: {exc}") from exc
    if summary is None:
        raise BagError(f"{p}: MCAP file has a footer but no summary")
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    topics = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        topics[ch.topic] = TopicInfo(ch.topic, schema.name if schema else "", int(counts.get(cid, 0)),
                                     ch.metadata.get("offered_qos_profiles", ""))
    st = summary.statistics
    n = st.message_count if st else 0
    return BagInfo(str(p), topics, metadata, False, st.message_start_time if n else None,
                   st.message_end_time if n else None, n)


def _iter_complete(p: Path, topics, start, end):
    from rosbags.highlevel import AnyReader
    try:
        reader = AnyReader([p])
        reader.open()
    except Exception as exc:
        raise BagError(f"{p}: rosbags cannot open it: {exc}") from exc
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        conv = _Converter(reader.typestore)
        stop = None if end is None else int(end) + 1
        for conn, t, raw in reader.messages(connections=conns, start=start, stop=stop):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise BagError(f"{p}: cannot decode a {conn.msgtype} message on {conn.topic} "
                               f"at {t} ns: {exc}") from exc
            yield conn.topic, conn.msgtype, t, conv(msg)
    finally:
        reader.close()


# ----------------------------------------------------------------------------------------------
# Truncated files: record scan
# ----------------------------------------------------------------------------------------------
@dataclass
class _Scan:
    schemas: dict = field(default_factory=dict)       # id -> Schema
    channels: dict = field(default_factory=dict)      # id -> Channel
    messages: list = field(default_factory=list)      # (log_time, order, channel, data, publish, seq)
    metadata: dict = field(default_factory=dict)
    torn: int = 0
    problem: str = ""


def _scan(p: Path) -> _Scan:
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    out = _Scan()
    data = p.read_bytes()
    pos = 8
    order = 0

    def take(rec):
        nonlocal order
        if isinstance(rec, Schema):
            out.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            out.channels[rec.id] = rec
        elif isinstance(rec, Message):
            out.messages.append((rec.log_time, order, rec.channel_id, rec.data, rec.publish_time,
                                 rec.sequence))
            order += 1

    while pos < len(data):
        if pos + 9 > len(data):
            out.torn, out.problem = 1, "torn record header at the end"
            break
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        body_start, body_end = pos + 9, pos + 9 + length
        if body_end > len(data):
            out.torn, out.problem = 1, f"record (opcode 0x{opcode:02x}) cut off at the end"
            break
        stream = ReadDataStream(io.BytesIO(data[body_start:body_end]))
        try:
            if opcode == Opcode.CHUNK:
                chunk = Chunk.read(stream)
                for rec in breakup_chunk(chunk, validate_crc=True):
                    take(rec)
            elif opcode == Opcode.SCHEMA:
                take(Schema.read(stream))
            elif opcode == Opcode.CHANNEL:
                take(Channel.read(stream))
            elif opcode == Opcode.MESSAGE:
                take(Message.read(stream, length))
            elif opcode == Opcode.METADATA:
                m = Metadata.read(stream)
                out.metadata[m.name] = dict(m.metadata)
            elif opcode == Opcode.FOOTER:
                break
        except Exception as exc:        # a complete-length but corrupt record: stop there
            out.torn, out.problem = 1, f"corrupt record (opcode 0x{opcode:02x}) at byte {pos}: {exc}"
            break
        pos = body_end
    return out


def _scan_info(p: Path, scan: _Scan) -> BagInfo:
    counts = {}
    for _, _, cid, *_ in scan.messages:
        counts[cid] = counts.get(cid, 0) + 1
    topics = {}
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        topics[ch.topic] = TopicInfo(ch.topic, schema.name if schema else "", counts.get(cid, 0),
                                     ch.metadata.get("offered_qos_profiles", ""))
    times = [m[0] for m in scan.messages]
    return BagInfo(str(p), topics, scan.metadata, True, min(times) if times else None,
                   max(times) if times else None, len(times), scan.torn)


def _iter_scanned(p: Path, scan: _Scan, topics, start, end):
    schemas = {s.name: s.data.decode("utf-8") for s in scan.schemas.values() if s.encoding == "ros2msg"}
    try:
        ts = _typestore_from_schemas(schemas)
    except Exception as exc:
        raise BagError(f"{p}: cannot parse the schemas stored in the file: {exc}") from exc
    conv = _Converter(ts)
    chan = {}
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        if schema is None or ch.message_encoding != "cdr":
            continue
        if topics is None or ch.topic in topics:
            chan[cid] = (ch.topic, schema.name)
    for t, _, cid, raw, *_ in sorted(scan.messages, key=lambda m: (m[0], m[1])):
        if cid not in chan or (start is not None and t < start) or (end is not None and t > end):
            continue
        topic, typ = chan[cid]
        try:
            msg = ts.deserialize_cdr(raw, typ)
        except Exception as exc:
            raise BagError(f"{p}: cannot decode a {typ} message on {topic} at {t} ns: {exc}") from exc
        yield topic, typ, t, conv(msg)


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------
def bag_info(path) -> BagInfo:
    """Topics (type, count, stored QoS), metadata records, time range; `truncated` when the file
    has no footer (then everything is from the complete records found)."""
    p, complete = _check_file(path)
    if complete:
        return _info_complete(p)
    return _scan_info(p, _scan(p))


def iter_messages(path, topics=None, start=None, end=None):
    """Yield (topic, type_name, log_time_ns, message_dict) in log-time order.
    `topics`: iterable of topic names (None: all); `start` / `end`: log-time bounds in ns,
    both inclusive (None: unbounded)."""
    p, complete = _check_file(path)
    topics = None if topics is None else set(topics)
    start = None if start is None else int(start)
    end = None if end is None else int(end)
    if complete:
        yield from _iter_complete(p, topics, start, end)
    else:
        yield from _iter_scanned(p, _scan(p), topics, start, end)


def _stamp(msg) -> float:
    st = msg["header"]["stamp"]
    return int(st["sec"]) + int(st["nanosec"]) * 1e-9


def _parse_agent_id(agent_id: str):
    m = _AGENT_ID.match(agent_id)
    if not m:
        return 0, 0, "unknown"
    return int(m["team"]), 0 if m["leader"] else int(m["j"]), "leader" if m["leader"] else "follower"


def _stack(rows: list, what: str, dropped: dict):
    """rows of 1-D arrays -> (N, n) float array. Rows whose length differs from the most common
    length are left out and counted in dropped[what]; returns (array, keep mask)."""
    if not rows:
        return np.zeros((0, 0)), np.zeros(0, dtype=bool)
    lens = np.array([len(r) for r in rows])
    vals, cnt = np.unique(lens, return_counts=True)
    n = int(vals[np.argmax(cnt)])
    keep = lens == n
    if not keep.all():
        dropped[what] = dropped.get(what, 0) + int((~keep).sum())
    arr = np.array([r for r, k in zip(rows, keep) if k], dtype=float).reshape(int(keep.sum()), n)
    return arr, keep


def load_run(path) -> RunData:
    """The recorded run as arrays (see run_data.py). Falls back to the record scan when the file
    has no footer (writer killed): `truncated=True`, all complete chunks read."""
    p, complete = _check_file(path)
    if complete:
        info = _info_complete(p)
        messages = _iter_complete(p, None, None, None)
    else:
        scan = _scan(p)
        info = _scan_info(p, scan)
        messages = _iter_scanned(p, scan, None, None, None)

    counts: dict = {}
    per_agent: dict = {}                 # agent_id -> kind -> list of msgs
    ref_t, ref_r01, ref_offsets, clock = [], [], [], []
    for topic, typ, _t, msg in messages:
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "/clock":
            c = msg["clock"]
            clock.append(int(c["sec"]) + int(c["nanosec"]) * 1e-9)
            continue
        if topic == "/formation/reference":
            ref_t.append(_stamp(msg))
            ref_r01.append(np.asarray(msg["r01"], dtype=float))
            ref_offsets.append({o["agent_id"]: np.asarray(o["offset"], dtype=float)
                                for o in msg["offsets"]})
            continue
        m = _AGENT_TOPIC.match(topic)
        if m:
            per_agent.setdefault(m["agent"], {}).setdefault(m["kind"], []).append(msg)

    dropped: dict = {}
    agents = {}
    for agent_id, kinds in per_agent.items():
        team, index, role = _parse_agent_id(agent_id)
        states = kinds.get("state", [])
        if states:
            s0 = states[0]
            team, index = int(s0["team"]), int(s0["index"])
            role = "leader" if int(s0["role"]) == 0 else "follower"
        a = AgentSeries(agent_id=agent_id, team=team, index=index, role=role)
        _fill(a, kinds, agent_id, dropped)
        agents[agent_id] = a
    agents = dict(sorted(agents.items(), key=lambda kv: (kv[1].team, kv[1].index, kv[0])))

    # reference: order by stamp; offsets aligned (NaN where an agent is absent from a sample)
    order = np.argsort(np.array(ref_t), kind="stable") if ref_t else np.zeros(0, dtype=int)
    reference_t = np.array(ref_t, dtype=float)[order] if ref_t else np.zeros(0)
    r01, keep = _stack([ref_r01[i] for i in order], "/formation/reference r01", dropped)
    reference_t = reference_t[keep] if ref_t else reference_t
    kept = [ref_offsets[i] for i, k in zip(order, keep) if k]
    offsets = {}
    ids = sorted({aid for o in kept for aid in o}, key=lambda a: (_parse_agent_id(a)[:2], a))
    for aid in ids:
        dims = {len(o[aid]) for o in kept if aid in o}
        n = max(dims)
        rows = np.full((len(kept), n), np.nan)
        for i, o in enumerate(kept):
            if aid in o and len(o[aid]) == n:
                rows[i] = o[aid]
            elif aid in o:
                dropped[f"/formation/reference offset {aid}"] = \
                    dropped.get(f"/formation/reference offset {aid}", 0) + 1
        offsets[aid] = rows

    run = RunData(path=str(p), agents=agents, reference_t=reference_t, r01=r01, offsets=offsets,
                  clock=np.array(clock, dtype=float), metadata=info.metadata,
                  message_counts=counts, truncated=not complete, dropped=dropped)
    return run


def _sorted_by_step(msgs):
    steps = np.array([int(m["step"]) for m in msgs], dtype=np.int64)
    order = np.argsort(steps, kind="stable")
    return [msgs[i] for i in order], steps[order]


def _fill(a: AgentSeries, kinds: dict, agent_id: str, dropped: dict) -> None:
    def block(kind, arrays):
        msgs = kinds.get(kind, [])
        if not msgs:
            return None
        msgs, steps = _sorted_by_step(msgs)
        t = np.array([_stamp(m) for m in msgs], dtype=float)
        keep_all = np.ones(len(msgs), dtype=bool)
        stacked = {}
        for name in arrays:
            arr, keep = _stack([np.asarray(m[name]) for m in msgs], f"/{agent_id}/{kind} {name}", dropped)
            stacked[name] = (arr, keep)
            keep_all &= keep
        out = {name: (arr if keep_all.all() else _reselect(arr, keep, keep_all))
               for name, (arr, keep) in stacked.items()}
        return msgs, steps, t, keep_all, out

    def sel(msgs, keep):
        return [m for m, k in zip(msgs, keep) if k]

    b = block("state", ["state"])
    if b:
        msgs, steps, t, keep, arr = b
        a.state_t, a.state_step, a.state = t[keep], steps[keep], arr["state"]
    b = block("command", ["torque"])
    if b:
        msgs, steps, t, keep, arr = b
        a.command_t, a.command_step, a.torque = t[keep], steps[keep], arr["torque"]
    b = block("diagnostics", ["tracking_error", "reference_state", "error_state", "feedback"])
    if b:
        msgs, steps, t, keep, arr = b
        ms = sel(msgs, keep)
        a.diag_t, a.diag_step = t[keep], steps[keep]
        a.tracking_error, a.reference_state = arr["tracking_error"], arr["reference_state"]
        a.error_state, a.feedback = arr["error_state"], arr["feedback"]
        a.position_error = np.array([float(m["position_error"]) for m in ms], dtype=float)
        a.compute_time_us = np.array([float(m["compute_time_us"]) for m in ms], dtype=float)
        a.dropped_inputs = np.array([int(m["dropped_inputs"]) for m in ms], dtype=np.int64)
        a.missed_deadlines = np.array([int(m["missed_deadlines"]) for m in ms], dtype=np.int64)
    b = block("injected", ["disturbance", "coupling"])
    if b:
        msgs, steps, t, keep, arr = b
        a.injected_t, a.injected_step = t[keep], steps[keep]
        a.disturbance, a.coupling = arr["disturbance"], arr["coupling"]


def _reselect(arr, keep, keep_all):
    """arr holds the rows where `keep`; return the rows where `keep_all` (a subset of keep)."""
    idx = np.flatnonzero(keep)
    pos = {int(i): r for r, i in enumerate(idx)}
    rows = [pos[int(i)] for i in np.flatnonzero(keep_all)]
    return arr[rows] if rows else arr[:0]


def recover(path, out_path, chunk_size: int = 1024 * 1024) -> BagInfo:
    """Rewrite a file without footer (writer killed) into a complete MCAP at `out_path` — same
    schemas, channels (with their QoS metadata), metadata records and raw CDR messages, up to the
    last complete chunk — so tools that need the summary (rosbags, `ros2 bag`) open it.
    A complete input is copied the same way. Returns the info of the input as read."""
    from mcap.writer import CompressionType, Writer

    from .mcap_writer import DEFAULT_COMPRESSION, LIBRARY
    p, complete = _check_file(path)
    if complete:
        scan = _scan(p)                       # the scan reads complete files too (stops at footer)
        info = _info_complete(p)
    else:
        scan = _scan(p)
        info = _scan_info(p, scan)
    out = Path(out_path)
    if out.resolve() == p.resolve():
        raise BagError(f"{p}: recover needs a different output path")
    comp = CompressionType.ZSTD if DEFAULT_COMPRESSION == "zstd" else CompressionType.NONE
    with out.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=comp)
        w.start(profile="ros2", library=LIBRARY)
        sid = {}
        for s in scan.schemas.values():
            sid[s.id] = w.register_schema(s.name, s.encoding, s.data)
        cid = {}
        for c in scan.channels.values():
            cid[c.id] = w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0),
                                           dict(c.metadata))
        for name, data in info.metadata.items():
            w.add_metadata(name, data)
        for t, _, c, raw, pub, seq in sorted(scan.messages, key=lambda m: (m[0], m[1])):
            if c in cid:
                w.add_message(cid[c], log_time=t, data=raw, publish_time=pub, sequence=seq)
        w.finish()
    return info
