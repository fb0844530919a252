"""What both decoders share to turn recorded messages into RunData arrays (recording/bag.py): the
agent topic and id patterns, per-team array topics, rows of one length stacked (the others left
out and counted), the /formation/reference arrays, and the run-id filter (N40)."""
from __future__ import annotations

import re

import numpy as np

from .recorder import TEAM_TOPIC_TYPES, team_topic_kind


# ControllerDiagnostics' count of stale-reference steps (recordings before issue 14 call it missed_deadlines)
STALE_FIELD = "stale_reference_steps"
_AGENT_TOPIC = re.compile(r"^/(?P<agent>.+)/(?P<kind>state|injected|command|diagnostics)$")
_AGENT_ID = re.compile(r"^team(?P<team>\d+)/(?:(?P<leader>leader)|follower(?P<j>\d+))$")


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


def _reselect(arr, keep, keep_all):
    """arr holds the rows where `keep`; return the rows where `keep_all` (a subset of keep)."""
    idx = np.flatnonzero(keep)
    pos = {int(i): r for r, i in enumerate(idx)}
    rows = [pos[int(i)] for i in np.flatnonzero(keep_all)]
    return arr[rows] if rows else arr[:0]
