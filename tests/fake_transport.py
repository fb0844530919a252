"""An in-memory transport with the node API the run-time classes use (transport/node.py's): every
node of a `Bus` lives in this process, a publish queues the message for every subscription of its
topic, and `spin_once` of any node delivers everything queued to every node, then runs each node's
`loop` hooks (what that node's main loop does between spins). So the lock-step simulator's wait
for commands runs the controllers' callbacks, deterministically, without threads or DDS.

Messages travel as the objects published (the message classes of the real types, transport/cdr.py).
"""
from __future__ import annotations

from collections import defaultdict

from hybrid_team_control.transport import cdr, msg_defs


class _Logger:
    def __init__(self, lines):
        self.lines = lines

    def _log(self, level, text):
        self.lines.append((level, text))

    def info(self, text):
        self._log("info", text)

    def warning(self, text):
        self._log("warning", text)

    def error(self, text):
        self._log("error", text)


class Bus:
    def __init__(self):
        self.nodes = []
        self.subs = defaultdict(list)          # topic -> [FakeSubscription]
        self.pubs = defaultdict(list)          # topic -> [FakePublisher]
        self.drop = None                       # optional predicate(topic, msg) -> True: lost
        self.sent = defaultdict(list)          # topic -> every message published

    def node(self, name: str) -> "FakeNode":
        n = FakeNode(self, name)
        self.nodes.append(n)
        return n

    def pump(self) -> int:
        ran, busy = 0, True
        while busy:
            busy = False
            for s in [s for subs in self.subs.values() for s in subs]:
                while s.queue:
                    s.callback(s.queue.pop(0))
                    ran += 1
                    busy = True
        for n in self.nodes:
            for hook in n.loop:
                hook()
        return ran


class FakePublisher:
    def __init__(self, bus, topic, node=None):
        self.bus, self.topic, self.published, self.node = bus, topic, 0, node
        self.alive = True              # its liveliness (a test "kills" the node: FakeNode.die)

    def publish(self, msg, timestamp=None):
        self.published += 1
        self.bus.sent[self.topic].append(msg)
        if self.bus.drop is not None and self.bus.drop(self.topic, msg):
            return
        for s in self.bus.subs[self.topic]:
            s.queue.append(msg)

    def matched_count(self) -> int:
        return len(self.bus.subs[self.topic])


class FakeSubscription:
    def __init__(self, bus, topic, callback):
        self.bus, self.topic, self.callback, self.queue = bus, topic, callback, []

    def matched_count(self) -> int:
        return len(self.bus.pubs[self.topic])

    def alive_count(self) -> int:
        return sum(p.alive for p in self.bus.pubs[self.topic])


class FakeNode:
    backend = "fake"

    def __init__(self, bus: Bus, name: str):
        self.bus, self.name = bus, name
        self.loop = []                         # callables run after every delivery round
        self.log = []
        self._ok = True

    def message_type(self, type_name):
        return cdr.message_class(msg_defs.normalize(type_name))

    def create_publisher(self, type_name, topic, qos=None):
        p = FakePublisher(self.bus, topic, self)
        self.bus.pubs[topic].append(p)
        return p

    def create_subscription(self, type_name, topic, callback, qos=None, raw=False):
        s = FakeSubscription(self.bus, topic, callback)
        s.node = self
        self.bus.subs[topic].append(s)
        return s

    def spin_once(self, timeout_sec=None) -> int:
        return self.bus.pump()

    def ok(self) -> bool:
        return self._ok

    def die(self) -> None:
        """What kill -9 does to a node: its loop and callbacks stop and, one liveliness lease
        later, its writers are no longer alive (here at once)."""
        self.loop.clear()
        for subs in self.bus.subs.values():
            for sub in subs:
                if getattr(sub, "node", None) is self:
                    sub.callback = lambda msg: None
        for pubs in self.bus.pubs.values():
            for pub in pubs:
                if pub.node is self:
                    pub.alive = False

    def get_logger(self):
        return _Logger(self.log)
