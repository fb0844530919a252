"""Model parameter sets (Tables 1 and 2), their YAML files, and the mismatched "true" plant.

Every loader raises ValueError naming the file and the offending key, so a bad parameter
file is refused before anything is built.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from .validation import as_vector, positive_scalar, require_keys

DATA = resources.files("hybrid_team_control.models") / "data"


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; malformed YAML or a non-mapping top level is a ValueError naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    return parse_yaml(text, path)


def parse_yaml(text: str, where) -> dict:
    """YAML text -> mapping; malformed YAML or a non-mapping top level is a ValueError naming `where`."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{where}: malformed YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a YAML mapping at top level")
    return doc


def _signs(n: int, seed: int) -> np.ndarray:
    return np.where(np.random.default_rng(seed).random(n) < 0.5, -1.0, 1.0)


def fingerprint(obj: Any) -> str:
    """sha256 of a parameter dataclass in canonical JSON (used to tie gains to a model)."""
    def plain(x):
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, np.ndarray):
            return plain(x.tolist())
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, float):
            return float(f"{x:.15g}")
        return x
    return hashlib.sha256(json.dumps(plain(obj), sort_keys=True).encode()).hexdigest()


# --------------------------------------------------------------------------- tractor-trailer
_TT_KEYS = ["m_t0", "m_t1", "m_w", "I_phi0", "I_phi1", "l_0", "l_1", "d", "b", "r",
            "wheel_viscous_friction"]
_TT_MASSES = ["m_t0", "m_t1", "m_w", "I_phi0", "I_phi1"]
_TT_TRUE_KEYS = ["relative_mismatch", "seed", "wheel_viscous_friction"]


@dataclass(frozen=True)
class TractorTrailerParams:
    """Table 1. Symbols as in Notation 1; `b` is the half-track (Table 1's `w`)."""
    m_t0: float
    m_t1: float
    m_w: float
    I_phi0: float
    I_phi1: float
    l_0: float
    l_1: float
    d: float
    b: float
    r: float
    wheel_viscous_friction: float = 0.0

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], where: str = "tractor_trailer") -> "TractorTrailerParams":
        require_keys(m, _TT_KEYS, where)
        vals = {}
        for k in _TT_KEYS:
            zero_ok = k in ("l_0", "l_1", "wheel_viscous_friction")
            vals[k] = positive_scalar(f"{where}.{k}", m[k], allow_zero=zero_ok)
        return cls(**vals)

    def perturbed(self, relative_mismatch: float, seed: int,
                  wheel_viscous_friction: float | None = None) -> "TractorTrailerParams":
        """Masses and inertias scaled by exactly (1 +/- relative_mismatch), signs drawn from seed."""
        s = _signs(len(_TT_MASSES), seed)
        changes = {k: getattr(self, k) * (1.0 + relative_mismatch * si) for k, si in zip(_TT_MASSES, s)}
        if wheel_viscous_friction is not None:
            changes["wheel_viscous_friction"] = wheel_viscous_friction
        return dataclasses.replace(self, **changes)


def load_tractor_trailer(path: str | Path | None = None, true_plant: bool = False,
                         seed: int | None = None) -> TractorTrailerParams:
    """Nominal (default) or true-plant parameters from the YAML file (package default if None)."""
    path = Path(path) if path is not None else Path(str(DATA / "tractor_trailer.yaml"))
    doc = load_yaml(path)
    require_keys(doc, ["nominal", "true_plant"], str(path))
    nominal = TractorTrailerParams.from_mapping(doc["nominal"], f"{path}: nominal")
    if not true_plant:
        return nominal
    tp = doc["true_plant"]
    require_keys(tp, _TT_TRUE_KEYS, f"{path}: true_plant")
    rel = positive_scalar(f"{path}: true_plant.relative_mismatch", tp["relative_mismatch"], allow_zero=True)
    fric = positive_scalar(f"{path}: true_plant.wheel_viscous_friction", tp["wheel_viscous_friction"], True)
    return nominal.perturbed(rel, int(tp["seed"] if seed is None else seed), fric)


# --------------------------------------------------------------------------- biped
_BP_KEYS = ["link_lengths", "masses", "inertias", "coms", "gravity", "joint_viscous_friction",
            "standing_posture", "stance_switch_width", "joint_stops", "true_plant"]
_BP_STOP_KEYS = ["lower", "upper", "frequency", "damping_ratio"]
_BP_LENGTHS = ["L1", "L2", "L3", "L4", "L5", "L6"]
_BP_TRUE_KEYS = ["relative_mismatch", "seed", "joint_viscous_friction"]


def pos_matrix(ixx, iyy, izz, ixy, ixz, iyz) -> np.ndarray:
    """Table 2's Pos(.) : the symmetric 3x3 inertia matrix."""
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


