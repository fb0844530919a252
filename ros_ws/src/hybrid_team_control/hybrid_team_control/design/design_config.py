"""The design YAML's sections as frozen dataclasses (issue 14 item 5): `load_design` reads a design
file, each `parse` validates one section and names the file and key of the first problem (a value
of the wrong kind that no check names is refused as malformed); nothing downstream reads the YAML
mapping. The scenario side's counterpart is runtime/scenario_config.py.

Error-state indices: leader e_0 (15), follower e_j (36), control/error_system.py; units SI.
The run-time side does not import this module (controllers import nothing of design/): the
artifact's `DesignContract` reads the few keys it needs from the stored YAML text itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..control.error_system import N_E0, N_EJ, N_REF
from ..models.params import load_yaml
from ..models.roles import FOLLOWER, LEADER, ROLES, TORQUE_SIZE
from ..models.validation import require_keys
from .lmi_regions import PoleRegion

DESIGN_YAML_VERSION = 1      # the design YAML's `version`
TOP_KEYS = ["version", "reference_rate", "rho", "solver", "margin", "coupling", "agents", "tp", "h2",
            "model_error", "lemma_rows", "cutting_planes"]
# model_error and lemma_rows per agent type default to the top-level values; model_error_coordinates
# (where Delta F acts, N20) to every coordinate of the region
AGENT_KEYS = ["model", "coupled_agents", "weights", "scheduling", "region", "lmi_exclude", "max_gain",
              "model_error", "lemma_rows", "model_error_coordinates", "pole_region", "w_max",
              "decouple_reference"]
REMOVED_KEYS = {"roster": "the per-agent roster files were never read at run time and are no longer written; "
                          "design YAML version 1 has no external users, so the key is refused rather than "
                          "ignored: delete it"}
SOLVERS = ("SCS", "CLARABEL", "CVXOPT", "auto")
MODEL_ERRORS = ("estimate", "zero")
LEMMA_ROWS = ("all", "matched")
ERROR_SIZE = {LEADER: N_E0, FOLLOWER: N_EJ}
# sizes of Q1 (leader: Xe; follower: q~), Q2 (leader: V~; follower: XR~) and R (the torques)
WEIGHT_SIZES = {LEADER: (4, 2, TORQUE_SIZE[LEADER]), FOLLOWER: (12, 3, TORQUE_SIZE[FOLLOWER])}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _list(value, where: str) -> list:
    if not isinstance(value, list):
        raise ValueError(f"{where}: expected a list, got {value!r}")
    return value


def distinct_indices(items, where: str) -> None:
    """ValueError naming `where` if two coordinates of a scheduling box have the same index."""
    idx = [it.index for it in items]
    if len(set(idx)) != len(idx):
        raise ValueError(f"{where}: an index is scheduled twice")


LINEARITY = ("auto", "affine", "nonlinear")
MAX_AXIS_POINTS = 65
_AXIS_KEYS = {"name", "index", "range", "points", "minus_index", "linearity", "sv_tol"}


@dataclass(frozen=True)
class ScheduledCoordinate:
    """One coordinate of the design region: p = e[index] - e[minus_index] (minus_index < 0: e[index])
    over [lower, upper], sampled on `points` grid points (TP grid (65); 2 for a `region` item, whose
    coordinate varies in the error checks and the Delta F estimate but does not schedule).

    TP options of a scheduling axis (issue 15): `linearity` auto (default: measured, design/
    tp_sampling.py; an affine axis gets 2 points, one A does not depend on 1, a nonlinear one
    `points`), affine (2 points) or nonlinear (`points`); `sv_tol` the HOSVD's relative singular-value
    tolerance on this mode (default: tp.sv_tol)."""
    name: str
    index: int
    lower: float
    upper: float
    points: int
    minus_index: int = -1
    linearity: str = "auto"
    sv_tol: float | None = None

    @classmethod
    def parse(cls, m: Mapping, where: str, n: int) -> "ScheduledCoordinate":
        """`m` one item of `scheduling` (or of `region`, with points: 2 added) of an error state of size n."""
        if not isinstance(m, dict) or not ({"name", "index", "range", "points"} <= set(m) <= _AXIS_KEYS):
            raise ValueError(f"{where}: expected keys name, index, range, points [, minus_index, linearity, "
                             f"sv_tol]")
        i = int(m["index"])
        mi = int(m.get("minus_index", -1))
        if mi >= n or mi == i:
            raise ValueError(f"{where}.minus_index: {mi} is not another coordinate of e")
        if not 0 <= i < n:
            raise ValueError(f"{where}.index: {i} outside the error state (size {n})")
        a, b = (float(v) for v in m["range"])
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"{where}.range: need finite lower < upper, got {m['range']}")
        points = m["points"]
        if not (_is_int(points) and 2 <= points <= MAX_AXIS_POINTS):
            raise ValueError(f"{where}.points: need an integer >= 2 and <= {MAX_AXIS_POINTS}, got {points!r}")
        lin, tol = m.get("linearity", "auto"), m.get("sv_tol")
        if lin not in LINEARITY:
            raise ValueError(f"{where}.linearity: expected auto (measured), affine (2 points) or nonlinear "
                             f"(`points` points), got {lin!r}")
        if lin == "affine" and points != 2:
            raise ValueError(f"{where}.points: an affine axis is sampled at its 2 end points, got {points}")
        if tol is not None and not (_is_number(tol) and 0 <= tol < 1):
            raise ValueError(f"{where}.sv_tol: expected a relative singular-value tolerance in [0, 1), "
                             f"got {tol!r}")
        return cls(str(m["name"]), i, a, b, points, mi, lin, None if tol is None else float(tol))


@dataclass(frozen=True)
class Weights:
    """weights: the diagonals of Q1, Q2 (the weighted error coordinates, WEIGHT_SIZES) and R (> 0)."""
    Q1: tuple
    Q2: tuple
    R: tuple

    @classmethod
    def parse(cls, m: Mapping, where: str, sizes: tuple) -> "Weights":
        require_keys(m, ["Q1", "Q2", "R"], f"{where}.weights")
        values = {}
        for key, size in zip(("Q1", "Q2", "R"), sizes):
            arr = np.asarray(m[key], float)
            if arr.shape != (size,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"{where}.weights.{key}: expected {size} finite entries >= 0")
            values[key] = tuple(arr.tolist())
        if min(values["R"]) <= 0:
            raise ValueError(f"{where}.weights.R: must be positive definite")
        return cls(**values)


def _model_error_options(c: Mapping, n: int | None, where: str) -> tuple:
    """(model_error, lemma_rows, model_error_coordinates) of a top-level (n None) or agent section."""
    if c["model_error"] not in MODEL_ERRORS:
        raise ValueError(f"{where}: model_error: expected 'estimate' (Assumption IV.1 bounds from the "
                         f"nominal-vs-true difference) or 'zero' (nominal design), got {c['model_error']!r}")
    if c["lemma_rows"] not in LEMMA_ROWS:
        raise ValueError(f"{where}: lemma_rows: expected 'all' (2I of (76) as printed) or 'matched' "
                         f"(2 g g^T: Delta f~, Delta g~ act on the velocity rows only, N18)")
    coords = c.get("model_error_coordinates")
    if n is not None and coords is not None:
        if (not isinstance(coords, list) or not coords
                or not all(_is_int(i) and 0 <= i < n for i in coords) or len(set(coords)) != len(coords)):
            raise ValueError(f"{where}: model_error_coordinates: expected a list of distinct error-state "
                             f"indices (0..{n - 1}) that Delta F acts on (N20), got {coords!r}")
        coords = tuple(coords)
    return c["model_error"], c["lemma_rows"], coords


def _w_max(m, where: str) -> dict | None:
    """w_max: {hinf: number, h2: number} (either may be left out): W <= w_max I for that design (N51)."""
    if m is None:
        return None
    if not isinstance(m, dict) or not m or set(m) - {"hinf", "h2"}:
        raise ValueError(f"{where}: expected a mapping {{hinf: number, h2: number}} (W <= w_max I per design kind, "
                         f"N51), got {m!r}")
    for k, v in m.items():
        if not (_is_number(v) and math.isfinite(v) and v > 0):
            raise ValueError(f"{where}.{k}: expected a number > 0, got {v!r}")
    return {k: float(v) for k, v in m.items()}


@dataclass(frozen=True)
class AgentConfig:
    """agents.<kind>: one agent type's design (agents of a kind share it: the LMIs are decentralized)."""
    kind: str                      # leader | follower
    model: str                     # package parameter file (documentation: the kind picks the model)
    coupled_agents: int            # other agents coupling into one agent (N_T - 1 leaders, N_i - 1 followers)
    weights: Weights
    scheduling: tuple              # ScheduledCoordinate: the TP scheduling box
    region: tuple                  # ScheduledCoordinate (points 2): further coordinates that vary
    lmi_exclude: tuple             # error coordinates that are scheduling parameters, not LMI states (N20)
    max_gain: float | dict | None  # bound on ||K_k|| (N21); a mapping: per design kind (N52)
    model_error: str               # estimate | zero
    lemma_rows: str                # all | matched (N18)
    model_error_coordinates: tuple | None   # where Delta F acts (N20); None: the whole region
    pole_region: PoleRegion | None = None   # closed-loop pole region of every vertex (N49)
    w_max: dict | None = None      # {kind: bound}: W <= w_max I for that design kind (a floor on the gains, N51)
    decouple_reference: bool = False   # W block-diagonal between X_r and the errors: no feedback on X_r (N52)

    @property
    def n_error(self) -> int:
        return ERROR_SIZE[self.kind]

    @classmethod
    def parse(cls, kind: str, m: Mapping, where: str, top: Mapping) -> "AgentConfig":
        """`m` the section of agent type `kind` at `where`; `top` the top level (its model_error and
        lemma_rows are the defaults)."""
        if not isinstance(m, dict):
            raise ValueError(f"{where}: expected a mapping, got {type(m).__name__}")
        a = {"region": [], "lmi_exclude": [], "max_gain": None, "model_error": top["model_error"],
             "lemma_rows": top["lemma_rows"], "model_error_coordinates": None, "pole_region": None,
             "w_max": None, "decouple_reference": False, **m}
        if not isinstance(a["decouple_reference"], bool):
            raise ValueError(f"{where}.decouple_reference: expected true or false (a W block-diagonal between the "
                             f"reference-model states and the errors, N52), got {a['decouple_reference']!r}")
        mg = a["max_gain"]
        if isinstance(mg, dict):       # per design kind (N52)
            if not mg or set(mg) - {"hinf", "h2"} or not all(_is_number(v) and v > 0 for v in mg.values()):
                raise ValueError(f"{where}.max_gain: expected a number > 0, {{hinf: number, h2: number}} (bound on "
                                 f"||K_k||, N21) or null, got {mg!r}")
            mg = {k: float(v) for k, v in mg.items()}
        elif mg is not None and not (_is_number(mg) and mg > 0):
            raise ValueError(f"{where}.max_gain: expected a number > 0 (bound on ||K_k||, N21) or null")
        require_keys(a, AGENT_KEYS, where)
        n = ERROR_SIZE[kind]
        model_error, lemma_rows, coords = _model_error_options(a, n, where)
        weights = Weights.parse(a["weights"], where, WEIGHT_SIZES[kind])
        ex = a["lmi_exclude"]          # never the reference-model states X_r (the first N_REF)
        if (not isinstance(ex, list) or not all(_is_int(i) for i in ex)
                or len(set(ex)) != len(ex) or any(not N_REF <= i < n for i in ex)):
            raise ValueError(f"{where}.lmi_exclude: expected distinct error-state indices in "
                             f"{N_REF}..{n - 1} (coordinates treated as scheduling parameters, N20)")
        if not (_is_int(a["coupled_agents"]) and a["coupled_agents"] >= 1):
            raise ValueError(f"{where}.coupled_agents: expected an integer >= 1 (the other agents that couple "
                             f"into one agent), got {a['coupled_agents']!r}")
        scheduling = tuple(ScheduledCoordinate.parse(item, f"{where}.scheduling[{k}]", n)
                           for k, item in enumerate(_list(a["scheduling"], f"{where}.scheduling")))
        distinct_indices(scheduling, f"{where}.scheduling")
        for k, item in enumerate(_list(a["region"], f"{where}.region")):
            if isinstance(item, dict) and {"points", "linearity", "sv_tol"} & set(item):
                raise ValueError(f"{where}.region[{k}]: points, linearity, sv_tol are TP options of a "
                                 f"scheduling axis, not of a region coordinate")
        region = tuple(ScheduledCoordinate.parse(dict(item, points=2) if isinstance(item, dict) else item,
                                                 f"{where}.region[{k}]", n)
                       for k, item in enumerate(_list(a["region"], f"{where}.region")))
        distinct_indices(scheduling + region, f"{where}.region")
        return cls(kind, str(a["model"]), a["coupled_agents"], weights, scheduling, region, tuple(ex),
                   None if mg is None else (mg if isinstance(mg, dict) else float(mg)), model_error, lemma_rows, coords,
                   PoleRegion.parse(a["pole_region"], f"{where}.pole_region"), _w_max(a["w_max"], f"{where}.w_max"),
                   a["decouple_reference"])


