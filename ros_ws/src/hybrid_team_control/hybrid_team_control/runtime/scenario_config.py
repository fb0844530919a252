"""The scenario YAML's sections as frozen dataclasses (issue 14 item 5): each `parse` validates one
section of the defaults-merged mapping and names the file and key of the first problem; nothing
downstream reads the YAML mapping. `runtime/scenario.py` assembles them into `ScenarioConfig`.
Units: SI (s, m, rad, Hz); counts are steps or samples as named.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..control.rejoin import RejoinPolicy
from ..models.roles import FOLLOWER, LEADER
from ..models.validation import positive_scalar, require_keys


class ScenarioError(ValueError):
    """A scenario file that cannot run; the message names the file and the key."""


LOCKSTEP_MODES = ("lockstep", "realtime")
FALLBACKS = ("safe_input", "hold")          # N39
CHANNEL_SETS = ("velocity", "all")
SIMULATOR_SPLITS = ("single", "per_team")
TOPIC_MODES = ("per_agent", "per_team")     # N27
GAIN_KINDS = ("hinf", "h2")                 # Theorem 3, Remark 5
INITIAL_ERROR_SIZE = {LEADER: 6, FOLLOWER: 3}   # leader: X_0 error; follower: its X_R error


def _integer(where: str, value, lo: int, hi: float | None = None) -> int:
    """An int (not a bool) in lo..hi, else ScenarioError naming `where`."""
    ok = not isinstance(value, bool) and isinstance(value, int) and value >= lo and (hi is None or value <= hi)
    if not ok:
        span = f"an integer in {lo}..{hi}" if hi is not None else f"an integer >= {lo}"
        raise ScenarioError(f"{where}: expected {span}, got {value!r}")
    return value


def _choice(where: str, value, allowed: tuple) -> str:
    if value not in allowed:
        names = " or ".join(repr(a) for a in allowed)
        raise ScenarioError(f"{where}: expected {names}, got {value!r}")
    return value


def number(where: str, value) -> float:
    """A finite int or float (not a bool), else ScenarioError naming `where`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def vector(where: str, value, size: int) -> tuple:
    """`size` finite numbers, else ScenarioError naming `where`."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: expected {size} numbers, got {value!r}") from None
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise ScenarioError(f"{where}: expected {size} finite numbers, got {value!r}")
    return tuple(a.tolist())


@dataclass(frozen=True)
class Rates:
    """rates: the control rate [Hz], the plant's integration step [s] (divides the control period)
    and how many steps the reference broadcaster runs ahead of /clock (N24)."""
    control: float
    integration_step: float
    reference_lookahead: int

    @property
    def control_period(self) -> float:
        return 1.0 / self.control

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Rates":
        rate = positive_scalar(f"{w}: rates.control", m["control"])
        h = positive_scalar(f"{w}: rates.integration_step", m["integration_step"])
        if h > 1.0 / rate + 1e-12:
            raise ScenarioError(f"{w}: rates.integration_step: {h} s is longer than the control period {1 / rate} s")
        sub = (1.0 / rate) / h
        if abs(sub - round(sub)) > 1e-6:
            raise ScenarioError(f"{w}: rates.integration_step: must divide the control period {1 / rate} s")
        la = _integer(f"{w}: rates.reference_lookahead", m["reference_lookahead"], 1, 200)
        return cls(rate, h, la)


@dataclass(frozen=True)
class Lockstep:
    """lockstep: `lockstep` (the simulator waits for every command, N24) or `realtime`; the wait per
    step and at the start [s, wall clock]; the command writers' liveliness lease [s] (N39)."""
    mode: str
    timeout: float
    start_timeout: float
    liveliness_lease: float

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Lockstep":
        mode = _choice(f"{w}: lockstep.mode", m["mode"], LOCKSTEP_MODES)
        timeout = positive_scalar(f"{w}: lockstep.timeout", m["timeout"])
        start = positive_scalar(f"{w}: lockstep.start_timeout", m["start_timeout"])
        lease = positive_scalar(f"{w}: lockstep.liveliness_lease", m["liveliness_lease"])
        if not 0.01 <= lease <= 60.0:
            raise ScenarioError(f"{w}: lockstep.liveliness_lease: expected 0.01 to 60 s, got {lease!r}")
        return cls(mode, timeout, start, lease)


_REJOIN_LIMITS = (("rejoin_speed", 1e-3, 10.0, "m/s"), ("rejoin_yaw_rate", 1e-3, 10.0, "rad/s"),
                  ("rejoin_min_time", 0.01, 600.0, "s"))


@dataclass(frozen=True)
class Failure:
    """failure: an agent whose controller is gone gets its last torque for `hold_steps` steps, then
    `fallback` (N39); a controller joining the running formation catches up by `rejoin` (N41)."""
    hold_steps: int
    fallback: str
    rejoin: RejoinPolicy

    @classmethod
    def parse(cls, m: Mapping, w: str, control_rate: float) -> "Failure":
        hs = _integer(f"{w}: failure.hold_steps", m["hold_steps"], 0, 100000)
        fallback = _choice(f"{w}: failure.fallback", m["fallback"], FALLBACKS)
        values = {}
        for key, lo, hi, unit in (*_REJOIN_LIMITS, ("rejoin_after_gap", 2.0 / control_rate, 600.0, "s")):
            v = positive_scalar(f"{w}: failure.{key}", m[key])
            if not lo <= v <= hi:
                raise ScenarioError(f"{w}: failure.{key}: expected {lo:g} to {hi:g} {unit}, got {m[key]!r}")
            values[key[len("rejoin_"):]] = v
        return cls(hs, fallback, RejoinPolicy(**values))


