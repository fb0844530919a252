"""Replay of a recorded MCAP at recorded timing, like `ros2 bag play`.

`ReplaySchedule` is pure: from (topic, type_name, log_time_ns, message) tuples (`bag.iter_messages`)
it selects a window and topics and computes when (wall seconds after the start of playback) each
message is due, for a rate factor and optional looping; it also maps wall offsets back to recorded
time for `/clock`.  `Replayer` publishes a schedule through the transport node API.

Times: `start` / `end` are seconds after the bag start (the first recorded message, whatever its
topic), like `ros2 bag play --start-offset`; playback time 0 is the window start, so the first
message is due after its distance from there (divided by `rate`).  One pass lasts from the window
start to the last selected message; with `loop` the next pass starts right after it (at least
1 ms later), as `ros2 bag play --loop` does.  A `latched` (transient-local) topic whose last
message before the window start is among the messages given plays it at the window start, so that
a window cut after it still serves it (a robot description, the formation reference).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
_MIN_PERIOD_S = 1e-3
_EPS_S = 1e-7                 # 'due' tolerance (float rounding of wall offsets)


@dataclass(frozen=True)
class Entry:
    topic: str
    type_name: str
    log_time_ns: int
    message: object
    offset_s: float                    # due time within one pass [wall s]


class ReplaySchedule:
    def __init__(self, messages, rate: float = 1.0, start: float | None = None,
                 end: float | None = None, topics=None, loop: bool = False,
                 bag_start_ns: int | None = None, exclude_topics=(), latched=()):
        rate = float(rate)
        if not rate > 0 or not math.isfinite(rate):
            raise ValueError(f"rate {rate}: must be a positive finite factor")
        if start is not None and start < 0:
            raise ValueError(f"start {start}: must be >= 0 s")
        if end is not None and start is not None and end < start:
            raise ValueError(f"end {end} s is before start {start} s")
        self.rate, self.loop = rate, bool(loop)
        self.topics = None if topics is None else set(topics)
        exclude = set(exclude_topics)
        msgs = sorted(((int(t), i, topic, typ, m) for i, (topic, typ, t, m) in enumerate(messages)),
                      key=lambda x: (x[0], x[1]))
        first = msgs[0][0] if msgs else 0
        self.bag_start_ns = int(bag_start_ns) if bag_start_ns is not None else first
        self.window_start_ns = self.bag_start_ns + (0 if start is None else round(start * 1e9))
        self.window_end_ns = None if end is None else self.bag_start_ns + round(end * 1e9)
        entries, before = [], {}
        for t, _, topic, typ, m in msgs:
            if (self.topics is not None and topic not in self.topics) or topic in exclude:
                continue
            if t < self.window_start_ns:
                if topic in latched:
                    before[topic] = Entry(topic, typ, t, m, 0.0)
                continue
            if self.window_end_ns is not None and t > self.window_end_ns:
                continue
            entries.append(Entry(topic, typ, t, m, (t - self.window_start_ns) / 1e9 / rate))
        entries = sorted(before.values(), key=lambda e: e.log_time_ns) + entries
        self.entries = entries
        last = entries[-1].offset_s if entries else 0.0
        self.duration_s = last                                  # wall length of one pass
        self.period_s = max(last, _MIN_PERIOD_S)                # pass-to-pass offset when looping

    def __len__(self):
        return len(self.entries)

    @property
    def topic_types(self) -> dict:
        return {e.topic: e.type_name for e in self.entries}

    def due(self, index: int, loop_index: int = 0) -> float:
        """Wall offset [s] at which entries[index] of pass `loop_index` is due."""
        return self.entries[index].offset_s + loop_index * self.period_s

    def __iter__(self):
        """(wall offset s, loop index, Entry) in due order; endless when looping."""
        if not self.entries:
            return
        k = 0
        while True:
            base = k * self.period_s
            for e in self.entries:
                yield base + e.offset_s, k, e
            if not self.loop:
                return
            k += 1

    def recorded_time_ns(self, wall_offset_s: float) -> int:
        """Recorded log time that playback shows at `wall_offset_s` (for /clock); within one pass
        it stops at the last message, and wraps to the window start on each new pass."""
        w = max(0.0, float(wall_offset_s))
        if self.loop and self.entries:
            w = math.fmod(w, self.period_s)
        w = min(w, self.duration_s) if self.entries else 0.0
        return self.window_start_ns + round(w * self.rate * 1e9)

    def offsets(self) -> np.ndarray:
        return np.array([e.offset_s for e in self.entries])


# ----------------------------------------------------------------------------------------------
# Publishing
# ----------------------------------------------------------------------------------------------
def qos_from_yaml(text: str, topic: str = ""):
    """transport QosProfile for the first publisher in rosbag2 `offered_qos_profiles` YAML."""
    from hybrid_team_control.transport import qos
    from hybrid_team_control.runtime.agent_topics import is_latched_topic
    if (topic == "/formation/reference" or is_latched_topic(topic)) and not text:
        return qos.LATCHED
    if not text:
        return qos.CLOCK_PUBLISHER if topic == CLOCK_TOPIC else qos.STREAM
    import yaml
    try:
        items = yaml.safe_load(text) or []
        item = items[0]
    except Exception:
        return qos_from_yaml("", topic)
    ints = {"reliability": {1: "reliable", 2: "best_effort"},
            "durability": {1: "transient_local", 2: "volatile"},
            "history": {1: "keep_last", 2: "keep_all"}}
    defaults = {"reliability": "reliable", "durability": "volatile", "history": "keep_last"}
    values = {}
    for key, default in defaults.items():
        v = item.get(key, default)
        v = ints[key].get(v, default) if isinstance(v, int) else str(v).lower()
        values[key] = v if v in ints[key].values() else default
    depth = int(item.get("depth", 10) or 0)
    if values["history"] == "keep_last" and depth < 1:
        depth = 1 if values["durability"] == "transient_local" else 10
    return qos.QosProfile(values["reliability"], values["durability"], values["history"], depth)


def _plain(v):
    """numpy values -> Python values, recursively (for transport from_dict)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return bytes(v.tobytes()) if v.dtype == np.uint8 else v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