@dataclass(frozen=True)
class CouplingBounds:
    """coupling: f_{j,k,i}(X_j) = gain diag(X_j) (Section VI) and the bounds on |X| over the region
    that make the coupling term's constant bound (N17): the leader's X_0 (6), the follower's X_R (3;
    its q and V_h bounds come from the region)."""
    gain: float
    state_bound_leader: tuple
    state_bound_follower_position: tuple

    @classmethod
    def parse(cls, m: Mapping, where: str) -> "CouplingBounds":
        require_keys(m, ["gain", "state_bound_leader", "state_bound_follower_position"], f"{where}: coupling")
        if not (_is_number(m["gain"]) and m["gain"] >= 0):
            raise ValueError(f"{where}: coupling.gain: expected a number >= 0, got {m['gain']!r}")
        bounds = []
        for key, size in (("state_bound_leader", 6), ("state_bound_follower_position", 3)):
            arr = np.asarray(m[key], float)
            if arr.shape != (size,):
                raise ValueError(f"{where}: coupling.{key}: expected {size} entries")
            bounds.append(tuple(arr.tolist()))
        return cls(float(m["gain"]), *bounds)


@dataclass(frozen=True)
class CuttingPlanes:
    """cutting_planes: solve on a few vertices, add the most violated ones, certify all L (lmi.py);
    `true` takes lmi's n_init and add_per_round."""
    enabled: bool
    n_init: int | None = None
    add_per_round: int | None = None

    def solver_options(self) -> dict:
        """The keywords of lmi.synthesize_hinf / synthesize_h2."""
        given = {"n_init": self.n_init, "add_per_round": self.add_per_round}
        return dict(cutting_planes=self.enabled, **{k: v for k, v in given.items() if v is not None})

    @classmethod
    def parse(cls, cpl, where: str) -> "CuttingPlanes":
        if isinstance(cpl, dict):
            bad = set(cpl) - {"n_init", "add_per_round"}
            if bad or not all(_is_int(v) and v >= 1 for v in cpl.values()):
                raise ValueError(f"{where}: cutting_planes: expected true, false or {{n_init: int >= 1, "
                                 f"add_per_round: int >= 1}}, got {cpl!r}")
            return cls(bool(cpl), cpl.get("n_init"), cpl.get("add_per_round"))
        if not isinstance(cpl, bool):
            raise ValueError(f"{where}: cutting_planes: expected true, false or {{n_init, add_per_round}}")
        return cls(cpl)


