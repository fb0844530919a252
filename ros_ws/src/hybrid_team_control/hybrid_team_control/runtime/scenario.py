"""The scenario YAML: one file describes the teams, agents, initial conditions, formation (offsets,
obstacles), disturbance, coupling, rates and gains. It drives both the ROS 2 launch file and
`hybrid-team launch`; every error names the file, the key and the reason, before anything starts.
"""
from __future__ import annotations

import copy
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
from ..models.validation import positive_scalar, require_keys

FORMAT_VERSION = 1
TOP_KEYS = {"version": True, "name": False, "duration": True, "seed": False, "rates": False,
            "lockstep": False, "gains": True, "plant": False, "disturbance": False, "coupling": False,
            "initial_error": False, "processes": False, "recording": False, "links": False, "formation": True,
            "gait": False, "failure": False}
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
}
CHANNELS = {"leader": {"velocity": slice(4, 6), "all": slice(0, 6)},
            "follower": {"velocity": slice(15, 27), "all": slice(0, 27)}}


class ScenarioError(ValueError):
    """A scenario file that cannot run; the message names the file and the key."""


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
    path: Path
    text: str
    cfg: dict
    agents: list = field(default_factory=list)

    # ---------------------------------------------------------------- accessors
    @property
    def name(self) -> str:
        return str(self.cfg["name"])

    @property
    def duration(self) -> float:
        return float(self.cfg["duration"])

    @property
    def control_period(self) -> float:
        return 1.0 / float(self.cfg["rates"]["control"])

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.control_period))

    @property
    def gain_kind(self) -> str:
        return str(self.cfg["gains"]["kind"])

    @property
    def gait_params(self) -> GaitParams:
        """The followers' gait (N22, N29): GaitParams defaults overridden by the `gait:` section."""
        return GaitParams(**self.cfg["gait"])

    @property
    def rejoin(self) -> RejoinPolicy:
        """How a controller joining the running formation catches up (failure.rejoin_*, N41)."""
        fl = self.cfg["failure"]
        return RejoinPolicy(speed=float(fl["rejoin_speed"]), yaw_rate=float(fl["rejoin_yaw_rate"]),
                            min_time=float(fl["rejoin_min_time"]), after_gap=float(fl["rejoin_after_gap"]))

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
        return FormationPlan.from_config(copy.deepcopy(self.cfg["formation"]), load_tractor_trailer().d,
                                         where=f"{self.path}: formation")

    def initial_error(self, agent: AgentSpec) -> np.ndarray:
        ie = self.cfg["initial_error"]
        return np.asarray(ie["per_agent"].get(agent.agent_id, ie[agent.role]), float)

    def initial_state(self, agent: AgentSpec, plan: FormationPlan | None = None) -> np.ndarray:
        """The agent at its reference at t = 0 plus the configured initial error; bipeds standing
        in the posture q* with V_h = 0."""
        plan = plan or self.plan()
        err = self.initial_error(agent)
        if agent.role == "leader":
            r = plan.leader_input(agent.team, 0.0)
            return np.r_[r[:4] + err[:4], r[4:6] + err[4:6]]
        r = plan.follower_input(agent.team, agent.index, 0.0)
        return np.r_[load_biped().standing_posture, r[:3] + err, np.zeros(12)]

    @property
    def teams(self) -> list:
        """The team indices i (1-based), sorted."""
        return sorted({a.team for a in self.agents})

    @property
    def respawn(self) -> dict:
        """processes.respawn: {enabled, max_restarts, backoff} (N39)."""
        return dict(self.cfg["processes"]["respawn"])

    def command_qos(self, writer: bool):
        """The commands' QoS (NOTES N39): reliable, automatic liveliness with lockstep.liveliness_lease
        at both ends (a reader's requested lease must be >= the writer's offered one, and Fast DDS
        reports a lost writer only to a reader with a finite lease); the writer keeps
        STREAM_DEPTH samples (N38), the reader 10."""
        from ..transport import qos
        lease = float(self.cfg["lockstep"]["liveliness_lease"])
        return qos.QosProfile(depth=qos.STREAM_DEPTH if writer else 10, liveliness_lease=lease)

    @property
    def per_team_topics(self) -> bool:
        """processes.topics: per_team — states, commands, diagnostics and injected terms batched
        in one array message per team and step (N27)."""
        return self.cfg["processes"]["topics"] == "per_team"

    def topics(self) -> list:
        """(topic, type) of every topic of the run (what the recorder records)."""
        out = [("/clock", "rosgraph_msgs/msg/Clock"),
               ("/formation/reference", "hybrid_team_msgs/msg/FormationReference")]
        from .agent_topics import KINDS
        if self.per_team_topics:
            return out + [(f"/team{i}/{array_leaf}", array_type) for i in self.teams
                          for _, _, array_type, array_leaf in KINDS.values()]
        return out + [(f"/{a.agent_id}/{leaf}", msg_type) for a in self.agents
                      for msg_type, leaf, _, _ in KINDS.values()]

    def with_overrides(self, **over) -> "Scenario":
        """A copy with top-level values replaced (e.g. duration, gains kind), re-validated."""
        cfg = copy.deepcopy(self.cfg)
        for key, value in over.items():
            if value is None:
                continue
            if key == "gain_kind":
                cfg["gains"]["kind"] = value
            elif key in ("duration", "seed", "name"):
                cfg[key] = value
            else:
                raise ScenarioError(f"override {key!r}: not supported")
        text = yaml.safe_dump(_public(cfg), sort_keys=False)
        return _build(self.path, text, cfg)


