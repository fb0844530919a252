"""The fast decoder of recording/bag.py (`decoder="codec"`, the default): raw chunk bytes decoded
with our CDR codec where the file's schema has our layout (else rosbags), channels of one layout
read column-wise (`_Columns`), per-team arrays exploded per element, and the RunData fill."""
from __future__ import annotations

import contextlib
import gc
import re
import struct
from pathlib import Path

import numpy as np

from .run_data import AgentSeries
from .mcap_records import BagError, _Raw, _read_raw
from .run_arrays import STALE_FIELD, _parse_agent_id, _reselect, _stack, _stamp_of, _this_run
from .rosbags_decoder import _Converter, _typestore_from_schemas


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