@dataclass(frozen=True)
class TpOptions:
    """tp: the TP model transformation's convex hull (tp_model.HULL_KINDS), the relative singular-value
    tolerance of the HOSVD and its rank cap (an int, one per scheduling parameter, or None)."""
    hull: str = "cno"
    sv_tol: float = 1e-6
    max_rank: Any = None

    @classmethod
    def parse(cls, m, where: str) -> "TpOptions":
        if not isinstance(m, dict):
            raise ValueError(f"{where}: tp: expected a mapping")
        unknown = set(m) - {"hull", "sv_tol", "max_rank"}
        if unknown:
            raise ValueError(f"{where}: tp: unknown key '{sorted(unknown)[0]}'")
        hull, sv_tol, max_rank = m.get("hull", cls.hull), m.get("sv_tol", cls.sv_tol), m.get("max_rank")
        if not isinstance(hull, str):
            raise ValueError(f"{where}: tp.hull: expected snnn, ino or cno, got {hull!r}")
        if not (_is_number(sv_tol) and sv_tol >= 0):
            raise ValueError(f"{where}: tp.sv_tol: expected a number >= 0, got {sv_tol!r}")
        ranks = max_rank if isinstance(max_rank, list) else [max_rank]
        if max_rank is not None and not all(r is None or (_is_int(r) and r >= 1) for r in ranks):
            raise ValueError(f"{where}: tp.max_rank: expected null, an integer >= 1 or a list of them "
                             f"(one per scheduling parameter), got {max_rank!r}")
        return cls(hull, float(sv_tol), tuple(max_rank) if isinstance(max_rank, list) else max_rank)


