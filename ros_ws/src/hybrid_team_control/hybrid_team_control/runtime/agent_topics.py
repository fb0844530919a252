"""The per-agent topics of a run, per agent or batched per team (processes.topics; NOTES N27).

per_agent (default, one topic per agent and kind):  /<agent_id>/state | command | diagnostics | injected
per_team  (one array message per team and step):     /team<i>/states | commands | diagnostics | injected

The elements of a per_team array are exactly the per_agent messages, so node logic does not
change: an `Outbox` takes one message per agent (`put`) and publishes it at once (per_agent) or
collects them into one array per team until `flush` (per_team); an `Inbox` calls
`callback(agent_id, msg)` per agent message either way, then `after_batch()` once per DDS sample.
"""
from __future__ import annotations

import time

from .messages import T_COMMAND, T_DIAG, T_INJECTED, T_STATE

# kind -> (per-agent type, per-agent topic leaf, array type, array topic leaf = array field name),
# in the order a run's topics are listed (Scenario.topics, the recorder)
KINDS = {
    "state": (T_STATE, "state", T_STATE + "Array", "states"),
    "injected": (T_INJECTED, "injected", T_INJECTED + "Array", "injected"),
    "command": (T_COMMAND, "command", T_COMMAND + "Array", "commands"),
    "diagnostics": (T_DIAG, "diagnostics", T_DIAG + "Array", "diagnostics"),
}


# the visualizer's standard topics (hybrid_team_sim/visualization.py; issue 17): global ones and,
# per agent, /<agent_id>/<leaf>
VIS_GLOBAL = {"/tf": "tf2_msgs/msg/TFMessage", "/formation/markers": "visualization_msgs/msg/MarkerArray"}
VIS_PER_AGENT = {"joint_states": "sensor_msgs/msg/JointState", "robot_description": "std_msgs/msg/String"}
LATCHED_LEAVES = ("robot_description",)       # transient local, depth 1 (as robot_state_publisher)


def visualization_topics(agent_ids) -> list:
    """[(topic, type)] the visualizer publishes for `agent_ids`: /tf, /formation/markers, then per
    agent /<agent_id>/joint_states and /<agent_id>/robot_description."""
    out = list(VIS_GLOBAL.items())
    for aid in agent_ids:
        out += [(f"/{aid}/{leaf}", typ) for leaf, typ in VIS_PER_AGENT.items()]
    return out


def is_latched_topic(topic: str) -> bool:
    """A transient-local visualization topic (a robot description)."""
    return topic.rsplit("/", 1)[-1] in LATCHED_LEAVES and topic.count("/") >= 2


def team_of(agent_id: str) -> int:
    """'team3/follower2' -> 3."""
    head = agent_id.split("/", 1)[0]
    if not head.startswith("team") or not head[4:].isdigit():
        raise ValueError(f"agent id {agent_id!r}: expected 'team<i>/...'")
    return int(head[4:])


def topic_of(kind: str, agent_id: str, per_team: bool) -> str:
    _, leaf, _, array_leaf = KINDS[kind]
    return f"/team{team_of(agent_id)}/{array_leaf}" if per_team else f"/{agent_id}/{leaf}"


