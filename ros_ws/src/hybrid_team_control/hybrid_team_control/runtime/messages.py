"""Building and reading our messages, the same for both transport backends."""
from __future__ import annotations

import math

import numpy as np

from ..models.roles import FOLLOWER, LEADER
from ..transport import msg_defs
from ..transport import qos as qos_mod

# /formation/reference: transient local with a history deep enough for the look-ahead window (N24)
REFERENCE_QOS = qos_mod.QosProfile(durability="transient_local", depth=256)
T_STATE = "hybrid_team_msgs/msg/AgentState"
T_COMMAND = "hybrid_team_msgs/msg/AgentCommand"
T_DIAG = "hybrid_team_msgs/msg/ControllerDiagnostics"
T_REF = "hybrid_team_msgs/msg/FormationReference"
T_OFFSET = "hybrid_team_msgs/msg/AgentOffset"
T_INJECTED = "hybrid_team_msgs/msg/InjectedTerms"
T_CLOCK = "rosgraph_msgs/msg/Clock"
T_TIME = "builtin_interfaces/msg/Time"
T_HEADER = "std_msgs/msg/Header"


def message_constants(type_name: str) -> dict:
    """name -> value of the constants a .msg file defines (the file is the one source of truth)."""
    return {c.name: c.value for c in msg_defs.load(type_name).constants}


_STATE_CONSTANTS = message_constants(T_STATE)
# AgentState.role and AgentState.status (hybrid_team_msgs/msg/AgentState.msg)
ROLE_CODES = {LEADER: _STATE_CONSTANTS["ROLE_LEADER"], FOLLOWER: _STATE_CONSTANTS["ROLE_FOLLOWER"]}
STATUS_INTEGRATED = _STATE_CONSTANTS["STATUS_INTEGRATED"]
STATUS_FROZEN = _STATE_CONSTANTS["STATUS_FROZEN"]
STATUS_HELD = _STATE_CONSTANTS["STATUS_HELD"]
STATUS_FALLBACK = _STATE_CONSTANTS["STATUS_FALLBACK"]


def role_code(role: str) -> int:
    """AgentState.role of a role name."""
    return ROLE_CODES[role]


def role_of_code(code: int) -> str:
    """The role name of an AgentState.role value (ROLE_LEADER, any other value a follower)."""
    return LEADER if int(code) == ROLE_CODES[LEADER] else FOLLOWER


def split_time(t: float) -> tuple:
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def wire_time(t: float) -> float:
    """t as a node reads it back from a header stamp (whole nanoseconds): what an in-process loop
    gives its controllers so that it matches the distributed run to the bit."""
    sec, nsec = split_time(t)
    return sec + nsec * 1e-9


class Factory:
    """Message constructors of one node's backend."""

    def __init__(self, node):
        self.node = node
        self.Time = node.message_type(T_TIME)
        self.Header = node.message_type(T_HEADER)
        self.State = node.message_type(T_STATE)
        self.Command = node.message_type(T_COMMAND)
        self.Diag = node.message_type(T_DIAG)
        self.Ref = node.message_type(T_REF)
        self.Offset = node.message_type(T_OFFSET)
        self.Injected = node.message_type(T_INJECTED)
        self.Clock = node.message_type(T_CLOCK)
        self._last_header = None
        # float64[] content: the DDS backend's codec takes a float64 array as it is (its bytes);
        # rclpy's message classes get a list
        self.floats = (lambda a: a) if getattr(node, "backend", "") == "dds" else (lambda a: a.tolist())

    def time(self, t: float):
        s, ns = split_time(t)
        return self.Time(sec=s, nanosec=ns)

    def header(self, t: float):
        """The header at simulated time t (the last one is reused: every agent's message of a
        step carries the same stamp; messages are not modified after they are built)."""
        last = self._last_header
        if last is not None and last[0] == t:
            return last[1]
        h = self.Header(stamp=self.time(t), frame_id="world")
        self._last_header = (t, h)
        return h


def vec(msg_field) -> np.ndarray:
    return np.asarray(msg_field, dtype=np.float64)


def finite_time(stamp) -> float:
    t = stamp_seconds(stamp)
    if not math.isfinite(t):
        raise ValueError("stamp not finite")
    return t