@dataclass(frozen=True)
class H2Options:
    """h2: the initial planar position error e~(0) of the H2 objective (79) [m]."""
    initial_position_error: tuple = (0.5, 0.5)

    @classmethod
    def parse(cls, m, where: str) -> "H2Options":
        if not isinstance(m, dict):
            raise ValueError(f"{where}: h2: expected a mapping")
        unknown = set(m) - {"initial_position_error"}
        if unknown:
            raise ValueError(f"{where}: h2: unknown key '{sorted(unknown)[0]}'")
        e0 = m.get("initial_position_error", list(cls.initial_position_error))
        if not (isinstance(e0, list) and len(e0) == 2 and all(_is_number(v) for v in e0)):
            raise ValueError(f"{where}: h2.initial_position_error: expected 2 numbers [m], got {e0!r}")
        return cls(tuple(float(v) for v in e0))


@dataclass(frozen=True)
class DesignConfig:
    """A validated design YAML; `text` is the file verbatim (the artifact stores it, `config_yaml`)."""
    reference_rate: float          # A_r = -rate I, B_r = rate I (Remark 1)
    rho: float                     # H-infinity attenuation level (76)
    solver: str
    margin: float                  # strict feasibility: LMI <= -margin I, W >= margin I
    model_error: str
    lemma_rows: str
    cutting_planes: CuttingPlanes
    coupling: CouplingBounds
    agents: tuple                  # AgentConfig, in the file's order
    tp: TpOptions
    h2: H2Options
    path: str
    text: str

    @property
    def agent_types(self) -> list:
        return [a.kind for a in self.agents]

    def agent(self, kind: str) -> AgentConfig:
        by_kind = {a.kind: a for a in self.agents}
        if kind in by_kind:
            return by_kind[kind]
        raise ValueError(f"{self.path}: agents: no '{kind}' design in this file (it has {self.agent_types})")

    @classmethod
    def parse(cls, m: Mapping, where: str, text: str = "") -> "DesignConfig":
        """The top level `m` of the design file `where` (its text verbatim in `text`)."""
        for key, why in REMOVED_KEYS.items():
            if key in m:
                raise ValueError(f"{where}: {key}: removed ({why})")
        top = {"tp": {}, "h2": {}, "model_error": "estimate", "lemma_rows": "all", "cutting_planes": False, **m}
        require_keys(top, TOP_KEYS, where)
        if top["version"] != DESIGN_YAML_VERSION:
            raise ValueError(f"{where}: version: expected {DESIGN_YAML_VERSION}, got {top['version']!r}")
        coupling = CouplingBounds.parse(top["coupling"], where)
        if not isinstance(top["agents"], dict) or not top["agents"]:
            raise ValueError(f"{where}: agents: expected a mapping of agent types")
        agents = []
        for kind, acfg in top["agents"].items():
            if kind not in ROLES:
                raise ValueError(f"{where}: agents: unknown agent type '{kind}' (leader, follower)")
            agents.append(AgentConfig.parse(kind, acfg, f"{where}: agents.{kind}", top))
        for key in ("rho", "margin", "reference_rate"):
            if not (_is_number(top[key]) and top[key] > 0):
                raise ValueError(f"{where}: {key}: expected a number > 0")
        model_error, lemma_rows, _ = _model_error_options(top, None, where)
        cutting_planes = CuttingPlanes.parse(top["cutting_planes"], where)
        if top["solver"] not in SOLVERS:
            raise ValueError(f"{where}: solver: expected SCS, CLARABEL or CVXOPT, got {top['solver']!r}")
        return cls(float(top["reference_rate"]), float(top["rho"]), top["solver"], float(top["margin"]),
                   model_error, lemma_rows, cutting_planes, coupling, tuple(agents),
                   TpOptions.parse(top["tp"], where), H2Options.parse(top["h2"], where), where, text)


