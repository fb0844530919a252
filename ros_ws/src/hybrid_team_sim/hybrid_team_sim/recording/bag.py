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

Modules: mcap_records.py (the file, its records and raw bytes), codec_decoder.py (the fast path),
rosbags_decoder.py (the reference path), run_arrays.py (what both share); this one is the API.

Message dicts (`iter_messages`): nested dicts; sequences of messages as lists; numeric/bool arrays as
numpy arrays; strings as str; builtin_interfaces/Time as {"sec", "nanosec"}.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hybrid_team_control.runtime.messages import role_of_code

from .run_data import AgentSeries, RunData
from .codec_decoder import (_ColTable, _Decoders, _MergedTable, _ObjTable, _explode, _fill_tables, _gc_paused,
                            _iter_codec, _reference_columns, _reference_lists, _table)
from .mcap_records import DECODERS, BagError, BagInfo, TopicInfo, _channel_order, _check_file, _read_raw, _scan
from .rosbags_decoder import _info_complete, _iter_complete, _iter_scanned, _load_run_rosbags, _scan_info
from .run_arrays import STALE_FIELD, _AGENT_TOPIC, _parse_agent_id, _reference_arrays, _team_array, recorded_run_id

# the reading API; BagError .. STALE_FIELD are defined in the modules above and re-exported here
__all__ = ["bag_info", "iter_messages", "load_run", "recover", "BagError", "BagInfo", "TopicInfo", "DECODERS",
           "recorded_run_id", "STALE_FIELD"]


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


def _load_run_codec(p: Path, complete: bool) -> RunData:
    """load_run with the fast decoder. Per channel: the raw messages sorted by log time; a channel
    whose messages all share one layout is decoded column-wise (`_Columns`: one numpy view per
    field, checked against the codec), any other message by message with the codec (or rosbags,
    see `_Decoders`). The arrays are then built per agent/topic without per-message dicts. Same
    result as the rosbags path (`_load_run_rosbags`), field by field."""
    raw, metadata = _read_raw(p, complete)
    dec = _Decoders(p, raw)
    topics, pieces = _topic_tables(dec, _channels_by_topic(raw, dec))
    counts = {topic: n for _, topic, n, _ in topics}
    clock, ref_cols, ref_lists = _clock_and_reference(topics)
    dropped: dict = {}
    agents = _agent_series(_agent_tables(pieces), dropped, recorded_run_id(metadata))
    if ref_cols is not None:
        reference_t, r01, offsets = ref_cols
    else:
        reference_t, r01, offsets = _reference_arrays(*ref_lists, dropped)
    return RunData(path=str(p), agents=agents, reference_t=reference_t, r01=r01, offsets=offsets,
                   clock=np.asarray(clock, dtype=float), metadata=metadata,
                   message_counts=counts, truncated=not complete, dropped=dropped)


def _channels_by_topic(raw, dec) -> dict:
    """topic -> [(channel id, log times, orders, raw messages)], each channel sorted by log time."""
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
    return per_topic


def _topic_tables(dec, per_topic: dict) -> tuple:
    """([(first message, topic, count, table or None)] in the order of first messages, and
    (agent id, kind) -> [(table, log times, orders, elements)]): per-team arrays exploded per agent,
    several channels of one topic merged."""
    topics = []
    pieces: dict = {}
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
        t, orders, table = _one_table(dec, topic, parts)
        if arrays:                                    # other channels on a per-team topic
            topics[-1] = (first, topic, topics[-1][2] + table.n, None)
        else:
            topics.append((first, topic, table.n, table))
        m = _AGENT_TOPIC.match(topic)
        if m:
            pieces.setdefault((m["agent"], m["kind"]), []).append(
                (table, t, orders, np.zeros(len(orders), dtype=np.int64)))
    topics.sort(key=lambda x: x[0])                   # topics in the order of their first message
    return topics, pieces


def _one_table(dec, topic: str, parts: list) -> tuple:
    """(log times, orders, table) of a topic's channels: one channel column-wise where it can be,
    several merged message by message in (log time, order)."""
    if len(parts) == 1:
        cid, t, orders, datas = parts[0]
        relevant = topic in ("/clock", "/formation/reference") or _AGENT_TOPIC.match(topic)
        codec = dec.codec(cid) if relevant else None
        return t, orders, _table(codec, datas, lambda: dec.decode_all(cid, datas, t))
    t = np.concatenate([x[1] for x in parts])
    o = np.concatenate([np.asarray(x[2], dtype=np.int64) for x in parts])
    allm = [m for x in parts for m in dec.decode_all(x[0], x[3], x[1])]
    idx = np.lexsort((o, t))
    return t[idx], o[idx].tolist(), _ObjTable([allm[i] for i in idx])


def _agent_tables(pieces: dict) -> dict:
    """agent id -> kind -> table, agents in the order of their first message (or array element),
    as the reference path orders them."""
    per_agent: dict = {}
    firsts = sorted((min((int(pc[1][0]), int(pc[2][0]), int(pc[3][0])) for pc in lst), key)
                    for key, lst in pieces.items())
    for _, (aid, kind) in firsts:
        lst = pieces[(aid, kind)]
        per_agent.setdefault(aid, {})[kind] = lst[0][0] if len(lst) == 1 else _MergedTable(lst)
    return per_agent


def _clock_and_reference(topics: list) -> tuple:
    """(/clock times, the reference as columns or None, the reference as lists when not columns)."""
    clock, ref_cols, ref_lists = np.zeros(0), None, ([], [], [])
    for _, topic, _, table in topics:
        if table is None:
            continue
        if topic == "/clock":
            clock = table.time(("clock",)) if isinstance(table, _ColTable) else \
                np.array([int(m.clock.sec) + int(m.clock.nanosec) * 1e-9 for m in table.msgs], dtype=float)
        elif topic == "/formation/reference":
            ref_cols = _reference_columns(table)
            if ref_cols is None:
                ref_lists = _reference_lists(table)
    return clock, ref_cols, ref_lists


def _agent_series(per_agent: dict, dropped: dict, run_id: int) -> dict:
    """agent id -> AgentSeries filled from its tables (another run's samples counted in `dropped`),
    sorted by (team, index); team, index and role from the states where recorded."""
    agents = {}
    for agent_id, kinds in per_agent.items():
        team, index, role = _parse_agent_id(agent_id)
        states = kinds.get("state")
        if states is not None:
            team, index = int(states.first("team")), int(states.first("index"))
            role = role_of_code(int(states.first("role")))
        a = AgentSeries(agent_id=agent_id, team=team, index=index, role=role)
        _fill_tables(a, kinds, agent_id, dropped, run_id)
        agents[agent_id] = a
    return dict(sorted(agents.items(), key=lambda kv: (kv[1].team, kv[1].index, kv[0])))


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
