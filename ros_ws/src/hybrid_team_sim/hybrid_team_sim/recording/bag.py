"""Reading recorded runs back: `load_run` (RunData arrays), `iter_messages` (for replay), `bag_info`.

Two decoders, chosen with `decoder=`:

* "codec" (default): the raw message bytes are read straight from the MCAP chunks (our own record
  reader: chunk index of the summary for a complete file, a record-by-record scan otherwise) and
  decoded with `hybrid_team_control.transport.cdr`, the CDR codec generated from our `.msg` files.
  A channel uses the codec only if the schema stored in the file describes the same layout as our
  `.msg` definition (field names, types, array kinds, for the type and every nested type); channels
  of other types or other versions of a type, and any message the codec rejects, are decoded with a
  `rosbags` typestore built from the schemas in the file.  `load_run` builds the arrays per
  agent/topic without per-message dicts: a channel whose messages all share one layout (same
  size, counts and strings: every channel of a normal recording) is decoded column-wise, one
  numpy view per field over all its messages, after the codec has decoded its first, middle and
  last message to exactly the same values (`_Columns`); any other channel message by message.
  The cyclic GC is paused while a file is decoded (millions of short-lived objects).
* "rosbags": the reference path.  A complete file (footer present) is read with
  `rosbags.highlevel.AnyReader` using only the schemas stored in the file (no type registry).  A
  file without summary/footer (the writer was killed) is scanned record by record with `mcap`'s
  record classes and decoded with a `rosbags` typestore built from its schemas.

Both give the same results: messages in log-time order (ties: file order), a truncated file read up
to its last complete chunk (chunks are CRC-checked, the torn tail dropped) and flagged `truncated`.

Per-team topics (processes.topics: per_team; /team<i>/states, /team<i>/injected, /team<i>/commands,
/team<i>/diagnostics with their array types): `load_run` explodes every array message, each element
taken as if it had been recorded on /<element.agent_id>/<state|injected|command|diagnostics> with the
array's log time (ties: file order, then position in the array), so a per-team recording gives the
same agents as the equivalent per-agent one (message_counts still count the topics of the file).
The fast decoder does it column-wise too: the messages of a team channel are grouped by layout
(size and strings), each group of >= 2 read as columns (`_Columns`, per element position), the
rest decoded message by message and the elements distributed.

Message dicts (`iter_messages`): nested dicts; sequences of messages as lists; numeric/bool arrays as
numpy arrays; strings as str; builtin_interfaces/Time as {"sec", "nanosec"}.
"""
from __future__ import annotations

import contextlib
import gc
import io
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .recorder import TEAM_TOPIC_TYPES, team_topic_kind
from .run_data import AgentSeries, RunData

# ControllerDiagnostics' count of stale-reference steps (recordings before issue 14 call it missed_deadlines)
STALE_FIELD = "stale_reference_steps"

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


def _walk_records(data: bytes, out, record) -> None:
    """The top-level records of an MCAP file's bytes, after the magic: `record(opcode, body_start,
    body_end)` for each (True: stop, e.g. at the footer). A torn record (the file cut inside it)
    or one `record` fails on (complete length, corrupt content) ends the walk with out.torn = 1
    and out.problem saying why: the rule both scanners share."""
    pos = 8
    while pos < len(data):
        if pos + 9 > len(data):
            out.torn, out.problem = 1, "torn record header at the end"
            return
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        body_start, body_end = pos + 9, pos + 9 + length
        if body_end > len(data):
            out.torn, out.problem = 1, f"record (opcode 0x{opcode:02x}) cut off at the end"
            return
        try:
            if record(opcode, body_start, body_end):
                return
        except Exception as exc:        # a complete-length but corrupt record: stop there
            out.torn, out.problem = 1, f"corrupt record (opcode 0x{opcode:02x}) at byte {pos}: {exc}"
            return
        pos = body_end