def _public(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if not k.startswith("_")}


def _merge_defaults(cfg: dict, where: str) -> dict:
    out = copy.deepcopy(cfg)
    for key, dflt in DEFAULTS.items():
        if isinstance(dflt, dict):
            sub = out.get(key, {})
            if sub is None:
                sub = {}
            if not isinstance(sub, dict):
                raise ScenarioError(f"{where}: {key}: expected a mapping, got {type(sub).__name__}")
            require_keys({**dflt, **sub}, list(dflt), f"{where}: {key}")  # unknown sub-keys
            out[key] = {**copy.deepcopy(dflt), **sub}
        else:
            out.setdefault(key, dflt)
    return out


def _vector(where: str, value, size: int) -> list:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: expected {size} numbers, got {value!r}") from None
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise ScenarioError(f"{where}: expected {size} finite numbers, got {value!r}")
    return a.tolist()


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


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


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


def _build(path: Path, text: str, cfg: dict) -> Scenario:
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
        positive_scalar(f"{w}: duration", cfg["duration"])
        rates = cfg["rates"]
        rate = positive_scalar(f"{w}: rates.control", rates["control"])
        h = positive_scalar(f"{w}: rates.integration_step", rates["integration_step"])
        if h > 1.0 / rate + 1e-12:
            raise ScenarioError(f"{w}: rates.integration_step: {h} s is longer than the control period {1 / rate} s")
        sub = (1.0 / rate) / h
        if abs(sub - round(sub)) > 1e-6:
            raise ScenarioError(f"{w}: rates.integration_step: must divide the control period {1 / rate} s")
        la = rates["reference_lookahead"]
        if isinstance(la, bool) or not isinstance(la, int) or not 1 <= la <= 200:
            raise ScenarioError(f"{w}: rates.reference_lookahead: expected an integer in 1..200, got {la!r}")
        ls = cfg["lockstep"]
        if ls["mode"] not in ("lockstep", "realtime"):
            raise ScenarioError(f"{w}: lockstep.mode: expected 'lockstep' or 'realtime', got {ls['mode']!r}")
        positive_scalar(f"{w}: lockstep.timeout", ls["timeout"])
        positive_scalar(f"{w}: lockstep.start_timeout", ls["start_timeout"])
        lease = positive_scalar(f"{w}: lockstep.liveliness_lease", ls["liveliness_lease"])
        if not 0.01 <= lease <= 60.0:
            raise ScenarioError(f"{w}: lockstep.liveliness_lease: expected 0.01 to 60 s, got {lease!r}")
        fl = cfg["failure"]
        hs = fl["hold_steps"]
        if isinstance(hs, bool) or not isinstance(hs, int) or not 0 <= hs <= 100000:
            raise ScenarioError(f"{w}: failure.hold_steps: expected an integer in 0..100000, got {hs!r}")
        if fl["fallback"] not in ("safe_input", "hold"):
            raise ScenarioError(f"{w}: failure.fallback: expected 'safe_input' or 'hold', got {fl['fallback']!r}")
        for key, lo, hi, unit in (("rejoin_speed", 1e-3, 10.0, "m/s"), ("rejoin_yaw_rate", 1e-3, 10.0, "rad/s"),
                                  ("rejoin_min_time", 0.01, 600.0, "s"), ("rejoin_after_gap", 2.0 / rate, 600.0, "s")):
            v = positive_scalar(f"{w}: failure.{key}", fl[key])
            if not lo <= v <= hi:
                raise ScenarioError(f"{w}: failure.{key}: expected {lo:g} to {hi:g} {unit}, got {fl[key]!r}")
        if isinstance(cfg["seed"], bool) or not isinstance(cfg["seed"], int) or cfg["seed"] < 0:
            raise ScenarioError(f"{w}: seed: expected an integer >= 0, got {cfg['seed']!r}")
        if not isinstance(cfg["plant"]["model_mismatch"], bool):
            raise ScenarioError(f"{w}: plant.model_mismatch: expected true or false")
        positive_scalar(f"{w}: plant.divergence_bound", cfg["plant"]["divergence_bound"])
        dist = cfg["disturbance"]
        positive_scalar(f"{w}: disturbance.variance", dist["variance"], allow_zero=True)
        for sect in ("disturbance", "coupling"):
            if cfg[sect]["channels"] not in ("velocity", "all"):
                raise ScenarioError(f"{w}: {sect}.channels: expected 'velocity' or 'all', got {cfg[sect]['channels']!r}")
        if not isinstance(dist["steps"], list):
            raise ScenarioError(f"{w}: disturbance.steps: expected a list")
        for k, st in enumerate(dist["steps"]):
            sw = f"{w}: disturbance.steps[{k}]"
            require_keys(st, ["start", "end", "value"], sw)
            a, b = _number(f"{sw}.start", st["start"]), _number(f"{sw}.end", st["end"])
            if not b > a >= 0:
                raise ScenarioError(f"{sw}: expected 0 <= start < end, got {a}, {b}")
            _number(f"{sw}.value", st["value"])
        positive_scalar(f"{w}: coupling.gain", cfg["coupling"]["gain"], allow_zero=True)
        ie = cfg["initial_error"]
        ie["leader"] = _vector(f"{w}: initial_error.leader", ie["leader"], 6)
        ie["follower"] = _vector(f"{w}: initial_error.follower", ie["follower"], 3)
        if not isinstance(ie["per_agent"], dict):
            raise ScenarioError(f"{w}: initial_error.per_agent: expected a mapping agent id -> vector")
        drop = positive_scalar(f"{w}: links.drop", cfg["links"]["drop"], allow_zero=True)
        if drop >= 1.0:
            raise ScenarioError(f"{w}: links.drop: expected a probability in [0, 1), got {drop}")
        pr = cfg["processes"]
        app = pr["agents_per_process"]
        if isinstance(app, bool) or not isinstance(app, int) or app < 1:
            raise ScenarioError(f"{w}: processes.agents_per_process: expected an integer >= 1, got {app!r}")
        if pr["simulators"] not in ("single", "per_team"):
            raise ScenarioError(f"{w}: processes.simulators: expected 'single' or 'per_team', got {pr['simulators']!r}")
        tps = pr["teams_per_simulator"]
        if isinstance(tps, bool) or not isinstance(tps, int) or tps < 1:
            raise ScenarioError(f"{w}: processes.teams_per_simulator: expected an integer >= 1, got {tps!r}")
        if pr["topics"] not in ("per_agent", "per_team"):
            raise ScenarioError(f"{w}: processes.topics: expected 'per_agent' or 'per_team', got {pr['topics']!r}")
        rs = pr["respawn"]
        if not isinstance(rs, dict):
            raise ScenarioError(f"{w}: processes.respawn: expected a mapping, got {type(rs).__name__}")
        rs_default = DEFAULTS["processes"]["respawn"]
        require_keys({**rs_default, **rs}, list(rs_default), f"{w}: processes.respawn")
        rs = pr["respawn"] = {**rs_default, **rs}
        if not isinstance(rs["enabled"], bool):
            raise ScenarioError(f"{w}: processes.respawn.enabled: expected true or false, got {rs['enabled']!r}")
        mr = rs["max_restarts"]
        if isinstance(mr, bool) or not isinstance(mr, int) or not 0 <= mr <= 1000:
            raise ScenarioError(f"{w}: processes.respawn.max_restarts: expected an integer in 0..1000, got {mr!r}")
        bo = positive_scalar(f"{w}: processes.respawn.backoff", rs["backoff"], allow_zero=True)
        if bo > 600:
            raise ScenarioError(f"{w}: processes.respawn.backoff: expected 0 to 600 s, got {bo!r}")
        g = cfg["gains"]
        require_keys({k: v for k, v in g.items() if k != "coupling_excess"} if isinstance(g, dict) else g,
                     ["dir", "kind"], f"{w}: gains")
        if g["kind"] not in ("hinf", "h2"):
            raise ScenarioError(f"{w}: gains.kind: expected 'hinf' or 'h2', got {g['kind']!r}")
        g["coupling_excess"] = float(_number(f"{w}: gains.coupling_excess", g.get("coupling_excess", 1.0)))
        if not g["coupling_excess"] >= 1.0:
            raise ScenarioError(f"{w}: gains.coupling_excess: expected a factor >= 1 (how far the run's coupling "
                                f"may exceed the design's bound), got {g['coupling_excess']!r}")
        cfg["gait"] = GaitParams.from_mapping(cfg.get("gait"), where=f"{w}: gait").as_dict()
        # the formation: validated by building it
        plan = FormationPlan.from_config(copy.deepcopy(cfg["formation"]), load_tractor_trailer().d,
                                         where=f"{w}: formation")
    except ScenarioError:
        raise
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    except (TypeError, OverflowError, KeyError, IndexError, AttributeError) as exc:
        # a value of the wrong kind that no check above names (a list where a number belongs):
        # refused as malformed, never a traceback
        raise ScenarioError(f"{w}: malformed value ({type(exc).__name__}: {exc})") from None
    cfg["gains"]["dir"] = str(_resolve(path, cfg["gains"]["dir"]))
    gdir = Path(cfg["gains"]["dir"])
    agents = []
    for i in range(1, plan.n_teams + 1):
        for j in range(0, plan.n_followers(i) + 1):
            role = "leader" if j == 0 else "follower"
            aid = f"team{i}/leader" if j == 0 else f"team{i}/follower{j}"
            agents.append(AgentSpec(aid, i, j, role, {k: str(gdir / f"{role}_{k}.npz") for k in ("hinf", "h2")}))
    ids = {a.agent_id for a in agents}
    for aid, vec in cfg["initial_error"]["per_agent"].items():
        if aid not in ids:
            raise ScenarioError(f"{w}: initial_error.per_agent.{aid}: no such agent")
        role = "leader" if aid.endswith("/leader") else "follower"
        cfg["initial_error"]["per_agent"][aid] = _vector(f"{w}: initial_error.per_agent.{aid}", vec,
                                                         6 if role == "leader" else 3)
    sc = Scenario(path, text, cfg, agents)
    return sc