@dataclass
class ReplayStats:
    published: dict = field(default_factory=dict)     # topic -> messages published
    clock_published: int = 0
    loops: int = 0
    max_late_s: float = 0.0                           # worst lateness of a publish vs its due time
    stopped: bool = False                             # ended by the stop condition
    matched: bool = True                              # every publisher matched before starting

    @property
    def total(self) -> int:
        return sum(self.published.values())


class Replayer:
    """Publish a ReplaySchedule through a transport node.

    `topic_qos`: topic -> QosProfile (default: from `qos_from_yaml` of the recorded metadata if
    given in `recorded_qos`, else what our nodes offer: LATCHED for /formation/reference,
    CLOCK_PUBLISHER for /clock, STREAM otherwise);
    `clock_hz`: publish /clock (rosgraph_msgs/Clock, recorded log time) at this rate while
    playing (None: off); `wait_matched_s`: before starting, wait up to this long until every
    publisher has `min_subscribers` matched subscriptions; `delay_s`: then wait this long (lets
    discovery settle on the subscriber side too); `linger_s`: at the end, wait up to this long for
    reliable samples to be acknowledged.
    """

    def __init__(self, node, schedule: ReplaySchedule, topic_qos: dict | None = None,
                 recorded_qos: dict | None = None, clock_hz: float | None = None,
                 wait_matched_s: float = 0.0, delay_s: float = 0.0, linger_s: float = 0.5,
                 min_subscribers: int = 1, now=time.monotonic, sleep=time.sleep):
        from hybrid_team_control.transport import from_dict, qos
        self.node, self.schedule = node, schedule
        self._from_dict = from_dict
        self._now, self._sleep = now, sleep
        self.wait_matched_s, self.delay_s, self.linger_s = wait_matched_s, delay_s, linger_s
        self.min_subscribers = int(min_subscribers)
        if clock_hz is not None and not clock_hz > 0:
            raise ValueError(f"clock rate {clock_hz}: must be > 0 Hz")
        self.clock_hz = clock_hz
        self.publishers = {}
        recorded_qos = recorded_qos or {}
        for topic, typ in schedule.topic_types.items():
            q = (topic_qos or {}).get(topic)
            if q is None:
                q = qos_from_yaml(recorded_qos.get(topic, ""), topic)
            self.publishers[topic] = node.create_publisher(typ, topic, q)
        self.clock_pub = (node.create_publisher(CLOCK_TYPE, CLOCK_TOPIC, qos.CLOCK_PUBLISHER)
                          if clock_hz else None)

    def _convert(self, e: Entry):
        return self._from_dict(e.type_name, _plain(e.message), self.node.message_type)

    def _publish_clock(self, wall_offset: float, stats: ReplayStats):
        t = self.schedule.recorded_time_ns(wall_offset)
        msg = self._from_dict(CLOCK_TYPE, {"clock": {"sec": t // 1_000_000_000,
                                                     "nanosec": t % 1_000_000_000}},
                              self.node.message_type)
        self.clock_pub.publish(msg)
        stats.clock_published += 1

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until every publisher has at least `min_subscribers` matched subscriptions."""
        pubs = list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else [])
        end = self._now() + timeout_s
        while not all(p.matched_count() >= self.min_subscribers for p in pubs):
            if self._now() >= end:
                return False
            self._sleep(0.01)
        return True

    def run(self, stop=None, max_loops: int | None = None) -> ReplayStats:
        """Play until the schedule ends (or `max_loops` passes when looping) or `stop()` (a
        callable, or an object with is_set()) turns true."""
        stats = ReplayStats(published={t: 0 for t in self.publishers})
        should_stop = (stop.is_set if hasattr(stop, "is_set") else stop) or (lambda: False)
        if self.wait_matched_s > 0:
            stats.matched = self.wait_for_subscribers(self.wait_matched_s)
        if self.delay_s > 0:
            self._sleep(self.delay_s)
        t0 = self._now()
        clock_period = 1.0 / self.clock_hz if self.clock_hz else None
        next_clock = 0.0 if clock_period else math.inf
        if clock_period:
            self._publish_clock(0.0, stats)
            next_clock = clock_period
        for due, k, e in self.schedule:
            if max_loops is not None and k >= max_loops:
                break
            msg = self._convert(e)
            while True:                                       # wait, ticking /clock meanwhile
                if should_stop():
                    stats.stopped = True
                    return self._finish(stats)
                real = self._now() - t0
                now = real + _EPS_S
                if next_clock <= now and next_clock <= due:
                    self._publish_clock(real, stats)
                    next_clock += clock_period
                    if next_clock <= now:                     # fell behind: skip ticks
                        next_clock = now + clock_period
                    continue
                if now >= due:
                    break
                self._sleep(min(min(due, next_clock) - real, 0.05))   # > _EPS_S here
            self.publishers[e.topic].publish(msg)
            stats.published[e.topic] += 1
            stats.loops = k + 1
            stats.max_late_s = max(stats.max_late_s, self._now() - t0 - due)
        if clock_period:
            self._publish_clock(self._now() - t0, stats)
        return self._finish(stats)

    def _finish(self, stats: ReplayStats) -> ReplayStats:
        """Let reliable samples be acknowledged before the writers go away: the DDS writers'
        wait_for_acks where reachable (bounded by linger_s), else a plain linger_s sleep."""
        if self.linger_s <= 0:
            return stats
        end = self._now() + self.linger_s
        pubs = list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub else [])
        waits = [getattr(getattr(p, "_writer", None), "wait_for_acks", None) for p in pubs]
        if pubs and all(waits):
            for wait in waits:
                left = end - self._now()
                if left <= 0:
                    break
                try:
                    wait(int(left * 1e9))
                except Exception:                    # not acknowledged in time: nothing to add
                    pass
        else:
            self._sleep(self.linger_s)
        return stats