def _scan(p: Path) -> _Scan:
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    out = _Scan()
    data = p.read_bytes()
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

    def record(opcode, body_start, body_end) -> bool:
        stream = ReadDataStream(io.BytesIO(data[body_start:body_end]))
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            for rec in breakup_chunk(chunk, validate_crc=True):
                take(rec)
        elif opcode == Opcode.SCHEMA:
            take(Schema.read(stream))
        elif opcode == Opcode.CHANNEL:
            take(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            take(Message.read(stream, body_end - body_start))
        elif opcode == Opcode.METADATA:
            m = Metadata.read(stream)
            out.metadata[m.name] = dict(m.metadata)
        return opcode == Opcode.FOOTER

    _walk_records(data, out, record)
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
# Fast path: raw message bytes straight from the MCAP records, decoded with the CDR codec
# ----------------------------------------------------------------------------------------------
DECODERS = ("codec", "rosbags")
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER, _OP_METADATA = 0x03, 0x04, 0x05, 0x06, 0x02, 0x0C
_OP_CHUNK_INDEX, _OP_METADATA_INDEX = 0x08, 0x0D
_U64 = struct.Struct("<Q").unpack_from
_MSG_HEAD = struct.Struct("<HIQQ").unpack_from         # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQII").unpack_from      # start, end, uncompressed size, crc, len(compression)
_REC_HEAD = struct.Struct("<BQ").unpack_from           # opcode, record length
_MSG_CID_TIME = struct.Struct("<H4xQ").unpack_from     # channel_id, (sequence), log_time


@dataclass
class _Raw:
    """Raw messages of a file, per channel in file order (what the fast decoder starts from)."""
    schemas: dict = field(default_factory=dict)       # id -> (name, encoding, data bytes)
    channels: dict = field(default_factory=dict)      # id -> (topic, message_encoding, schema_id)
    times: dict = field(default_factory=dict)         # channel id -> [log_time]
    orders: dict = field(default_factory=dict)        # channel id -> [position in the file]
    datas: dict = field(default_factory=dict)         # channel id -> [CDR bytes]
    metadata: dict = field(default_factory=dict)
    torn: int = 0
    problem: str = ""


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        out = data
    elif compression == "zstd":
        import zstandard
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame
        out = lz4.frame.decompress(data)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(out) != size:
        raise ValueError(f"chunk decompressed to {len(out)} bytes, expected {size}")
    return out


def _walk_chunk(buf: bytes, times: dict, orders: dict, datas: dict, order: int, others: list) -> int:
    """Append the message records of a decompressed chunk to the per-channel lists; schema and
    channel records to `others`. Returns the number of messages; raises on a malformed chunk."""
    n = len(buf)
    pos = 0
    rec_head, msg_head = _REC_HEAD, _MSG_CID_TIME
    last, lt, lo, ld = None, None, None, None
    count = 0
    while pos < n:
        op, length = rec_head(buf, pos)
        b = pos + 9
        pos = b + length
        if op == _OP_MESSAGE:
            if length < 22:
                raise ValueError("message record too short")
            cid, t = msg_head(buf, b)
            if cid != last:
                last = cid
                lt = times.get(cid)
                if lt is None:
                    lt, lo, ld = times[cid], orders[cid], datas[cid] = [], [], []
                else:
                    lo, ld = orders[cid], datas[cid]
            lt.append(t)
            lo.append(order + count)
            ld.append(buf[b + 22:pos])
            count += 1
        elif op in (_OP_SCHEMA, _OP_CHANNEL):
            others.append((op, buf[b:pos]))
    if pos != n:
        raise ValueError("record runs past the end of the chunk")
    return count


def _chunk_records(rec: bytes, start: int, end: int, raw: _Raw, order: int) -> int:
    """Parse the chunk record body rec[start:end] into `raw` (all or nothing: a corrupt chunk
    raises before anything is added). Returns the next message order number."""
    import zlib
    _, _, size, crc, clen = _CHUNK_HEAD(rec, start)
    p = start + 32
    compression = rec[p:p + clen].decode("utf-8")
    p += clen
    (dlen,) = _U64(rec, p)
    p += 8
    if p + dlen > end:
        raise ValueError("chunk data exceeds the record")
    buf = _decompress(compression, rec[p:p + dlen], size)
    if crc and zlib.crc32(buf) != crc:
        raise ValueError("chunk CRC mismatch")
    others = []                                       # (opcode, body) of schemas/channels
    times, orders, datas = raw.times, raw.orders, raw.datas
    before = {cid: len(lst) for cid, lst in times.items()}
    try:
        count = _walk_chunk(buf, times, orders, datas, order, others)
        for op, body in others:
            _small_record(op, body, raw)
    except Exception:
        for cid in list(times):                       # all or nothing: undo this chunk's messages
            k = before.get(cid)
            if k is None:
                del times[cid], orders[cid], datas[cid]
            else:
                del times[cid][k:], orders[cid][k:], datas[cid][k:]
        raise
    return order + count


def _small_record(op: int, body: bytes, raw: _Raw) -> None:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Metadata, Schema
    stream = ReadDataStream(io.BytesIO(body))
    if op == _OP_SCHEMA:
        s = Schema.read(stream)
        raw.schemas[s.id] = (s.name, s.encoding, bytes(s.data))
    elif op == _OP_CHANNEL:
        c = Channel.read(stream)
        raw.channels[c.id] = (c.topic, c.message_encoding, c.schema_id)
    elif op == _OP_METADATA:
        m = Metadata.read(stream)
        raw.metadata[m.name] = dict(m.metadata)


def _raw_scan(p: Path) -> _Raw:
    """Record-by-record scan of the whole file (a truncated one: up to its last complete record),
    with the same rules as `_scan`: a torn or corrupt record ends the scan (torn = 1)."""
    out = _Raw()
    data = p.read_bytes()
    order = 0

    def record(opcode, body_start, body_end) -> bool:
        nonlocal order
        if opcode == _OP_CHUNK:
            order = _chunk_records(data, body_start, body_end, out, order)
        elif opcode == _OP_MESSAGE:
            cid, _, t, _ = _MSG_HEAD(data, body_start)
            if body_end - body_start < 22:
                raise ValueError("message record too short")
            out.times.setdefault(cid, []).append(t)
            out.orders.setdefault(cid, []).append(order)
            out.datas.setdefault(cid, []).append(data[body_start + 22:body_end])
            order += 1
        elif opcode in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
            _small_record(opcode, data[body_start:body_end], out)
        return opcode == _OP_FOOTER

    _walk_records(data, out, record)
    return out


def _summary_records(p: Path, f, raw: _Raw) -> list:
    """Schemas, channels and metadata (through the metadata index) of a complete file from its
    summary section, as mcap's reader reads them (record by record up to the footer) into `raw`.
    Returns the chunk index entries [(chunk start, chunk length)]."""
    size = f.seek(0, 2)
    footer_pos = size - 8 - _FOOTER_LEN
    f.seek(footer_pos)
    _, _, summary_start, _, _ = struct.unpack("<BQQQI", f.read(_FOOTER_LEN))
    if summary_start == 0:
        raise BagError(f"{p}: MCAP file has a footer but no summary")
    if not 8 <= summary_start <= footer_pos:
        raise ValueError(f"summary offset {summary_start} outside the file")
    f.seek(summary_start)
    data = f.read(footer_pos - summary_start)
    chunks, metadata_at = [], []
    pos = 0
    while pos < len(data):
        op, length = _REC_HEAD(data, pos)
        b, pos = pos + 9, pos + 9 + length
        if pos > len(data):
            raise ValueError("summary record cut off")
        if op in (_OP_SCHEMA, _OP_CHANNEL):
            _small_record(op, data[b:pos], raw)
        elif op == _OP_CHUNK_INDEX:
            chunks.append(struct.unpack_from("<QQ", data, b + 16))    # chunk start offset, length
        elif op == _OP_METADATA_INDEX:
            metadata_at.append(struct.unpack_from("<QQ", data, b))
    for offset, length in metadata_at:
        f.seek(offset)
        rec = f.read(length)
        if len(rec) < 9 or rec[0] != _OP_METADATA:
            raise ValueError(f"no metadata record at byte {offset}")
        (n,) = _U64(rec, 1)
        _small_record(_OP_METADATA, rec[9:9 + n], raw)
    return chunks


def _raw_complete(p: Path) -> _Raw:
    """Raw messages of a complete file: schemas, channels, metadata and the chunk index from the
    summary (as rosbags and mcap read them), the chunks read in file order."""
    raw = _Raw()
    with p.open("rb") as f:
        try:
            chunks = _summary_records(p, f, raw)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{p}: cannot read the MCAP summary: {exc}") from exc
        if not chunks:                                # unchunked: every record of the file
            scan = _raw_scan(p)
            if scan.torn:
                raise BagError(f"{p}: {scan.problem}")
            scan.schemas.update(raw.schemas)
            scan.channels.update(raw.channels)
            scan.metadata.update(raw.metadata)
            return scan
        order = 0
        for start, clen in sorted(chunks):
            f.seek(start)
            rec = f.read(clen)
            try:
                if len(rec) < 9 or rec[0] != _OP_CHUNK:
                    raise ValueError("no chunk record at the indexed offset")
                (length,) = _U64(rec, 1)
                if 9 + length > len(rec):
                    raise ValueError("chunk record shorter than its length")
                order = _chunk_records(rec, 9, 9 + length, raw, order)
            except Exception as exc:
                raise BagError(f"{p}: corrupt chunk at byte {start}: {exc}") from exc
    return raw


def _read_raw(p: Path, complete: bool) -> tuple:
    """(_Raw, metadata) of a file."""
    raw = _raw_complete(p) if complete else _raw_scan(p)
    return raw, raw.metadata


# -- choosing a decoder per channel
def _schema_sections(text: str, type_name: str) -> dict:
    """ros2msg schema text -> {normalized type name: .msg text} (the type and its nested types)."""
    from hybrid_team_control.transport import msg_defs
    parts = re.split(r"^=+[ \t]*\r?$", text, flags=re.M)
    out = {msg_defs.normalize(type_name): parts[0]}
    for part in parts[1:]:
        part = part.lstrip("\r\n")
        head, _, body = part.partition("\n")
        head = head.strip()
        if not head.startswith("MSG:"):
            raise ValueError(f"schema section without 'MSG:' line: {head!r}")
        out[msg_defs.normalize(head[4:].strip())] = body
    return out


def _layout_key(mdef) -> tuple:
    return tuple((f.name, f.type, f.is_array, f.array_size, f.upper_bound) for f in mdef.fields)


_CODEC_CACHE: dict = {}


def _codec_for(name: str, encoding: str, data: bytes):
    """The transport codec for a stored schema, or None when our .msg set does not know the type
    or describes another layout than the schema stored in the file."""
    key = (name, encoding, data)
    if key in _CODEC_CACHE:
        return _CODEC_CACHE[key]
    codec = None
    if encoding == "ros2msg":
        try:
            from hybrid_team_control.transport import cdr, msg_defs
            text = data.decode("utf-8")
            t = msg_defs.normalize(name)
            if text != msg_defs.schema_text(t):       # not our text: compare the layouts
                stored = _schema_sections(text, t)
                for dep in [t] + msg_defs.dependencies(t):
                    if dep not in stored or _layout_key(msg_defs.parse(stored[dep], dep)) != \
                            _layout_key(msg_defs.load(dep)):
                        raise ValueError(f"{dep}: stored layout differs from the .msg file")
            codec = cdr.codec(t)
        except Exception:               # noqa: BLE001 - unknown type / other version: rosbags
            codec = None
    _CODEC_CACHE[key] = codec
    return codec


class _Decoders:
    """Decoders of a file's channels: `channel(cid)` -> (topic, type, decode(raw, t) -> message
    object with the fields as attributes), `to_dict(obj)` -> the message dict. The codec where
    `_codec_for` allows it, else (and for any message the codec rejects) a rosbags typestore built
    from the file's schemas."""

    def __init__(self, p: Path, raw: _Raw):
        self.p = p
        self.raw = raw
        self._ts = None
        self._conv = None
        self.via = {}                                 # channel id -> "codec" | "rosbags"

    def typestore(self):
        if self._ts is None:
            schemas = {n: d.decode("utf-8") for n, e, d in self.raw.schemas.values() if e == "ros2msg"}
            try:
                self._ts = _typestore_from_schemas(schemas)
            except Exception as exc:
                raise BagError(f"{self.p}: cannot parse the schemas stored in the file: {exc}") from exc
            self._conv = _Converter(self._ts)
        return self._ts

    def channel(self, cid: int):
        """(topic, type_name, decode) for a readable channel, None for one without schema / not CDR."""
        ch = self.raw.channels.get(cid)
        if ch is None:
            return None
        topic, encoding, sid = ch
        schema = self.raw.schemas.get(sid)
        if schema is None or encoding != "cdr":
            return None
        name = schema[0]
        codec = _codec_for(*schema)
        self.via[cid] = "codec" if codec is not None else "rosbags"
        p = self.p

        def slow(data, t):
            try:
                return self.typestore().deserialize_cdr(data, name)
            except BagError:
                raise
            except Exception as exc:
                raise BagError(f"{p}: cannot decode a {name} message on {topic} at {t} ns: {exc}") from exc

        if codec is None:
            return topic, name, slow
        fast = codec.decode

        def decode(data, t):
            try:
                return fast(data)
            except Exception:           # noqa: BLE001 - what the codec rejects, rosbags may read
                return slow(data, t)
        return topic, name, decode

    def codec(self, cid: int):
        """The transport codec of a channel, None where rosbags decodes it."""
        ch = self.raw.channels.get(cid)
        schema = self.raw.schemas.get(ch[2]) if ch else None
        return _codec_for(*schema) if schema is not None and ch[1] == "cdr" else None

    def decode_all(self, cid: int, datas: list, times) -> list:
        """Decode a channel's messages (codec in one list comprehension; per message on failure)."""
        topic, name, decode = self.channel(cid)
        codec = self.codec(cid)
        if codec is not None:
            fast = codec.decode
            try:
                return [fast(d) for d in datas]
            except Exception:           # noqa: BLE001 - redo message by message (fallback / error)
                pass
        return [decode(d, int(t)) for d, t in zip(datas, times)]

    def to_dict(self, obj):
        """Decoded object -> the message dict of `iter_messages` (as the rosbags path gives it)."""
        if getattr(type(obj), "__ros_type__", None):
            return _codec_dict(obj)
        self.typestore()
        return self._conv(obj)


def _codec_dict(obj):
    """Light codec message -> nested dicts, as `_Converter` makes them from rosbags objects: nested
    messages as dicts, message sequences as lists, numeric arrays as (owned) numpy arrays, fixed
    uint8/byte/char arrays as numpy uint8 (rosbags' type for them)."""
    out = {}
    for name in obj._fields:
        v = getattr(obj, name)
        if getattr(type(v), "__ros_type__", None):
            v = _codec_dict(v)
        elif isinstance(v, list):
            v = [_codec_dict(x) if getattr(type(x), "__ros_type__", None) else x for x in v]
        elif isinstance(v, (bytes, bytearray)):
            v = np.frombuffer(bytes(v), dtype=np.uint8).copy()
        out[name] = v
    return out


def _channel_order(raw: _Raw, cid) -> tuple:
    """(log times sorted, permutation from file order or None when already sorted) of a channel: a
    stable sort by log time, which restricted to one channel is the global log-time/file order."""
    t = np.array(raw.times[cid], dtype=np.uint64)
    if t.size > 1 and not bool(np.all(t[1:] >= t[:-1])):
        perm = np.argsort(t, kind="stable")
        return t[perm], perm
    return t, None


# -- columnar decoding: one numpy view per field for a channel whose messages share one layout
_PRIM_CODE = {"bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h",
              "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q",
              "float32": "f", "float64": "d"}
_NATIVE = {c: np.dtype(np.bool_) if c == "?" else np.dtype("=" + c) for c in set(_PRIM_CODE.values())}


def _plan(type_name: str, row: bytes) -> tuple:
    """Walk one CDR message of `type_name` (XCDR1 little-endian, as transport/cdr.py writes it:
    primitives aligned to their size from the byte after the 4-byte header, strings and sequences
    with a uint32 count, nested structs inline). Returns (entries, counts, end): entries
    {path: (offset, code, n)}: a primitive (struct code; n None for a scalar, else the element
    count), a string (code "s", n its UTF-8 bytes), a sequence/array of messages (code "n", n the
    element count; its elements under path + (k,)); counts: the offsets of every uint32
    length/count; end: the offset after the last field. Raises on a short row."""
    from hybrid_team_control.transport import msg_defs
    entries, counts = {}, []
    size = len(row)

    def align(pos, a):
        return pos + (-(pos - 4) % a)

    def u32(pos):
        if pos + 4 > size:
            raise ValueError("row too short")
        counts.append(pos)
        return struct.unpack_from("<I", row, pos)[0], pos + 4

    def string(pos, path):
        n, pos = u32(align(pos, 4))
        if n < 1 or pos + n > size:
            raise ValueError("bad string length")
        entries[path] = (pos, "s", n - 1)
        return pos + n

    def walk(t, pos, path):
        for f in msg_defs.load(t).fields:
            p = path + (f.name,)
            if f.is_array:
                if f.array_size is None:
                    n, pos = u32(align(pos, 4))
                else:
                    n = f.array_size
                if f.type == "string":
                    for k in range(n):
                        pos = string(pos, p + (k,))
                elif f.is_primitive:
                    code = _PRIM_CODE[f.type]
                    k = struct.calcsize(code)
                    if n:
                        pos = align(pos, k)
                    entries[p] = (pos, code, n)
                    pos += k * n
                else:
                    entries[p] = (pos, "n", n)                    # number of nested elements
                    for k in range(n):
                        pos = walk(f.type, pos, p + (k,))
            elif f.type == "string":
                pos = string(pos, p)
            elif f.is_primitive:
                code = _PRIM_CODE[f.type]
                pos = align(pos, struct.calcsize(code))
                entries[p] = (pos, code, None)
                pos += struct.calcsize(code)
            else:
                pos = walk(f.type, pos, p)
            if pos > size:
                raise ValueError("row too short")
        return pos

    end = walk(type_name, 4, ())
    return entries, counts, end


class _Columns:
    """The messages of one channel as an (N, L) byte matrix with the field offsets of its (single)
    layout: `column(path)` is the field as an array over the messages (N,) or (N, n).

    Taken only when every message is plain little-endian CDR of the same size, with the same
    length/count fields (hence the same layout), the same strings and valid bools, and when the
    codec decodes the first, middle and last message to exactly these columns; any doubt raises
    ValueError (the caller then decodes message by message)."""

    def __init__(self, codec, datas: list):
        self.codec, self.datas, self.n = codec, datas, len(datas)
        sizes = set(map(len, datas))
        if len(sizes) != 1:
            raise ValueError("messages of different sizes")
        L = sizes.pop()
        self.M = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(self.n, L)
        if not (bool((self.M[:, 0] == 0).all()) and bool((self.M[:, 1] == 1).all())):
            raise ValueError("not all plain CDR little-endian")
        self.entries, counts, _ = _plan(codec.type_name, datas[0])
        for pos in counts:                             # same counts -> same layout in every row
            c = self.M[:, pos:pos + 4]
            if not bool((c == c[0]).all()):
                raise ValueError("layouts differ")
        for path, (pos, code, n) in self.entries.items():
            if code == "s":                            # the same text in every row (checked below)
                block = self.M[:, pos:pos + n]
                if not bool((block == block[0]).all()):
                    raise ValueError(f"{'.'.join(map(str, path))} differs between messages")
            elif code == "?" and not bool((self.M[:, pos:pos + (n or 1)] <= 1).all()):
                raise ValueError("a bool that is neither 0 nor 1")
        for i in sorted({0, self.n // 2, self.n - 1}):
            self._check(i)

    def _raw_column(self, path):
        pos, code, n = self.entries[path]
        k = struct.calcsize(code)
        w = k * (1 if n is None else n)
        block = np.array(self.M[:, pos:pos + w])                # owned, C-contiguous
        a = block.view(np.dtype("<" + code) if code != "?" else np.bool_)
        a = a.reshape(self.n) if n is None else a.reshape(self.n, n)
        return a.astype(_NATIVE[code], copy=False) if a.dtype != _NATIVE[code] else a

    def column(self, path):
        return self._raw_column(tuple(path))

    def count(self, path) -> int:
        return int(self.entries[tuple(path)][2])

    def string(self, path) -> str:
        """A string field (the same in every message)."""
        pos, _, n = self.entries[tuple(path)]
        return bytes(self.M[0, pos:pos + n]).decode("utf-8")

    def _check(self, i):
        """Row i as the codec decodes it == the columns (every field, bit for bit)."""
        msg = self.codec.decode(self.datas[i])
        for path, (pos, code, n) in self.entries.items():
            v = msg
            for p in path:
                v = v[p] if isinstance(p, int) else getattr(v, p)
            if code == "n":
                ok = len(v) == n
            elif code == "s":
                ok = v == bytes(self.M[i, pos:pos + n]).decode("utf-8")
            else:
                w = struct.calcsize(code) * (1 if n is None else n)
                mine = bytes(self.M[i, pos:pos + w])                 # little-endian, as stored
                want = bytes(v) if isinstance(v, (bytes, bytearray)) else \
                    np.asarray(v, dtype=np.dtype("<" + code) if code != "?" else np.bool_).tobytes()
                ok = mine == want
            if not ok:
                raise ValueError(f"columns disagree with the codec at {'.'.join(map(str, path))}")


class _ColTable:
    """A channel decoded column-wise (see _Columns); `objects()` decodes it message by message.
    `prefix`: the fields are those of a nested message, e.g. ("states", 2): the third element of
    every array message of a per-team channel."""

    def __init__(self, cols: _Columns, decode_all, prefix: tuple = ()):
        self.cols, self.n, self._decode_all, self.prefix = cols, cols.n, decode_all, tuple(prefix)

    def ints(self, name, default=None):
        if default is not None and self.prefix + (name,) not in self.cols.entries:
            return np.full(self.n, default, dtype=np.int64)
        return self.cols.column(self.prefix + (name,)).astype(np.int64)

    def floats(self, name, default=None):
        return self.cols.column(self.prefix + (name,)).astype(float)

    def has(self, name) -> bool:
        return self.prefix + (name,) in self.cols.entries

    def rows(self, name):
        return self.cols.column(self.prefix + ((name,) if isinstance(name, str) else tuple(name))
                                ).astype(float, copy=False)

    def first(self, name):
        return self.cols.column(self.prefix + (name,))[0].item()

    def time(self, field_path):
        sec = self.cols.column(self.prefix + field_path + ("sec",)).astype(float)
        nsec = self.cols.column(self.prefix + field_path + ("nanosec",)).astype(float)
        return sec + nsec * 1e-9

    def stamps(self):
        return self.time(("header", "stamp"))

    def objects(self):
        return self._decode_all()


class _ObjTable:
    """A channel decoded message by message (codec objects or rosbags objects)."""

    def __init__(self, msgs: list):
        self.msgs, self.n = msgs, len(msgs)

    def ints(self, name, default=None):
        if default is None:
            return np.array([int(getattr(m, name)) for m in self.msgs], dtype=np.int64)
        return np.array([int(getattr(m, name, default)) for m in self.msgs], dtype=np.int64)

    def floats(self, name, default=None):
        if default is None:
            return np.array([float(getattr(m, name)) for m in self.msgs], dtype=float)
        return np.array([float(getattr(m, name, default)) for m in self.msgs], dtype=float)

    def has(self, name) -> bool:
        return not self.msgs or hasattr(self.msgs[0], name)

    def rows(self, name):
        return [getattr(m, name) for m in self.msgs]

    def first(self, name):
        return getattr(self.msgs[0], name)

    def stamps(self):
        return np.array([_stamp_of(m) for m in self.msgs], dtype=float)

    def objects(self):
        return self.msgs


class _MergedTable:
    """Several tables of one agent and kind as one (elements of per-team arrays in several layout
    groups / channels, or a per-agent topic next to a per-team one): rows in (log time, file
    order, element index) order, as the reference path appends them. `pieces`: [(table, log
    times, file orders, element indices)], one entry per row of the table."""

    def __init__(self, pieces: list):
        self.parts = [pc[0] for pc in pieces]
        t = np.concatenate([np.asarray(pc[1], dtype=np.uint64) for pc in pieces])
        o = np.concatenate([np.asarray(pc[2], dtype=np.int64) for pc in pieces])
        e = np.concatenate([np.asarray(pc[3], dtype=np.int64) for pc in pieces])
        self.perm = np.lexsort((e, o, t))
        self.n = int(self.perm.size)

    def _cat(self, arrays):
        return np.concatenate(arrays)[self.perm]

    def ints(self, name, default=None):
        return self._cat([p.ints(name, default) for p in self.parts])

    def has(self, name) -> bool:
        return all(p.has(name) for p in self.parts)

    def floats(self, name, default=None):
        return self._cat([p.floats(name, default) for p in self.parts])

    def rows(self, name):
        parts = [p.rows(name) for p in self.parts]
        if all(isinstance(r, np.ndarray) and r.ndim == 2 for r in parts) and \
                len({r.shape[1] for r in parts}) == 1:
            return self._cat(parts)
        flat = [row for r in parts for row in r]
        return [flat[i] for i in self.perm.tolist()]

    def first(self, name):
        return self.ints(name)[0].item()

    def stamps(self):
        return self._cat([p.stamps() for p in self.parts])


_TEAM_ARRAY_CACHE: dict = {}


def _team_array(topic: str, type_name: str):
    """(array field, per-agent kind) for a per-team topic carrying its array type, else None."""
    key = (topic, type_name)
    if key in _TEAM_ARRAY_CACHE:                      # called per message by the reference path
        return _TEAM_ARRAY_CACHE[key]
    out = None
    tk = team_topic_kind(topic)
    if tk is not None:
        _, field_name, kind = tk
        from hybrid_team_control.transport import msg_defs
        try:
            ok = msg_defs.normalize(type_name) == TEAM_TOPIC_TYPES[field_name]
        except Exception:               # noqa: BLE001 - not a type name we know
            ok = False
        out = (field_name, kind) if ok else None
    if len(_TEAM_ARRAY_CACHE) < 10_000:
        _TEAM_ARRAY_CACHE[key] = out
    return out


def _layout_groups(codec, datas: list, max_groups: int = 64) -> list:
    """Index arrays partitioning a channel's messages into groups that probably share one layout:
    the same size and the same bytes where the first message of that size has its strings (the
    agent ids of a per-team array); beyond `max_groups` the rest in one group. Only a heuristic:
    `_Columns` checks each group."""
    sizes = np.fromiter(map(len, datas), dtype=np.int64, count=len(datas))
    groups = []
    for size in np.unique(sizes).tolist():
        idx = np.flatnonzero(sizes == size)
        if idx.size < 2:
            groups.append(idx)
            continue
        try:
            entries, _, _ = _plan(codec.type_name, datas[int(idx[0])])
        except Exception:               # noqa: BLE001 - not our layout: message by message
            groups.append(idx)
            continue
        spans = [(pos, n) for pos, code, n in entries.values() if code == "s" and n]
        if not spans:
            groups.append(idx)
            continue
        M = np.frombuffer(b"".join([datas[i] for i in idx.tolist()]), dtype=np.uint8).reshape(idx.size, size)
        key = np.concatenate([M[:, pos:pos + n] for pos, n in spans], axis=1)
        left = np.arange(idx.size)
        while left.size and len(groups) < max_groups:    # split off the rows like the first one
            same = (key[left] == key[left[0]]).all(axis=1)
            groups.append(idx[left[same]])
            left = left[~same]
        if left.size:                                    # too many layouts: message by message
            groups.append(idx[left])
    return groups


def _explode(dec, cid: int, t, orders, datas: list, field_name: str, out: dict) -> None:
    """The elements of a per-team channel's array messages (sorted by log time) as tables per
    agent: out[agent_id] += [(table, log times, file orders, element indices)]. Groups of >= 2
    messages with one layout column-wise (`_ColTable` per element position: no per-message work),
    the other messages decoded one by one (codec, else rosbags) and their elements distributed."""
    t = np.asarray(t, dtype=np.uint64)
    o = np.asarray(orders, dtype=np.int64)
    codec = dec.codec(cid)
    rest = np.arange(len(datas), dtype=np.int64)
    if codec is not None and len(datas) >= 2:
        left = []

        def no_objects():
            raise RuntimeError("element tables are not decoded to objects")
        for idx in _layout_groups(codec, datas):
            cols = None
            if idx.size >= 2:
                try:
                    cols = _Columns(codec, [datas[i] for i in idx.tolist()])
                    count = cols.count((field_name,))
                except Exception:       # noqa: BLE001 - any doubt: message by message
                    cols = None
            if cols is None:
                left.append(idx)
                continue
            ti, oi = t[idx], o[idx]
            for k in range(count):
                aid = cols.string((field_name, k, "agent_id"))
                out.setdefault(aid, []).append((_ColTable(cols, no_objects, (field_name, k)), ti, oi,
                                                np.full(idx.size, k, dtype=np.int64)))
        rest = np.sort(np.concatenate(left)) if left else rest[:0]
    if rest.size == 0:
        return
    msgs = dec.decode_all(cid, [datas[i] for i in rest.tolist()], t[rest])
    per: dict = {}
    for i, m in zip(rest.tolist(), msgs):
        for k, el in enumerate(getattr(m, field_name)):
            lst = per.get(el.agent_id)
            if lst is None:
                lst = per[el.agent_id] = ([], [], [])
            lst[0].append(el)
            lst[1].append(i)
            lst[2].append(k)
    for aid, (els, ii, kk) in per.items():
        ii = np.array(ii, dtype=np.int64)
        out.setdefault(aid, []).append((_ObjTable(els), t[ii], o[ii], np.array(kk, dtype=np.int64)))


def _table(codec, datas: list, decode_all):
    """_ColTable when the channel's messages share one layout (checked), else _ObjTable."""
    if codec is not None and len(datas) >= 2:
        try:
            return _ColTable(_Columns(codec, datas), decode_all)
        except Exception:               # noqa: BLE001 - any doubt: message by message
            pass
    return _ObjTable(decode_all())


def _iter_codec(p: Path, complete: bool, topics, start, end):
    raw, _ = _read_raw(p, complete)
    dec = _Decoders(p, raw)
    chans = {}
    for cid in raw.times:
        ch = dec.channel(cid)
        if ch is not None and (topics is None or ch[0] in topics):
            chans[cid] = ch
    if not chans:
        return
    # global order: stable by log time over file order; filtered by [start, end]
    all_t = np.concatenate([np.asarray(raw.times[c], dtype=np.uint64) for c in chans])
    all_o = np.concatenate([np.asarray(raw.orders[c], dtype=np.int64) for c in chans])
    all_c = np.concatenate([np.full(len(raw.times[c]), c, dtype=np.int64) for c in chans])
    all_i = np.concatenate([np.arange(len(raw.times[c]), dtype=np.int64) for c in chans])
    keep = np.ones(all_t.size, dtype=bool)
    if start is not None:
        keep &= all_t >= np.uint64(max(start, 0))
    if end is not None:
        keep &= (all_t <= np.uint64(end)) if end >= 0 else np.zeros(all_t.size, dtype=bool)
    idx = np.flatnonzero(keep)
    idx = idx[np.lexsort((all_o[idx], all_t[idx]))]
    for k in idx.tolist():
        cid, i = int(all_c[k]), int(all_i[k])
        topic, typ, decode = chans[cid]
        t = raw.times[cid][i]
        yield topic, typ, t, dec.to_dict(decode(raw.datas[cid][i], t))


@contextlib.contextmanager
def _gc_paused():
    """The cyclic GC off while a file's messages are decoded: millions of small, acyclic objects
    would otherwise trigger repeated full collections (several times the decoding itself)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------
def _decoder(decoder: str) -> str:
    if decoder not in DECODERS:
        raise ValueError(f"decoder {decoder!r}: expected one of {', '.join(DECODERS)}")
    return decoder


def bag_info(path) -> BagInfo:
    """Topics (type, count, stored QoS), metadata records, time range; `truncated` when the file
    has no footer (then everything is from the complete records found)."""
    p, complete = _check_file(path)
    if complete:
        return _info_complete(p)
    return _scan_info(p, _scan(p))


def iter_messages(path, topics=None, start=None, end=None, decoder: str = "codec"):
    """Yield (topic, type_name, log_time_ns, message_dict) in log-time order (ties: file order).
    `topics`: iterable of topic names (None: all); `start` / `end`: log-time bounds in ns,
    both inclusive (None: unbounded). `decoder`: "codec" (fast, default) or "rosbags" (reference)."""
    _decoder(decoder)
    p, complete = _check_file(path)
    topics = None if topics is None else set(topics)
    start = None if start is None else int(start)
    end = None if end is None else int(end)
    if decoder == "codec":
        yield from _iter_codec(p, complete, topics, start, end)
    elif complete:
        yield from _iter_complete(p, topics, start, end)
    else:
        yield from _iter_scanned(p, _scan(p), topics, start, end)


def load_run(path, decoder: str = "codec") -> RunData:
    """The recorded run as arrays (see run_data.py). Falls back to the record scan when the file
    has no footer (writer killed): `truncated=True`, all complete chunks read.
    `decoder`: "codec" (fast, default) or "rosbags" (the reference path); both give the same RunData."""
    _decoder(decoder)
    p, complete = _check_file(path)
    if decoder == "codec":
        with _gc_paused():
            return _load_run_codec(p, complete)
    return _load_run_rosbags(p, complete)             # as it always was (the reference)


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


def _load_run_rosbags(p: Path, complete: bool) -> RunData:
    """load_run with the reference decoder (rosbags AnyReader / record scan + rosbags typestore,
    messages as dicts)."""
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
        team = _team_array(topic, typ)
        if team is not None:            # per-team array: each element as on /<agent_id>/<kind>
            field_name, kind = team
            for el in msg[field_name]:
                per_agent.setdefault(el["agent_id"], {}).setdefault(kind, []).append(el)
            continue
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
        _fill(a, kinds, agent_id, dropped, recorded_run_id(info.metadata))
        agents[agent_id] = a
    agents = dict(sorted(agents.items(), key=lambda kv: (kv[1].team, kv[1].index, kv[0])))

    reference_t, r01, offsets = _reference_arrays(ref_t, ref_r01, ref_offsets, dropped)
    run = RunData(path=str(p), agents=agents, reference_t=reference_t, r01=r01, offsets=offsets,
                  clock=np.array(clock, dtype=float), metadata=info.metadata,
                  message_counts=counts, truncated=not complete, dropped=dropped)
    return run


def _reference_arrays(ref_t: list, ref_r01: list, ref_offsets: list, dropped: dict) -> tuple:
    """(reference_t, r01, offsets) of the /formation/reference samples (in log-time order): ordered
    by stamp; offsets aligned (NaN where an agent is absent from a sample)."""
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
    return reference_t, r01, offsets


def _stamp_of(m) -> float:
    st = m.header.stamp
    return int(st.sec) + int(st.nanosec) * 1e-9


def _load_run_codec(p: Path, complete: bool) -> RunData:
    """load_run with the fast decoder. Per channel: the raw messages sorted by log time; a channel
    whose messages all share one layout is decoded column-wise (`_Columns`: one numpy view per
    field, checked against the codec), any other message by message with the codec (or rosbags,
    see `_Decoders`). The arrays are then built per agent/topic without per-message dicts. Same
    result as the rosbags path (`_load_run_rosbags`), field by field."""
    raw, metadata = _read_raw(p, complete)
    dec = _Decoders(p, raw)
    per_topic: dict = {}
    for cid in raw.times:
        ch = dec.channel(cid)
        if ch is None:
            continue
        t, perm = _channel_order(raw, cid)
        datas, orders = raw.datas[cid], raw.orders[cid]
        if perm is not None:
            datas, orders = [datas[i] for i in perm], [orders[i] for i in perm]
        if datas:
            per_topic.setdefault(ch[0], []).append((cid, t, orders, datas))
    topics = []
    pieces: dict = {}                    # (agent_id, kind) -> [(table, log times, orders, elements)]
    for topic, parts in per_topic.items():
        first = min((int(x[1][0]), int(x[2][0])) for x in parts)
        arrays = [x for x in parts if _team_array(topic, dec.channel(x[0])[1])]
        if arrays:                                    # per-team topic: explode the arrays
            field_name, kind = _team_array(topic, dec.channel(arrays[0][0])[1])
            by_agent: dict = {}
            for cid, t, orders, datas in arrays:
                _explode(dec, cid, t, orders, datas, field_name, by_agent)
            for aid, lst in by_agent.items():
                pieces.setdefault((aid, kind), []).extend(lst)
            parts = [x for x in parts if not any(x is a for a in arrays)]
            topics.append((first, topic, sum(len(x[3]) for x in arrays), None))
            if not parts:
                continue
        if len(parts) == 1:
            cid, t, orders, datas = parts[0]
            relevant = topic in ("/clock", "/formation/reference") or _AGENT_TOPIC.match(topic)
            codec = dec.codec(cid) if relevant else None
            table = _table(codec, datas, lambda cid=cid, datas=datas, t=t: dec.decode_all(cid, datas, t))
        else:                                         # several channels on one topic: merge
            t = np.concatenate([x[1] for x in parts])
            o = np.concatenate([np.asarray(x[2], dtype=np.int64) for x in parts])
            allm = [m for x in parts for m in dec.decode_all(x[0], x[3], x[1])]
            idx = np.lexsort((o, t))
            t, orders, table = t[idx], o[idx].tolist(), _ObjTable([allm[i] for i in idx])
        if arrays:                                    # other channels on a per-team topic
            topics[-1] = (first, topic, topics[-1][2] + table.n, None)
        else:
            topics.append((first, topic, table.n, table))
        m = _AGENT_TOPIC.match(topic)
        if m:
            pieces.setdefault((m["agent"], m["kind"]), []).append(
                (table, t, orders, np.zeros(len(orders), dtype=np.int64)))
    topics.sort(key=lambda x: x[0])                   # topics in the order of their first message

    counts: dict = {}
    per_agent: dict = {}                 # agent_id -> kind -> table
    ref_t, ref_r01, ref_offsets, clock, ref_cols = [], [], [], np.zeros(0), None
    # agents in the order of their first message (or array element), as the reference path
    firsts = sorted((min((int(pc[1][0]), int(pc[2][0]), int(pc[3][0])) for pc in lst), key)
                    for key, lst in pieces.items())
    for _, (aid, kind) in firsts:
        lst = pieces[(aid, kind)]
        per_agent.setdefault(aid, {})[kind] = lst[0][0] if len(lst) == 1 else _MergedTable(lst)
    for _, topic, n, table in topics:
        counts[topic] = n
        if table is None:
            continue
        if topic == "/clock":
            clock = table.time(("clock",)) if isinstance(table, _ColTable) else \
                np.array([int(m.clock.sec) + int(m.clock.nanosec) * 1e-9 for m in table.msgs], dtype=float)
            continue
        if topic == "/formation/reference":
            ref_cols = _reference_columns(table)
            if ref_cols is None:
                ref_t, ref_r01, ref_offsets = _reference_lists(table)
            continue

    dropped: dict = {}
    agents = {}
    for agent_id, kinds in per_agent.items():
        team, index, role = _parse_agent_id(agent_id)
        states = kinds.get("state")
        if states is not None:
            team, index = int(states.first("team")), int(states.first("index"))
            role = "leader" if int(states.first("role")) == 0 else "follower"
        a = AgentSeries(agent_id=agent_id, team=team, index=index, role=role)
        _fill_tables(a, kinds, agent_id, dropped, recorded_run_id(metadata))
        agents[agent_id] = a
    agents = dict(sorted(agents.items(), key=lambda kv: (kv[1].team, kv[1].index, kv[0])))
    if ref_cols is not None:
        reference_t, r01, offsets = ref_cols
    else:
        reference_t, r01, offsets = _reference_arrays(ref_t, ref_r01, ref_offsets, dropped)
    return RunData(path=str(p), agents=agents, reference_t=reference_t, r01=r01, offsets=offsets,
                   clock=np.asarray(clock, dtype=float), metadata=metadata,
                   message_counts=counts, truncated=not complete, dropped=dropped)


def _reference_columns(table):
    """`_reference_arrays` of a column-wise /formation/reference (its messages all list the same
    agents in the same order, so no row is dropped or NaN): (reference_t, r01, offsets); None for
    a message-by-message table."""
    if not isinstance(table, _ColTable):
        return None
    cols = table.cols
    ids = [cols.string(("offsets", i, "agent_id")) for i in range(cols.count(("offsets",)))]
    t = table.stamps()
    order = np.argsort(t, kind="stable")
    last = {aid: i for i, aid in enumerate(ids)}     # a repeated agent: its last offset (as a dict)
    offsets = {aid: table.rows(("offsets", last[aid], "offset"))[order]
               for aid in sorted(last, key=lambda a: (_parse_agent_id(a)[:2], a))}
    return t[order], table.rows("r01")[order], offsets


def _reference_lists(table) -> tuple:
    """(stamps, r01 rows, [{agent_id: offset}]) of the /formation/reference messages."""
    msgs = table.objects()
    return ([_stamp_of(m) for m in msgs], [np.asarray(m.r01, dtype=float) for m in msgs],
            [{o.agent_id: np.asarray(o.offset, dtype=float) for o in m.offsets} for m in msgs])


def _fill_tables(a: AgentSeries, kinds: dict, agent_id: str, dropped: dict, run_id: int = 0) -> None:
    """`_fill` for decoded tables (`_ColTable` / `_ObjTable`)."""
    def block(kind, arrays):
        tab = kinds.get(kind)
        if tab is None or tab.n == 0:
            return None
        steps = tab.ints("step")
        order = np.argsort(steps, kind="stable")
        ident = bool(np.all(order == np.arange(order.size)))
        t = tab.stamps()
        if not ident:
            steps, t = steps[order], t[order]
        keep_all = np.ones(tab.n, dtype=bool)
        stacked = {}
        for name in arrays:
            rows = tab.rows(name)
            if isinstance(rows, np.ndarray):          # one layout: every row has the same length
                arr, keep = (rows if ident else rows[order]), np.ones(tab.n, dtype=bool)
            else:
                arr, keep = _stack(rows if ident else [rows[i] for i in order],
                                   f"/{agent_id}/{kind} {name}", dropped)
            stacked[name] = (arr, keep)
            keep_all &= keep
        if run_id and tab.has("run_id"):
            runs = tab.ints("run_id")
            keep_all &= _this_run((runs if ident else runs[order]), run_id, f"/{agent_id}/{kind}", dropped)
        out = {name: (arr if keep_all.all() else _reselect(arr, keep, keep_all))
               for name, (arr, keep) in stacked.items()}

        def scalar(col):                              # a per-message column, sorted and kept
            return (col if ident else col[order])[keep_all]
        return tab, scalar, steps[keep_all], t[keep_all], out

    b = block("state", ["state"])
    if b:
        tab, scalar, a.state_step, a.state_t, arr = b
        a.state = arr["state"]
        a.state_status = scalar(tab.ints("status", 0))                          # older bags: 0
    b = block("command", ["torque"])
    if b:
        _, _, a.command_step, a.command_t, arr = b
        a.torque = arr["torque"]
    b = block("diagnostics", ["tracking_error", "reference_state", "error_state", "feedback"])
    if b:
        tab, scalar, a.diag_step, a.diag_t, arr = b
        a.tracking_error, a.reference_state = arr["tracking_error"], arr["reference_state"]
        a.error_state, a.feedback = arr["error_state"], arr["feedback"]
        a.position_error = scalar(tab.floats("position_error"))
        a.compute_time_us = scalar(tab.floats("compute_time_us"))
        a.compute_cpu_us = scalar(tab.floats("compute_cpu_us", np.nan))        # older bags: NaN
        a.dropped_inputs = scalar(tab.ints("dropped_inputs"))
        a.stale_reference_steps = scalar(tab.ints(STALE_FIELD if tab.has(STALE_FIELD) else "missed_deadlines"))
    b = block("injected", ["disturbance", "coupling"])
    if b:
        _, _, a.injected_step, a.injected_t, arr = b
        a.disturbance, a.coupling = arr["disturbance"], arr["coupling"]


def _sorted_by_step(msgs):
    steps = np.array([int(m["step"]) for m in msgs], dtype=np.int64)
    order = np.argsort(steps, kind="stable")
    return [msgs[i] for i in order], steps[order]


def _this_run(runs, run_id: int, what: str, dropped: dict):
    """Mask of the messages of the recorded run (N40): another run's are left out and counted in
    dropped["<topic> other run"]."""
    mine = np.asarray(runs) == run_id
    if not mine.all():
        dropped[f"{what} other run"] = dropped.get(f"{what} other run", 0) + int((~mine).sum())
    return mine


def recorded_run_id(metadata: dict) -> int:
    """The run id the recorder stored (metadata hybrid_team/run_id, N40); 0 when none."""
    try:
        return int((metadata or {}).get("hybrid_team", {}).get("run_id", 0))
    except (TypeError, ValueError):
        return 0


def _fill(a: AgentSeries, kinds: dict, agent_id: str, dropped: dict, run_id: int = 0) -> None:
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
        if run_id and "run_id" in msgs[0]:
            keep_all &= _this_run([int(m["run_id"]) for m in msgs], run_id, f"/{agent_id}/{kind}", dropped)
        out = {name: (arr if keep_all.all() else _reselect(arr, keep, keep_all))
               for name, (arr, keep) in stacked.items()}
        return msgs, steps, t, keep_all, out

    def sel(msgs, keep):
        return [m for m, k in zip(msgs, keep) if k]

    b = block("state", ["state"])
    if b:
        msgs, steps, t, keep, arr = b
        a.state_t, a.state_step, a.state = t[keep], steps[keep], arr["state"]
        a.state_status = np.array([int(m.get("status", 0)) for m in sel(msgs, keep)], dtype=np.int64)  # older: 0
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
        a.compute_cpu_us = np.array([float(m.get("compute_cpu_us", np.nan)) for m in ms], dtype=float)   # older bags: NaN
        a.dropped_inputs = np.array([int(m["dropped_inputs"]) for m in ms], dtype=np.int64)
        a.stale_reference_steps = np.array([int(m.get(STALE_FIELD, m.get("missed_deadlines", 0))) for m in ms],
                                           dtype=np.int64)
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
