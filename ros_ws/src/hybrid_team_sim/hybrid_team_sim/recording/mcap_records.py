"""The MCAP file itself, read without decoding a message (used by recording/bag.py): is it an MCAP
file and complete (footer) or truncated; the info types (BagInfo, TopicInfo); the record-by-record
scan of a truncated file (chunks CRC-checked, the torn tail dropped); the raw message bytes by
channel, from one scan of the file's records (`_read_raw`)."""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np



MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4                       # opcode, length, 2 offsets, crc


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
            kind = "chunk" if opcode == 0x06 else f"record (opcode 0x{opcode:02x})"
            out.torn, out.problem = 1, f"corrupt {kind} at byte {pos}: {exc}"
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


# ----------------------------------------------------------------------------------------------
# Fast path: raw message bytes straight from the MCAP records, decoded with the CDR codec
# ----------------------------------------------------------------------------------------------
DECODERS = ("codec", "rosbags")
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER, _OP_METADATA = 0x03, 0x04, 0x05, 0x06, 0x02, 0x0C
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


def _read_raw(p: Path, complete: bool) -> tuple:
    """(_Raw, metadata) of a file, from one record-by-record scan (bench/mcap_read.py: faster than
    reading the chunk index and than mcap's readers, which raise on a truncated file; N42). A
    complete file (with its footer) whose scan stops before the footer is corrupt: a BagError."""
    raw = _raw_scan(p)
    if complete and raw.torn:
        raise BagError(f"{p}: {raw.problem} (before the footer: the file is corrupt, not cut off)")
    return raw, raw.metadata


def _channel_order(raw: _Raw, cid) -> tuple:
    """(log times sorted, permutation from file order or None when already sorted) of a channel: a
    stable sort by log time, which restricted to one channel is the global log-time/file order."""
    t = np.array(raw.times[cid], dtype=np.uint64)
    if t.size > 1 and not bool(np.all(t[1:] >= t[:-1])):
        perm = np.argsort(t, kind="stable")
        return t[perm], perm
    return t, None