@dataclass(frozen=True)
class Plant:
    """plant: simulate the true models (+-10 % parameters, N5) or the nominal ones; the state bound
    beyond which an agent counts as diverged and is frozen."""
    model_mismatch: bool
    divergence_bound: float

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Plant":
        if not isinstance(m["model_mismatch"], bool):
            raise ScenarioError(f"{w}: plant.model_mismatch: expected true or false")
        return cls(m["model_mismatch"], positive_scalar(f"{w}: plant.divergence_bound", m["divergence_bound"]))


@dataclass(frozen=True)
class DisturbanceStep:
    """A step load `value` on the disturbed channels over [start, end) s (Section VI)."""
    start: float
    end: float
    value: float


@dataclass(frozen=True)
class Disturbance:
    """disturbance: white noise of `variance` plus step loads on `channels` (velocity rows or all)."""
    variance: float
    channels: str
    steps: tuple

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Disturbance":
        variance = positive_scalar(f"{w}: disturbance.variance", m["variance"], allow_zero=True)
        channels = _choice(f"{w}: disturbance.channels", m["channels"], CHANNEL_SETS)
        if not isinstance(m["steps"], list):
            raise ScenarioError(f"{w}: disturbance.steps: expected a list")
        steps = []
        for k, st in enumerate(m["steps"]):
            sw = f"{w}: disturbance.steps[{k}]"
            require_keys(st, ["start", "end", "value"], sw)
            a, b = number(f"{sw}.start", st["start"]), number(f"{sw}.end", st["end"])
            if not b > a >= 0:
                raise ScenarioError(f"{sw}: expected 0 <= start < end, got {a}, {b}")
            steps.append(DisturbanceStep(a, b, number(f"{sw}.value", st["value"])))
        return cls(variance, channels, tuple(steps))


@dataclass(frozen=True)
class Coupling:
    """coupling: f_{j,k,i}(X_j) = gain diag(X_j) on `channels` (Section VI, Assumption III.A.3)."""
    gain: float
    channels: str

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Coupling":
        channels = _choice(f"{w}: coupling.channels", m["channels"], CHANNEL_SETS)
        return cls(positive_scalar(f"{w}: coupling.gain", m["gain"], allow_zero=True), channels)


@dataclass(frozen=True)
class InitialError:
    """initial_error: each agent's start offset from its reference, per role or per agent id."""
    leader: tuple
    follower: tuple
    per_agent: tuple                      # ((agent id, vector), ...)

    def of(self, agent_id: str, role: str) -> tuple:
        return dict(self.per_agent).get(agent_id, self.leader if role == LEADER else self.follower)

    @classmethod
    def parse(cls, m: Mapping, w: str, agent_roles: Mapping[str, str]) -> "InitialError":
        leader = vector(f"{w}: initial_error.leader", m["leader"], INITIAL_ERROR_SIZE[LEADER])
        follower = vector(f"{w}: initial_error.follower", m["follower"], INITIAL_ERROR_SIZE[FOLLOWER])
        if not isinstance(m["per_agent"], dict):
            raise ScenarioError(f"{w}: initial_error.per_agent: expected a mapping agent id -> vector")
        per_agent = {}
        for aid, vec in m["per_agent"].items():
            if aid not in agent_roles:
                raise ScenarioError(f"{w}: initial_error.per_agent.{aid}: no such agent")
            per_agent[aid] = vector(f"{w}: initial_error.per_agent.{aid}", vec, INITIAL_ERROR_SIZE[agent_roles[aid]])
        return cls(leader, follower, tuple(per_agent.items()))


@dataclass(frozen=True)
class Respawn:
    """processes.respawn: restart a dead controller or leader_reference process at most
    `max_restarts` times, `backoff` s after the death, doubled per restart (N39)."""
    enabled: bool
    max_restarts: int
    backoff: float

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Respawn":
        if not isinstance(m["enabled"], bool):
            raise ScenarioError(f"{w}: processes.respawn.enabled: expected true or false, got {m['enabled']!r}")
        mr = _integer(f"{w}: processes.respawn.max_restarts", m["max_restarts"], 0, 1000)
        bo = positive_scalar(f"{w}: processes.respawn.backoff", m["backoff"], allow_zero=True)
        if bo > 600:
            raise ScenarioError(f"{w}: processes.respawn.backoff: expected 0 to 600 s, got {bo!r}")
        return cls(m["enabled"], mr, bo)


