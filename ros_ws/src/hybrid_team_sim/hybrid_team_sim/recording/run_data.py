"""A recorded run as numpy arrays: what `bag.load_run` returns and the metrics/report consume.

Topics of a run (agent ids "team{i}/leader", "team{i}/follower{j}"):
  /clock                       rosgraph_msgs/msg/Clock
  /formation/reference         hybrid_team_msgs/msg/FormationReference   (transient local)
  /<agent_id>/state            hybrid_team_msgs/msg/AgentState           (plant simulator)
  /<agent_id>/injected         hybrid_team_msgs/msg/InjectedTerms        (plant simulator)
  /<agent_id>/command          hybrid_team_msgs/msg/AgentCommand         (agent controller)
  /<agent_id>/diagnostics      hybrid_team_msgs/msg/ControllerDiagnostics (agent controller)
Times are simulated time [s] from the message header stamps (not the recording clock).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def agent_topics(agent_id: str) -> dict:
    return {kind: f"/{agent_id}/{kind}" for kind in ("state", "injected", "command", "diagnostics")}


@dataclass
class AgentSeries:
    agent_id: str
    team: int                      # 1-based
    index: int                     # 0 leader, j follower
    role: str                      # "leader" | "follower"
    # /state: X_0 (6) or X_j (27), sorted by step
    state_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_step: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    state: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    state_status: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # AgentState.STATUS_*
    # /command: torques (2 or 12)
    command_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    command_step: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    torque: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    # /diagnostics
    diag_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diag_step: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tracking_error: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))   # X~
    position_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reference_state: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # X_r (9)
    error_state: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))      # e~ (15 / 36)
    feedback: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))         # u (2 / 12)
    compute_time_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_cpu_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dropped_inputs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stale_reference_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # /injected: v (6 / 27) and the coupling term (6 / 27)
    injected_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    injected_step: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    disturbance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    coupling: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


@dataclass
class RunData:
    path: str
    agents: dict                   # agent_id -> AgentSeries, in team/index order
    reference_t: np.ndarray        # /formation/reference stamps
    r01: np.ndarray                # (N, 9)
    offsets: dict                  # agent_id -> (N, 9) offsets aligned with reference_t
    clock: np.ndarray              # /clock samples [s]
    metadata: dict                 # MCAP metadata records: name -> {key: value}; the scenario
                                   # YAML text is metadata["hybrid_team"]["scenario_yaml"]
    message_counts: dict           # topic -> messages read
    truncated: bool = False        # the file had no summary/footer (writer killed); read up to the
                                   # last complete chunk
    dropped: dict = field(default_factory=dict)  # "<topic> <field>" -> messages left out of the
                                   # arrays because that array's length differed from the
                                   # topic's usual length (e.g. injected malformed messages)

    def leaders(self) -> list:
        return [a for a in self.agents.values() if a.role == "leader"]

    def followers(self) -> list:
        return [a for a in self.agents.values() if a.role == "follower"]