def load_design(path: str | Path) -> DesignConfig:
    """Read and validate a design YAML; every problem is a ValueError naming the file (and the key
    where a check names it; a value of the wrong kind that no check names is refused as malformed)."""
    path = Path(path)
    raw = load_yaml(path)
    try:
        cfg = DesignConfig.parse(raw, str(path), path.read_text())
    except ValueError as exc:
        if str(path) in str(exc):
            raise
        raise ValueError(f"{path}: malformed value ({exc})") from None
    except (TypeError, KeyError, IndexError, AttributeError, OverflowError) as exc:
        raise ValueError(f"{path}: malformed value ({type(exc).__name__}: {exc})") from None
    bad = _first_non_finite(raw)
    if bad is not None:
        raise ValueError(f"{path}: {bad}: expected a finite number")
    return cfg


def _first_non_finite(d, where: str = ""):
    """The key path of the first NaN/Inf (or |x| > 1e12) number in a nested config, else None."""
    if isinstance(d, bool):
        return None
    if isinstance(d, (int, float)):
        return None if math.isfinite(d) and abs(d) <= 1e12 else (where or "value")
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        bad = _first_non_finite(v, f"{where}.{k}" if where and isinstance(k, str) else
                                f"{where}[{k}]" if where else str(k))
        if bad is not None:
            return bad
    return None
