"""Recorder core (no transport): received messages -> BagWriter.

log_time = receive time (ns, `clock()`; wall clock by default, as rosbag2's receive timestamp),
publish_time = the message's header stamp (for rosgraph_msgs/Clock its `clock` field, for /tf and
/formation/markers their first element's; else the receive time).  Counts what was received, written and failed per topic, so a loss is visible.

Run topics: per agent (processes.topics: per_agent, `run_topics`) or batched per team
(processes.topics: per_team, `team_topics`): /team<i>/states, /team<i>/injected, /team<i>/commands,
/team<i>/diagnostics, array messages whose elements are exactly the per-agent messages
(bag.load_run explodes them back to the agents).
"""
from __future__ import annotations

import re
import struct
import sys
import threading
import time
from collections.abc import Mapping

from hybrid_team_control.runtime.agent_topics import KINDS, VIS_GLOBAL, VIS_PER_AGENT
from hybrid_team_control.transport import msg_defs

from .mcap_writer import BagWriteError, BagWriter, CdrEncodeError, default_qos_yaml
from .run_data import agent_topics

# per agent: kind -> type; per team (processes.topics: per_team): /team<i>/<suffix> -> array type,
# and the per-agent kind of its elements (the array field holding them is named like the suffix);
# both from runtime.agent_topics, in the order of agent_topics
AGENT_TOPIC_TYPES = {kind: msg_type for kind, (msg_type, _, _, _) in KINDS.items()}
GLOBAL_TOPICS = [("/clock", "rosgraph_msgs/msg/Clock"),
                 ("/formation/reference", "hybrid_team_msgs/msg/FormationReference")]
TEAM_TOPIC_TYPES = {suffix: array_type for _, _, array_type, suffix in KINDS.values()}
TEAM_TOPIC_KINDS = {suffix: kind for kind, (_, _, _, suffix) in KINDS.items()}
TEAM_TOPIC = re.compile(r"^/team(?P<team>\d+)/(?P<suffix>" + "|".join(TEAM_TOPIC_TYPES) + ")$")


def run_topics(agent_ids=(), clock: bool = True, reference: bool = True, teams=()) -> list:
    """[(topic, type_name)] of a run (run_data.py) for the given agent ids (per-agent topics) and
    team indices (per-team topics, `team_topics`)."""
    out = [t for t in GLOBAL_TOPICS if (t[0] != "/clock" or clock)
           and (t[0] != "/formation/reference" or reference)]
    for aid in agent_ids:
        for kind, topic in agent_topics(aid).items():
            out.append((topic, AGENT_TOPIC_TYPES[kind]))
    return out + team_topics(teams)


def team_topics(teams) -> list:
    """[(topic, type_name)] of the per-team topics (processes.topics: per_team) of the given team
    indices i (1-based): /team<i>/states, /team<i>/injected, /team<i>/commands, /team<i>/diagnostics."""
    out = []
    for i in teams:
        if isinstance(i, bool) or int(i) != i or int(i) < 1:
            raise ValueError(f"team index {i!r}: expected an integer >= 1")
        out += [(f"/team{int(i)}/{suffix}", typ) for suffix, typ in TEAM_TOPIC_TYPES.items()]
    return out


def team_topic_kind(topic: str) -> tuple | None:
    """(team index, array field = topic suffix, per-agent kind of the elements) of a per-team
    topic, None for any other topic."""
    m = TEAM_TOPIC.match(topic)
    if m is None:
        return None
    return int(m["team"]), m["suffix"], TEAM_TOPIC_KINDS[m["suffix"]]


def topic_type(topic: str) -> str | None:
    """Type of a known run topic (None if not one of run_data.py's topics, a per-team topic or one
    of the visualizer's)."""
    for t, typ in [*GLOBAL_TOPICS, *VIS_GLOBAL.items()]:
        if t == topic:
            return typ
    m = TEAM_TOPIC.match(topic)
    if m:
        return TEAM_TOPIC_TYPES[m["suffix"]]
    kind = topic.rsplit("/", 1)[-1]
    if topic.count("/") >= 2 and kind in AGENT_TOPIC_TYPES:
        return AGENT_TOPIC_TYPES[kind]
    if topic.count("/") >= 2 and kind in VIS_PER_AGENT:
        return VIS_PER_AGENT[kind]
    return None


def _stamp_ns(stamp) -> int | None:
    if stamp is None:
        return None
    sec, nsec = stamp.get("sec"), stamp.get("nanosec")
    if sec is None or nsec is None:
        return None
    ns = int(sec) * 1_000_000_000 + int(nsec)
    return ns if ns >= 0 else None


def _raw_stamp_ns(data, offset: int = 4) -> int | None:
    """Header stamp (or Clock.clock) of a little-endian CDR message: a builtin_interfaces/Time
    (int32 sec, uint32 nanosec) at `offset` (4: the first field, right after the 4-byte
    encapsulation header; 8: the first element of a leading sequence, `stamp_offset`)."""
    if len(data) < offset + 8 or data[1] != 1:
        return None
    if offset == 8 and not struct.unpack_from("<I", data, 4)[0]:
        return None                                  # an empty sequence: no stamp
    sec, nsec = struct.unpack_from("<iI", data, offset)
    return sec * 1_000_000_000 + nsec if sec >= 0 else None