@dataclass(frozen=True)
class BipedParams:
    """Table 2. masses/inertias index 0 = torso (COM_0), 1..12 = links moved by joints 1..12."""
    lengths: dict
    masses: np.ndarray           # (13,)
    inertias: np.ndarray         # (13, 3, 3) about each COM
    coms: np.ndarray             # (12, 3) link COMs in the body frame, neutral posture
    gravity: np.ndarray          # (3,)
    joint_viscous_friction: float
    standing_posture: np.ndarray  # (12,) paper joint order
    stance_switch_width: float
    joint_lower: np.ndarray       # (12,) mechanical stops [rad] (N53)
    joint_upper: np.ndarray       # (12,)
    stop_frequency: float         # rad/s, on each joint's own inertia at the standing posture
    stop_damping_ratio: float

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], where: str = "biped") -> "BipedParams":
        m = dict(m)
        m.setdefault("true_plant", {})
        require_keys(m, _BP_KEYS, where)
        require_keys(m["link_lengths"], _BP_LENGTHS, f"{where}.link_lengths")
        lengths = {k: positive_scalar(f"{where}.link_lengths.{k}", m["link_lengths"][k]) for k in _BP_LENGTHS}
        masses = as_vector(f"{where}.masses", m["masses"], 13)
        if np.any(masses <= 0):
            raise ValueError(f"{where}.masses: every mass must be > 0")
        inertias_raw = m["inertias"]
        if not isinstance(inertias_raw, list) or len(inertias_raw) != 13:
            raise ValueError(f"{where}.inertias: expected 13 entries [scale, [Ixx,Iyy,Izz,Ixy,Ixz,Iyz]]")
        inertias = np.empty((13, 3, 3))
        for i, entry in enumerate(inertias_raw):
            try:
                scale, six = entry
                six = as_vector(f"{where}.inertias[{i}]", six, 6)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}.inertias[{i}]: expected [scale, [6 numbers]] ({exc})") from None
            inertias[i] = float(scale) * pos_matrix(*six)
            if np.linalg.eigvalsh(inertias[i]).min() <= 0:
                raise ValueError(f"{where}.inertias[{i}]: not positive definite")
        coms = np.asarray(m["coms"], dtype=float)
        if coms.shape != (12, 3) or not np.all(np.isfinite(coms)):
            raise ValueError(f"{where}.coms: expected 12 finite [x, y, z] rows, got shape {coms.shape}")
        standing = as_vector(f"{where}.standing_posture", m["standing_posture"], 12)
        stops = m["joint_stops"]
        require_keys(stops, _BP_STOP_KEYS, f"{where}.joint_stops")
        lower = as_vector(f"{where}.joint_stops.lower", stops["lower"], 12)
        upper = as_vector(f"{where}.joint_stops.upper", stops["upper"], 12)
        inside = (lower < standing) & (standing < upper)
        if not np.all(inside):
            i = int(np.flatnonzero(~inside)[0])
            raise ValueError(f"{where}.joint_stops: joint {i + 1}'s standing posture {standing[i]:g} is not "
                             f"strictly between lower {lower[i]:g} and upper {upper[i]:g}")
        return cls(
            lengths=lengths, masses=masses, inertias=inertias, coms=coms,
            gravity=as_vector(f"{where}.gravity", m["gravity"], 3),
            joint_viscous_friction=positive_scalar(f"{where}.joint_viscous_friction",
                                                   m["joint_viscous_friction"], allow_zero=True),
            standing_posture=standing,
            stance_switch_width=positive_scalar(f"{where}.stance_switch_width", m["stance_switch_width"]),
            joint_lower=lower, joint_upper=upper,
            stop_frequency=positive_scalar(f"{where}.joint_stops.frequency", stops["frequency"], allow_zero=True),
            stop_damping_ratio=positive_scalar(f"{where}.joint_stops.damping_ratio", stops["damping_ratio"],
                                               allow_zero=True),
        )

    def perturbed(self, relative_mismatch: float, seed: int,
                  joint_viscous_friction: float | None = None) -> "BipedParams":
        """Each link mass and inertia scaled by exactly (1 +/- relative_mismatch), signs from seed."""
        s = _signs(26, seed)
        masses = self.masses * (1.0 + relative_mismatch * s[:13])
        inertias = self.inertias * (1.0 + relative_mismatch * s[13:])[:, None, None]
        fric = self.joint_viscous_friction if joint_viscous_friction is None else joint_viscous_friction
        return dataclasses.replace(self, masses=masses, inertias=inertias, joint_viscous_friction=fric)


def load_biped(path: str | Path | None = None, true_plant: bool = False,
               seed: int | None = None) -> BipedParams:
    """Nominal (default) or true-plant biped parameters from the YAML file (package default if None)."""
    path = Path(path) if path is not None else Path(str(DATA / "biped.yaml"))
    doc = load_yaml(path)
    nominal = BipedParams.from_mapping(doc, str(path))
    if not true_plant:
        return nominal
    tp = doc["true_plant"]
    require_keys(tp, _BP_TRUE_KEYS, f"{path}: true_plant")
    rel = positive_scalar(f"{path}: true_plant.relative_mismatch", tp["relative_mismatch"], allow_zero=True)
    fric = positive_scalar(f"{path}: true_plant.joint_viscous_friction", tp["joint_viscous_friction"], True)
    return nominal.perturbed(rel, int(tp["seed"] if seed is None else seed), fric)