@dataclass(frozen=True)
class Processes:
    """processes: agents per controller process, one simulator or one per group of teams, topics
    per agent or batched per team (N27), respawn (N39)."""
    agents_per_process: int
    simulators: str
    teams_per_simulator: int
    topics: str
    respawn: Respawn

    @property
    def per_team_simulators(self) -> bool:
        return self.simulators == "per_team"

    @property
    def per_team_topics(self) -> bool:
        return self.topics == "per_team"

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Processes":
        app = _integer(f"{w}: processes.agents_per_process", m["agents_per_process"], 1)
        sims = _choice(f"{w}: processes.simulators", m["simulators"], SIMULATOR_SPLITS)
        tps = _integer(f"{w}: processes.teams_per_simulator", m["teams_per_simulator"], 1)
        topics = _choice(f"{w}: processes.topics", m["topics"], TOPIC_MODES)
        return cls(app, sims, tps, topics, Respawn.parse(m["respawn"], w))


@dataclass(frozen=True)
class Recording:
    """recording: the MCAP chunk size [bytes, uncompressed]."""
    chunk_size: int

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Recording":
        return cls(_integer(f"{w}: recording.chunk_size", m["chunk_size"], 1))


@dataclass(frozen=True)
class Visualization:
    """visualization: the visualizer node (issue 17) in the node set, and its rate [Hz of simulated
    time, at most the control rate]: /tf, joint states, robot descriptions, /formation/markers."""
    enabled: bool
    rate: float

    @classmethod
    def parse(cls, m: Mapping, w: str, control_rate: float) -> "Visualization":
        if not isinstance(m["enabled"], bool):
            raise ScenarioError(f"{w}: visualization.enabled: expected true or false, got {m['enabled']!r}")
        rate = positive_scalar(f"{w}: visualization.rate", m["rate"])
        if rate > control_rate:
            raise ScenarioError(f"{w}: visualization.rate: {rate:g} Hz is above the control rate {control_rate:g} Hz "
                                f"(the states arrive at most that often)")
        return cls(m["enabled"], rate)


@dataclass(frozen=True)
class Links:
    """links: each state and command lost with probability `drop` (issue 5, N25), seeded per agent
    from the scenario seed and `seed_offset`."""
    drop: float
    seed_offset: int

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Links":
        drop = positive_scalar(f"{w}: links.drop", m["drop"], allow_zero=True)
        if drop >= 1.0:
            raise ScenarioError(f"{w}: links.drop: expected a probability in [0, 1), got {drop}")
        return cls(drop, _integer(f"{w}: links.seed_offset", m["seed_offset"], 0))


@dataclass(frozen=True)
class Gains:
    """gains: the artifacts' folder, H-inf or H2, and how far the run's coupling may exceed the
    bound the design certified (a factor >= 1, N36)."""
    dir: str
    kind: str
    coupling_excess: float

    @classmethod
    def parse(cls, m: Mapping, w: str) -> "Gains":
        require_keys({k: v for k, v in m.items() if k != "coupling_excess"} if isinstance(m, dict) else m,
                     ["dir", "kind"], f"{w}: gains")
        kind = _choice(f"{w}: gains.kind", m["kind"], GAIN_KINDS)
        excess = number(f"{w}: gains.coupling_excess", m.get("coupling_excess", 1.0))
        if not excess >= 1.0:
            raise ScenarioError(f"{w}: gains.coupling_excess: expected a factor >= 1 (how far the run's coupling "
                                f"may exceed the design's bound), got {excess!r}")
        return cls(str(m["dir"]), kind, excess)


@dataclass(frozen=True)
class ScenarioConfig:
    """Every section of a validated scenario; the formation is held as the FormationPlan built from
    it (runtime/scenario.py)."""
    name: str
    duration: float
    seed: int
    rates: Rates
    lockstep: Lockstep
    failure: Failure
    plant: Plant
    disturbance: Disturbance
    coupling: Coupling
    initial_error: InitialError
    processes: Processes
    recording: Recording
    links: Links
    gains: Gains
    visualization: Visualization


def parse_sections(cfg: Mapping[str, Any], w: str, agent_roles: Mapping[str, str]) -> ScenarioConfig:
    """The typed sections of a defaults-merged scenario mapping `cfg` of the file `w`."""
    duration = positive_scalar(f"{w}: duration", cfg["duration"])
    rates = Rates.parse(cfg["rates"], w)
    lockstep = Lockstep.parse(cfg["lockstep"], w)
    failure = Failure.parse(cfg["failure"], w, rates.control)
    seed = _integer(f"{w}: seed", cfg["seed"], 0)
    plant = Plant.parse(cfg["plant"], w)
    disturbance = Disturbance.parse(cfg["disturbance"], w)
    coupling = Coupling.parse(cfg["coupling"], w)
    initial_error = InitialError.parse(cfg["initial_error"], w, agent_roles)
    links = Links.parse(cfg["links"], w)
    processes = Processes.parse(cfg["processes"], w)
    gains = Gains.parse(cfg["gains"], w)
    visualization = Visualization.parse(cfg["visualization"], w, rates.control)
    return ScenarioConfig(str(cfg["name"]), duration, seed, rates, lockstep, failure, plant, disturbance,
                          coupling, initial_error, processes, Recording.parse(cfg["recording"], w), links, gains,
                          visualization)