def check_gains(sc: Scenario, certify: bool = True) -> None:
    """Every agent's gain artifact exists, is readable, matches its role and the nominal model, and
    its design covers the run (`check_design_contract`); with `certify`, a non-default gait position
    gain is re-certified against the follower artifact (N29; this imports the LMI module)."""
    from ..artifact import DesignContract, load_artifact
    from ..models.biped import Biped
    from ..models.tractor_trailer import TractorTrailer
    hashes = {"leader": TractorTrailer(load_tractor_trailer()).model_hash, "follower": Biped(load_biped()).model_hash}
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
        if certify and a.role == "follower" and k_x != GaitParams().position_gain:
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
    if role == "leader":
        return len(sc.teams) - 1
    sizes = [sum(1 for a in sc.agents if a.team == i and a.role == "follower") for i in sc.teams]
    return max(sizes) - 1 if sizes else 0


def check_design_contract(sc: Scenario, role: str, contract, path) -> None:
    """The co-channel coupling of the run within the bound the design certified for (N36): the
    design bounds sqrt(n_other) * gain (lpv.coupling_bound), so the run's coupling relative to it is
    sqrt(n_run / n_design) * gain_run / gain_design; above 1 it is refused unless the scenario allows
    that excess explicitly (gains.coupling_excess, a factor >= 1)."""
    gain = float(sc.cfg["coupling"]["gain"])
    n_run = coupled_count(sc, role)
    if gain == 0.0 or n_run == 0:
        return
    if contract.coupling_gain <= 0.0 or contract.coupled_agents <= 0:
        excess = math.inf
    else:
        excess = math.sqrt(n_run / contract.coupled_agents) * gain / contract.coupling_gain
    allowed = float(sc.cfg["gains"].get("coupling_excess", 1.0))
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