_STAMPED = ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")


def stamp_offset(type_name: str) -> int | None:
    """Where the raw CDR of `type_name` holds its stamp: 4 when its first field is a Header or a
    Time (every run type, /clock), 8 when it is a sequence of such messages (tf2_msgs/TFMessage,
    visualization_msgs/MarkerArray: the first element's stamp), None otherwise (std_msgs/String:
    the receive time stands in)."""
    first = msg_defs.load(type_name).fields[0]
    if first.type in _STAMPED and not first.is_array:
        return 4
    if first.is_array and first.array_size is None and not first.is_primitive:
        inner = msg_defs.load(first.type).fields[0]
        if inner.type in _STAMPED and not inner.is_array:
            return 8
    return None


_DIRECT = object()        # default: encode message objects directly (no dict round trip)


class Recorder:
    """Write received messages of `topics` [(topic, type_name)] into `writer`.

    `to_dict`: message object -> dict (default: none, the CDR encoder reads the object's attributes;
    dicts pass through);
    `qos_yaml`: topic -> offered_qos_profiles YAML stored per channel (default: what our nodes
    offer, mcap_writer.default_qos_yaml); `strict`: re-raise encoding errors instead of counting
    them (I/O errors always raise: the recording cannot continue)."""

    def __init__(self, writer: BagWriter, topics, clock=time.time_ns, to_dict=None,
                 qos_yaml=None, strict: bool = False, log=None):
        self.writer = writer
        self.clock = clock
        self.strict = strict
        self._log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self._to_dict = _DIRECT if to_dict is None else to_dict
        self.topics = {}
        self._stamp_at = {}                          # topic -> offset of the raw stamp (stamp_offset)
        for topic, typ in topics:
            typ = msg_defs.normalize(typ)
            if topic in self.topics and self.topics[topic] != typ:
                raise ValueError(f"topic {topic} listed with two types: {self.topics[topic]}, {typ}")
            self.topics[topic] = typ
            self._stamp_at[topic] = stamp_offset(typ)
            q = (qos_yaml or {}).get(topic) if isinstance(qos_yaml, Mapping) else (
                qos_yaml(topic) if callable(qos_yaml) else None)
            writer.add_topic(topic, typ, q if q is not None else default_qos_yaml(topic))
        self.received = {t: 0 for t in self.topics}
        self.written = {t: 0 for t in self.topics}
        self.failed = {t: 0 for t in self.topics}
        self.last_error = {}
        self._lock = threading.Lock()
        self._closed = False

    def callback(self, topic: str):
        """A subscription callback that records `topic`."""
        if topic not in self.topics:
            raise KeyError(f"topic {topic} is not recorded by this Recorder")
        return lambda msg: self.on_message(topic, msg)

    def on_message(self, topic: str, msg, receive_time_ns: int | None = None) -> bool:
        """Record one message; returns True if written."""
        t = self.clock() if receive_time_ns is None else int(receive_time_ns)
        with self._lock:
            if self._closed:
                return False
            self.received[topic] += 1
            try:
                if isinstance(msg, (bytes, bytearray, memoryview)):
                    d = msg                      # raw CDR from the reader: the stamp read in place (N25)
                    at = self._stamp_at[topic]
                    pub = None if at is None else _raw_stamp_ns(msg, at)
                elif isinstance(msg, Mapping) or self._to_dict is not _DIRECT:
                    d = msg if isinstance(msg, Mapping) else self._to_dict(msg, self.topics[topic])
                    if "header" in d:
                        pub = _stamp_ns(d["header"].get("stamp") if isinstance(d["header"], Mapping)
                                        else None)
                    elif "clock" in d and isinstance(d["clock"], Mapping):
                        pub = _stamp_ns(d["clock"])
                    else:
                        pub = None
                else:                            # message object: encoded from its attributes
                    d = msg                      # (half the cost of going through a dict)
                    st = getattr(getattr(msg, "header", None), "stamp", None) or getattr(msg, "clock", None)
                    pub = None if st is None else int(st.sec) * 1_000_000_000 + int(st.nanosec)
                self.writer.write(topic, d, t, t if pub is None else pub)
            except BagWriteError:
                self.failed[topic] += 1
                raise
            except (CdrEncodeError, TypeError, ValueError, KeyError, AttributeError) as exc:
                self.failed[topic] += 1
                self.last_error[topic] = str(exc)
                if self.strict:
                    raise
                if self.failed[topic] in (1, 10, 100) or self.failed[topic] % 1000 == 0:
                    self._log(f"[recorder] {topic}: message not recorded "
                              f"({self.failed[topic]} so far): {exc}")
                return False
            self.written[topic] += 1
            return True

    def tick(self) -> None:
        """Call periodically: writes a chunk that has waited longer than the flush interval even
        when no new message arrives."""
        with self._lock:
            if self._closed:
                return
            self.writer.flush_if_due()

    def summary(self) -> dict:
        return {"path": str(self.writer.path),
                "received": dict(self.received), "written": dict(self.written),
                "failed": dict(self.failed),
                "total_received": sum(self.received.values()),
                "total_written": sum(self.written.values()),
                "total_failed": sum(self.failed.values())}

    def close(self) -> dict:
        """Close the writer (idempotent) and return the summary."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self.writer.close()
        return self.summary()
