"""Gain artifacts: the contract between the offline design (design/) and run-time control (control/).

One `.npz` per agent type and design kind (`<agent_type>_<kind>.npz`, layout in design/gains/README.md):
the PDC gains K_k (69), the TP model of the scheduling (68), the LMI certificate (W, Y_k, the vertex
matrices) and what the design assumed about the run, `DesignContract`:

* `reference_rate` — the reference model (27)/(28) is X_r' = rate (r - X_r); the error system the
  gains were synthesized for has A_r = -rate I, so the controllers must run the same rate;
* `coupling_gain`, `coupled_agents` — the co-channel coupling the H-infinity design bounds (the
  number of other agents of a team that couple into one agent, times the gain);
* `region` — the certified region of the error state (name, index, range per scheduled or bounded
  coordinate): the certificate holds inside it;
* `model_hash` — the nominal model the design linearized; a controller refuses other gains (stale).

Readers import numpy and yaml only (no LMI or TP-transformation code): controllers load these.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
REQUIRED = ("format_version", "K", "W", "Y", "vertices_A", "model_hash", "design_kind")


class ArtifactError(ValueError):
    """A gain file that is missing, unreadable, of another format, or lacks an entry."""


def artifact_name(agent_type: str, kind: str) -> str:
    """File name of the design `kind` ("hinf" | "h2") for `agent_type` ("leader" | "follower")."""
    return f"{agent_type}_{kind}.npz"


def write_artifact(path: Path, arrays: dict) -> str:
    """Write atomically (a temporary file renamed over `path`); returns the file's SHA-256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_artifact(path: str | Path) -> dict:
    """The arrays of a gain artifact; ArtifactError naming the file and the problem."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: gain file not found (run `hybrid-team design`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one clear error
        raise ArtifactError(f"{path}: not a readable gain artifact ({exc})") from None
    for key in REQUIRED:
        if key not in arrays:
            raise ArtifactError(f"{path}: gain artifact lacks '{key}'")
    try:
        version = arrays["format_version"].item()
    except (ValueError, AttributeError):          # not a single value
        version = None
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        raise ArtifactError(f"{path}: format_version {version!r}: expected {FORMAT_VERSION}")
    for key in ("model_hash", "design_kind", "agent_type"):
        if key in arrays and (arrays[key].ndim != 0 or arrays[key].dtype.kind != "U"):
            raise ArtifactError(f"{path}: {key}: expected one string")
    return arrays


@dataclass(frozen=True)
class DesignContract:
    """What a gain artifact's design assumed about the run (see the module docstring)."""
    agent_type: str
    kind: str
    model_hash: str
    reference_rate: float
    coupling_gain: float
    coupled_agents: int
    region: tuple          # ((name, index, lower, upper), ...)

    @classmethod
    def of(cls, arrays: dict, where: str = "gain artifact") -> "DesignContract":
        """From the arrays of `load_artifact` (the design configuration stored in `config_yaml`).

        Only the keys of the contract are read, with yaml, not through design/design_config.py: a
        controller process imports nothing of design/ (tests/test_artifact_contract.py), and an
        artifact designed from an older file (e.g. one with the removed `roster` key) still runs."""
        import yaml
        try:
            cfg = yaml.safe_load(str(arrays["config_yaml"]))
            agent_type = str(arrays["agent_type"])
            acfg = cfg["agents"][agent_type]
            region = tuple((str(r["name"]), int(r["index"]), float(r["range"][0]), float(r["range"][1]))
                           for r in acfg.get("region") or ())
            return cls(agent_type=agent_type, kind=str(arrays["design_kind"]),
                       model_hash=str(arrays["model_hash"]),
                       reference_rate=float(cfg["reference_rate"]),
                       coupling_gain=float(cfg["coupling"]["gain"]),
                       coupled_agents=int(acfg["coupled_agents"]), region=region)
        except (yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError, IndexError) as exc:
            raise ArtifactError(f"{where}: its stored design configuration does not say what the design "
                                f"assumed ({type(exc).__name__}: {exc})") from None


def load_contract(path: str | Path) -> DesignContract:
    return DesignContract.of(load_artifact(path), str(path))
