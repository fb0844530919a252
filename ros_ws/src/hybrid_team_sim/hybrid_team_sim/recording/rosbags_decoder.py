"""The reference decoder of recording/bag.py (`decoder="rosbags"`): a complete file read with
rosbags' AnyReader using only the schemas stored in it, a truncated one scanned record by record and
decoded with a rosbags typestore built from its schemas; messages as dicts; `load_run` from them."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hybrid_team_control.runtime.messages import role_of_code

from .run_data import AgentSeries, RunData
from .mcap_records import BagError, BagInfo, TopicInfo, _Scan, _scan
from .run_arrays import (STALE_FIELD, _AGENT_TOPIC, _parse_agent_id, _reference_arrays, _reselect, _stack, _stamp,
                         _team_array, _this_run, recorded_run_id)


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
            role = role_of_code(s0["role"])
        a = AgentSeries(agent_id=agent_id, team=team, index=index, role=role)
        _fill(a, kinds, agent_id, dropped, recorded_run_id(info.metadata))
        agents[agent_id] = a
    agents = dict(sorted(agents.items(), key=lambda kv: (kv[1].team, kv[1].index, kv[0])))

    reference_t, r01, offsets = _reference_arrays(ref_t, ref_r01, ref_offsets, dropped)
    run = RunData(path=str(p), agents=agents, reference_t=reference_t, r01=r01, offsets=offsets,
                  clock=np.array(clock, dtype=float), metadata=info.metadata,
                  message_counts=counts, truncated=not complete, dropped=dropped)
    return run


def _sorted_by_step(msgs):
    steps = np.array([int(m["step"]) for m in msgs], dtype=np.int64)
    order = np.argsort(steps, kind="stable")
    return [msgs[i] for i in order], steps[order]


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
