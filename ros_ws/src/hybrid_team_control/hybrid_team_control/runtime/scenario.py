"""The scenario YAML: one file describes the teams, agents, initial conditions, formation (offsets,
obstacles), disturbance, coupling, rates and gains. It drives both the ROS 2 launch file and
`hybrid-team launch`; every error names the file, the key and the reason, before anything starts.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..control.gait_params import GaitParams
from ..control.rejoin import RejoinPolicy
from ..control.reference import FormationPlan
from ..models.params import load_biped, load_tractor_trailer, parse_yaml
from ..models.roles import FOLLOWER, LEADER
from ..models.validation import require_keys
from .scenario_config import ScenarioConfig, ScenarioError, parse_sections

__all__ = ["AgentSpec", "Scenario", "ScenarioConfig", "ScenarioError", "check_design_contract", "check_gains",
           "coupled_count", "load_scenario", "node_scenario"]

FORMAT_VERSION = 1
TOP_KEYS = {"version": True, "name": False, "duration": True, "seed": False, "rates": False,
            "lockstep": False, "gains": True, "plant": False, "disturbance": False, "coupling": False,
            "initial_error": False, "processes": False, "recording": False, "links": False, "formation": True,
            "gait": False, "failure": False, "visualization": False}
DEFAULTS = {
    "name": "scenario", "seed": 0,
    "rates": {"control": 100.0, "integration_step": 0.005, "reference_lookahead": 20},
    # liveliness_lease: the controllers' command writers assert liveliness with this lease (s,
    # wall clock); the simulator stops waiting for an agent whose writer lost it (NOTES N39)
    "lockstep": {"mode": "lockstep", "timeout": 1.0, "start_timeout": 60.0, "liveliness_lease": 0.5},
    # an agent whose controller is gone: its last torque held for hold_steps, then `fallback`:
    # safe_input (leader: brake to standstill, biped: hold the standing posture) or hold (N39);
    # a controller that joins a running formation (respawned, or no state for rejoin_after_gap s)
    # catches up from its agent's pose at most rejoin_speed m/s / rejoin_yaw_rate rad/s faster
    # than the formation, in at least rejoin_min_time s (N41)
    "failure": {"hold_steps": 20, "fallback": "safe_input", "rejoin_speed": 0.1, "rejoin_yaw_rate": 0.3,
                "rejoin_min_time": 1.0, "rejoin_after_gap": 0.5},
    "plant": {"model_mismatch": True, "divergence_bound": 1.0e4},
    "disturbance": {"variance": 0.0, "channels": "velocity", "steps": []},
    "coupling": {"gain": 0.0, "channels": "velocity"},
    "initial_error": {"leader": [0.0] * 6, "follower": [0.0] * 3, "per_agent": {}},
    # respawn: the launcher (and the ROS 2 launch file) restart a controller or leader_reference
    # process that died, at most max_restarts times each, backoff s after the death, doubled per
    # restart of the same process (N39)
    "processes": {"agents_per_process": 1, "simulators": "single", "teams_per_simulator": 1, "topics": "per_agent",
                  "respawn": {"enabled": False, "max_restarts": 3, "backoff": 1.0}},
    "recording": {"chunk_size": 262144},
    "links": {"drop": 0.0, "seed_offset": 1},   # lossy plant<->controller links (issue 5; N25)
    # the visualizer node (issue 17): /tf, joint states, robot descriptions, markers at `rate` Hz of
    # simulated time; off by default (the node set and the recording are then as before)
    "visualization": {"enabled": False, "rate": 30.0},
}
# the state rows that disturbance and coupling act on, per role and `channels` value
CHANNELS = {LEADER: {"velocity": slice(4, 6), "all": slice(0, 6)},
            FOLLOWER: {"velocity": slice(15, 27), "all": slice(0, 27)}}


@dataclass(frozen=True)
class AgentSpec:
    agent_id: str          # "team{i}/leader" | "team{i}/follower{j}"
    team: int
    index: int             # 0 leader, j follower
    role: str              # "leader" | "follower"
    gains: dict            # kind -> path of the gain artifact

    @property
    def namespace(self) -> str:
        return "/" + self.agent_id

    @property
    def node_name(self) -> str:
        return self.agent_id.replace("/", "_")


@dataclass
class Scenario:
    """A validated scenario: `config` holds every section typed (runtime/scenario_config.py),
    `gait_params` the followers' gait, `agents` the agents in team order; `raw` is the
    defaults-merged mapping, kept to write the effective scenario file the nodes read and to build
    a fresh formation plan per caller (`plan`: a plan caches its last evaluation)."""
    path: Path
    text: str
    raw: dict
    config: ScenarioConfig
    gait_params: GaitParams
    agents: list = field(default_factory=list)

    # ---------------------------------------------------------------- accessors
    @property
    def name(self) -> str:
        return self.config.name

    @property
    def duration(self) -> float:
        return self.config.duration

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def rates(self):
        return self.config.rates

    @property
    def lockstep(self):
        return self.config.lockstep

    @property
    def failure(self):
        return self.config.failure

    @property
    def processes(self):
        return self.config.processes

    @property
    def control_period(self) -> float:
        return self.config.rates.control_period

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.control_period))

    @property
    def gain_kind(self) -> str:
        return self.config.gains.kind

    @property
    def gains_dir(self) -> Path:
        return Path(self.config.gains.dir)

    @property
    def rejoin(self) -> RejoinPolicy:
        """How a controller joining the running formation catches up (failure.rejoin_*, N41)."""
        return self.config.failure.rejoin

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def agent(self, agent_id: str) -> AgentSpec:
        for a in self.agents:
            if a.agent_id == agent_id:
                return a
        raise ScenarioError(f"{self.path}: no agent '{agent_id}' (agents: {', '.join(self.agent_ids)})")

    @property
    def agent_ids(self) -> list:
        return [a.agent_id for a in self.agents]

    def plan(self) -> FormationPlan:
        """A new formation plan (27)-(30) of the scenario."""
        return FormationPlan.from_config(copy.deepcopy(self.raw["formation"]), load_tractor_trailer().d,
                                         where=f"{self.path}: formation")

    def initial_error(self, agent: AgentSpec) -> np.ndarray:
        return np.asarray(self.config.initial_error.of(agent.agent_id, agent.role), float)

    def initial_state(self, agent: AgentSpec, plan: FormationPlan | None = None) -> np.ndarray:
        """The agent at its reference at t = 0 plus the configured initial error; bipeds standing
        in the posture q* with V_h = 0."""
        plan = plan or self.plan()
        err = self.initial_error(agent)
        if agent.role == LEADER:
            r = plan.leader_input(agent.team, 0.0)
            return np.r_[r[:4] + err[:4], r[4:6] + err[4:6]]
        r = plan.follower_input(agent.team, agent.index, 0.0)
        return np.r_[load_biped().standing_posture, r[:3] + err, np.zeros(12)]

    @property
    def teams(self) -> list:
        """The team indices i (1-based), sorted."""
        return sorted({a.team for a in self.agents})

    @property
    def respawn(self):
        """processes.respawn (N39)."""
        return self.config.processes.respawn

    def command_qos(self, writer: bool):
        """The commands' QoS (NOTES N39): reliable, automatic liveliness with lockstep.liveliness_lease
        at both ends (a reader's requested lease must be >= the writer's offered one, and Fast DDS
        reports a lost writer only to a reader with a finite lease); the writer keeps
        STREAM_DEPTH samples (N38), the reader 10."""
        from ..transport import qos
        lease = self.config.lockstep.liveliness_lease
        return qos.QosProfile(depth=qos.STREAM_DEPTH if writer else 10, liveliness_lease=lease)

    @property
    def visualization(self):
        """visualization: the visualizer node and its rate (issue 17)."""
        return self.config.visualization

    def visualization_topics(self) -> list:
        """(topic, type) of what the visualizer publishes (empty when it is not enabled)."""
        from .agent_topics import visualization_topics
        return visualization_topics(self.agent_ids) if self.visualization.enabled else []

    @property
    def per_team_topics(self) -> bool:
        """processes.topics: per_team — states, commands, diagnostics and injected terms batched
        in one array message per team and step (N27)."""
        return self.config.processes.per_team_topics

    def topics(self) -> list:
        """(topic, type) of every topic of the run (what the recorder records)."""
        out = [("/clock", "rosgraph_msgs/msg/Clock"),
               ("/formation/reference", "hybrid_team_msgs/msg/FormationReference")]
        from .agent_topics import KINDS
        if self.per_team_topics:
            out += [(f"/team{i}/{array_leaf}", array_type) for i in self.teams
                    for _, _, array_type, array_leaf in KINDS.values()]
        else:
            out += [(f"/{a.agent_id}/{leaf}", msg_type) for a in self.agents
                    for msg_type, leaf, _, _ in KINDS.values()]
        return out + self.visualization_topics()

    def with_overrides(self, **over) -> "Scenario":
        """A copy with top-level values replaced (e.g. duration, gains kind), re-validated."""
        cfg = copy.deepcopy(self.raw)
        for key, value in over.items():
            if value is None:
                continue
            if key == "gain_kind":
                cfg["gains"]["kind"] = value
            elif key in ("duration", "seed", "name"):
                cfg[key] = value
            elif key == "visualize":
                cfg["visualization"]["enabled"] = bool(value)
            else:
                raise ScenarioError(f"override {key!r}: not supported")
        text = yaml.safe_dump(_public(cfg), sort_keys=False)
        return _build(self.path, text, cfg)


def _public(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if not k.startswith("_")}


def _merge_section(value, default: dict, where: str) -> dict:
    """`value` (a mapping or null) over `default`, unknown keys refused; nested sections with keys
    of their own merged the same way (processes.respawn; initial_error.per_agent is free-form)."""
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: expected a mapping, got {type(value).__name__}")
    require_keys({**default, **value}, list(default), where)      # unknown sub-keys
    out = {**copy.deepcopy(default), **value}
    for key, sub in default.items():
        if isinstance(sub, dict) and sub:
            out[key] = _merge_section(out[key], sub, f"{where}.{key}")
    return out


def _merge_defaults(cfg: dict, where: str) -> dict:
    out = copy.deepcopy(cfg)
    for key, dflt in DEFAULTS.items():
        if isinstance(dflt, dict):
            out[key] = _merge_section(out.get(key, {}), dflt, f"{where}: {key}")
        else:
            out.setdefault(key, dflt)
    return out


# |x| above this in a scenario (metres, seconds, gains, variances) is a typo, not a plan: refused
# before it overflows anything downstream (a 1e308 offset, an infinite keyframe time)
NUMBER_LIMIT = 1.0e6
_UNBOUNDED_KEYS = {"seed", "seed_offset", "chunk_size"}


def _check_numbers(node, where: str, key: str = "") -> None:
    """Every number of the scenario is finite and within +-NUMBER_LIMIT (but seeds and sizes)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _check_numbers(v, f"{where}{'.' if key else ': '}{k}", str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _check_numbers(v, f"{where}[{i}]", key)
    elif isinstance(node, (int, float)) and not isinstance(node, bool) and key not in _UNBOUNDED_KEYS:
        if not math.isfinite(node) or abs(node) > NUMBER_LIMIT:
            raise ScenarioError(f"{where}: {node!r} is out of range (finite, |x| <= {NUMBER_LIMIT:g})")


def _resolve_roots(base: Path) -> list:
    """Where a relative path of the scenario file `base` is looked for, in order: the scenario's
    folder, the working directory, then (`resources.data_roots`) the source checkout when running
    from it and the installed share/hybrid_team_control (found through the ament index or the
    install prefix), which holds design/gains like the repository root does."""
    from .. import resources
    out = []
    for root in (base.parent, Path.cwd(), *resources.data_roots()):
        if root not in out:
            out.append(root)
    return out


def _resolve(base: Path, p, key: str = "gains.dir") -> Path:
    """An absolute path as it is; a relative one against `_resolve_roots(base)`, the first that
    exists; none existing is a ScenarioError naming every place searched."""
    p = Path(str(p)).expanduser()
    if p.is_absolute():
        return p
    roots = _resolve_roots(base)
    for root in roots:
        if (root / p).exists():
            return (root / p).resolve()
    raise ScenarioError(f"{base}: {key}: {p} not found; searched " + ", ".join(str(r / p) for r in roots))


def _agents(plan: FormationPlan, gains_dir: Path) -> list:
    """The agents of the formation, team by team, leader first, with their artifact paths."""
    agents = []
    for i in range(1, plan.n_teams + 1):
        for j in range(0, plan.n_followers(i) + 1):
            role = LEADER if j == 0 else FOLLOWER
            aid = f"team{i}/leader" if j == 0 else f"team{i}/follower{j}"
            agents.append(AgentSpec(aid, i, j, role, {k: str(gains_dir / f"{role}_{k}.npz") for k in ("hinf", "h2")}))
    return agents


def _validated(path: Path, cfg: dict):
    """The defaults-merged mapping, its typed sections, the gait and the agents; every problem a
    ScenarioError naming the file and key (a value of the wrong kind that no check names is refused
    as malformed, never a traceback)."""
    w = str(path)
    try:
        require_keys(cfg, [k for k in TOP_KEYS if k in cfg or TOP_KEYS[k]], w)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if cfg["version"] != FORMAT_VERSION:
        raise ScenarioError(f"{w}: version: expected {FORMAT_VERSION}, got {cfg['version']!r}")
    try:
        cfg = _merge_defaults(cfg, w)
        _check_numbers(cfg, w)
        gait = GaitParams.from_mapping(cfg.get("gait"), where=f"{w}: gait")
        cfg["gait"] = gait.as_dict()
        plan = FormationPlan.from_config(copy.deepcopy(cfg["formation"]), load_tractor_trailer().d,
                                         where=f"{w}: formation")       # the formation: validated by building it
        agents = _agents(plan, Path("."))
        config = parse_sections(cfg, w, {a.agent_id: a.role for a in agents})
    except ScenarioError:
        raise
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    except (TypeError, OverflowError, KeyError, IndexError, AttributeError) as exc:
        raise ScenarioError(f"{w}: malformed value ({type(exc).__name__}: {exc})") from None
    return cfg, config, gait, plan


def _build(path: Path, text: str, cfg: dict) -> Scenario:
    cfg, config, gait, plan = _validated(path, cfg)
    gdir = _resolve(path, config.gains.dir)
    cfg["gains"]["dir"] = str(gdir)
    cfg["gains"]["coupling_excess"] = config.gains.coupling_excess
    config = dataclasses.replace(config, gains=dataclasses.replace(config.gains, dir=str(gdir)))
    return Scenario(path, text, cfg, config, gait, _agents(plan, gdir))


def check_gains(sc: Scenario, certify: bool = True) -> None:
    """Every agent's gain artifact exists, is readable, matches its role and the nominal model, and
    its design covers the run (`check_design_contract`); with `certify`, a non-default gait position
    gain is re-certified against the follower artifact (N29; this imports the LMI module)."""
    from ..artifact import DesignContract, load_artifact
    from ..models.biped import Biped
    from ..models.tractor_trailer import TractorTrailer
    hashes = {LEADER: TractorTrailer(load_tractor_trailer()).model_hash, FOLLOWER: Biped(load_biped()).model_hash}
    seen = {}
    for a in sc.agents:
        p = a.gains[sc.gain_kind]
        if p in seen:
            continue
        try:
            art = load_artifact(p)
            contract = DesignContract.of(art, str(p))
        except ValueError as exc:
            raise ScenarioError(f"{sc.path}: gains ({sc.gain_kind}) for {a.agent_id}: {exc}") from None
        if str(art["agent_type"]) != a.role:
            raise ScenarioError(f"{sc.path}: gains: {p} is a {art['agent_type']} design, {a.agent_id} is a {a.role}")
        if str(art["model_hash"]) != hashes[a.role]:
            raise ScenarioError(f"{sc.path}: gains: {p} was designed for another {a.role} model "
                                "(stale gains: re-run `hybrid-team design`)")
        check_design_contract(sc, a.role, contract, p)
        k_x = sc.gait_params.position_gain
        if certify and a.role == FOLLOWER and k_x != GaitParams().position_gain:
            # the default is checked by `hybrid-team verify-gains`; another gain here (N29)
            from ..design.pipeline import verify_artifact
            try:
                rep = verify_artifact(p, position_gain=k_x)
            except (KeyError, ValueError) as exc:
                raise ScenarioError(f"{sc.path}: gait.position_gain {k_x:g}: cannot check {p} with it ({exc})") from None
            worst = max(rep["position_correction"]["max_eig"]) if "position_correction" in rep else -1.0
            if worst >= 0:
                raise ScenarioError(f"{sc.path}: gait.position_gain {k_x:g}: the {sc.gain_kind} follower certificate "
                                    f"({p}) does not hold with it (largest vertex eigenvalue {worst:+.3g} >= 0); "
                                    f"choose a smaller gain or 0")
        seen[p] = True


def coupled_count(sc: Scenario, role: str) -> int:
    """Agents that couple into one agent of `role` in this scenario (Assumption III.A.3): the other
    leaders, or the other followers of the largest team."""
    if role == LEADER:
        return len(sc.teams) - 1
    sizes = [sum(1 for a in sc.agents if a.team == i and a.role == FOLLOWER) for i in sc.teams]
    return max(sizes) - 1 if sizes else 0


def check_design_contract(sc: Scenario, role: str, contract, path) -> None:
    """The co-channel coupling of the run within the bound the design certified for (N36): the
    design bounds sqrt(n_other) * gain (lpv.coupling_bound), so the run's coupling relative to it is
    sqrt(n_run / n_design) * gain_run / gain_design; above 1 it is refused unless the scenario allows
    that excess explicitly (gains.coupling_excess, a factor >= 1)."""
    gain = sc.config.coupling.gain
    n_run = coupled_count(sc, role)
    if gain == 0.0 or n_run == 0:
        return
    if contract.coupling_gain <= 0.0 or contract.coupled_agents <= 0:
        excess = math.inf
    else:
        excess = math.sqrt(n_run / contract.coupled_agents) * gain / contract.coupling_gain
    allowed = sc.config.gains.coupling_excess
    if excess > allowed * (1 + 1e-12):
        raise ScenarioError(
            f"{sc.path}: the {role} gains {path} were designed for coupling gain {contract.coupling_gain:g} from "
            f"{contract.coupled_agents} coupled agents; this scenario has gain {gain:g} from {n_run} "
            f"(the coupling bound exceeded {excess:.3g}x). Re-run the design for this team size, or accept the "
            f"excess with gains.coupling_excess: {math.ceil(excess * 100) / 100:g} (the certificate then does "
            f"not cover the coupling)")


def node_scenario(node, cli_value=None, check_gain_files: bool = True, certify: bool = False) -> Scenario:
    """The scenario of a node shell: `--scenario FILE` or the ROS parameter `scenario` (gain files
    checked, certificates only with `certify`: the plant simulator does it for the node set, so
    that a controller process imports no LMI code)."""
    path = cli_value or node.param("scenario")
    if not path:
        raise ScenarioError("need a scenario (--scenario FILE or -p scenario:=FILE)")
    return load_scenario(path, check_gain_files, certify=certify)


def load_scenario(path, check_gain_files: bool = True, text: str | None = None, certify: bool = True) -> Scenario:
    """Read and validate a scenario file (or `text` as if read from `path`); `check_gain_files`:
    the gain artifacts too (`check_gains`, with `certify`)."""
    path = Path(path)
    if text is None:
        if not path.is_file():
            raise ScenarioError(f"{path}: scenario file not found")
        text = path.read_text()
    try:
        cfg = parse_yaml(text, path)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    sc = _build(path.resolve(), text, cfg)
    if check_gain_files:
        check_gains(sc, certify=certify)
    return sc