class Outbox:
    """One kind of per-agent message leaving a node, for the agents `agent_ids`."""

    def __init__(self, node, kind: str, agent_ids, per_team: bool, qos):
        msg_type, _, array_type, self.field = KINDS[kind]
        self.kind, self.per_team = kind, bool(per_team)
        self.pubs = {}                                 # agent (per_agent) or team (per_team) -> publisher
        self.team = {a: team_of(a) for a in agent_ids}
        self._subscribed = {}
        if self.per_team:
            self.Array = node.message_type(array_type)
            for i in sorted(set(self.team.values())):
                self.pubs[i] = node.create_publisher(array_type, f"/team{i}/{self.field}", qos)
            self.pending = {i: [] for i in self.pubs}
        else:
            for a in agent_ids:
                self.pubs[a] = node.create_publisher(msg_type, topic_of(kind, a, False), qos)

    SUBSCRIBED_RECHECK_S = 0.2

    def subscribed(self, agent_id: str) -> bool:
        """Whether the agent's topic has a subscriber (re-checked every 0.2 s): messages no one
        receives need not be built. A subscriber that must see every sample (the launched
        recorder) is waited for before the start (`matched`), so none are lost (N27)."""
        key = self.team[agent_id] if self.per_team else agent_id
        now = time.monotonic()
        hit = self._subscribed.get(key)
        if hit is None or now - hit[1] > self.SUBSCRIBED_RECHECK_S:
            hit = self._subscribed[key] = (self.pubs[key].matched_count() > 0, now)
        return hit[0]

    def put(self, agent_id: str, msg) -> None:
        """per_agent: publish now; per_team: keep for the next `flush` of the agent's team."""
        if self.per_team:
            self.pending[self.team[agent_id]].append(msg)
        else:
            self.pubs[agent_id].publish(msg)

    def flush(self) -> int:
        """Publish each team's collected messages as one array (stamped like its last element);
        returns the number of arrays published (0 per_agent)."""
        if not self.per_team:
            return 0
        n = 0
        for i, items in self.pending.items():
            if items:
                self.pubs[i].publish(self.Array(header=items[-1].header, **{self.field: items}))
                self.pending[i] = []
                n += 1
        return n

    def matched(self, readers=1) -> bool:
        """Every topic has at least `readers` subscribers (an int, or per_team a dict team -> int)."""
        for key, pub in self.pubs.items():
            team = key if self.per_team else self.team[key]
            need = readers.get(team, 1) if isinstance(readers, dict) else readers
            if pub.matched_count() < need:
                return False
        return True


class Inbox:
    """One kind of per-agent message arriving at a node, for the agents `agent_ids`:
    `callback(agent_id, msg)` per message (per_agent: the topic's agent, whatever msg.agent_id
    says — the callback checks it; per_team: each element of team i's array whose agent_id is one
    of `agent_ids` in team i; other elements are counted in `foreign`), then `after_batch()`.
    With `run` (a RunIdentity, N40), a message of another run is dropped and counted there."""

    def __init__(self, node, kind: str, agent_ids, per_team: bool, qos, callback, after_batch=None, run=None):
        msg_type, _, array_type, field = KINDS[kind]
        self.callback, self.after_batch = callback, after_batch or (lambda: None)
        self.run = run
        self.foreign = 0
        self.subs, self.sub_agents = [], []      # subscription i carries the agents sub_agents[i]
        if per_team:
            for i in sorted({team_of(a) for a in agent_ids}):
                wanted_i = {a for a in agent_ids if team_of(a) == i}      # an element on the wrong team's topic is foreign
                self.subs.append(node.create_subscription(
                    array_type, f"/team{i}/{field}", lambda m, f=field, w=wanted_i: self._on_array(getattr(m, f), w), qos))
                self.sub_agents.append(tuple(a for a in agent_ids if team_of(a) == i))
        else:
            for a in agent_ids:
                self.subs.append(node.create_subscription(
                    msg_type, topic_of(kind, a, False), lambda m, a=a: self._on_one(a, m), qos))
                self.sub_agents.append((a,))

    def _on_one(self, agent_id, msg) -> None:
        if self.run is not None and not self.run.accepts(getattr(msg, "run_id", 0)):
            return
        self.callback(agent_id, msg)
        self.after_batch()

    def _on_array(self, items, wanted) -> None:
        callback, run = self.callback, self.run
        for m in items:
            aid = getattr(m, "agent_id", None)
            if aid not in wanted:
                self.foreign += 1
            elif run is None or run.accepts(getattr(m, "run_id", 0)):
                callback(aid, m)
        self.after_batch()

    def matched(self) -> bool:
        return all(s.matched_count() >= 1 for s in self.subs)

    def alive_counts(self) -> list:
        """Per subscription (in `sub_agents` order): its writers whose liveliness is asserted."""
        return [s.alive_count() for s in self.subs]
