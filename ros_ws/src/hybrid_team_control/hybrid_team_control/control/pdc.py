"""Run-time side of the precomputed gains: the PDC law (69) from a gain artifact.

    u = sum_k h_k(e) K_k e,   h_k from the TP weighting functions at the scheduling vector of e

A controller refuses an artifact whose model hash is not the hash of the nominal model it runs
(stale gains), or whose format it does not know.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..artifact import ArtifactError, DesignContract, load_artifact
from .tp_weights import TPModel


class StaleGains(ValueError):
    """The gain artifact was designed for other model parameters."""


class PDCLaw:
    """u = sum_k h_k(e) K_k e (69) from a stored design."""

    def __init__(self, path: str | Path, expected_model_hash: str | None = None):
        self.path = Path(path)
        a = load_artifact(self.path)
        self.model_hash = str(a["model_hash"])
        if expected_model_hash is not None and expected_model_hash != self.model_hash:
            raise StaleGains(f"{self.path}: gains designed for model {self.model_hash[:12]}..., "
                             f"this controller runs model {expected_model_hash[:12]}... (re-run `hybrid-team design`)")
        self.contract = DesignContract.of(a, str(self.path))    # what the design assumed (reference rate, ...)
        self.agent_type = str(a["agent_type"]) if "agent_type" in a else ""
        self.kind = str(a["design_kind"])
        where = f"{self.path}: gain artifact"
        try:
            K = np.asarray(a["K"])
            if K.ndim != 3 or K.dtype.kind not in "fiu" or 0 in K.shape:
                raise ArtifactError(f"{where}: K must be a real (vertices, inputs, states) array, got {K.dtype} {K.shape}")
            self.K = np.ascontiguousarray(K, dtype=np.float64)
            if not np.all(np.isfinite(self.K)):
                raise ArtifactError(f"{where}: K contains NaN or Inf")
            self.n = self.K.shape[2]
            self.indices = np.asarray(a["sched_indices"])
            self.minus = np.asarray(a["sched_minus"]) if "sched_minus" in a else np.full(self.indices.size, -1)
            for name, idx, lo in (("sched_indices", self.indices, 0), ("sched_minus", self.minus, -1)):
                if idx.ndim != 1 or idx.dtype.kind not in "iu" or (idx.size and (idx.min() < lo or idx.max() >= self.n)):
                    raise ArtifactError(f"{where}: {name} must be integer indices into the {self.n} error states")
            self.indices, self.minus = self.indices.astype(int), self.minus.astype(int)
            if self.minus.shape != self.indices.shape:
                raise ArtifactError(f"{where}: sched_minus and sched_indices differ in length")
            self.tp = TPModel.from_artifact(a)
        except ArtifactError:
            raise
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise ArtifactError(f"{where}: unusable gains or TP model ({type(exc).__name__}: {exc})") from None
        if self.tp.lower.size != self.indices.size or self.tp.n_vertices != self.K.shape[0]:
            raise ArtifactError(f"{where}: the TP model ({self.tp.lower.size} parameters, {self.tp.n_vertices} "
                                f"vertices) does not fit the gains ({self.indices.size} scheduled states, "
                                f"{self.K.shape[0]} vertex gains)")
        if not all(np.all(np.isfinite(w)) for w in self.tp.weights):
            raise ArtifactError(f"{where}: TP weighting functions contain NaN or Inf")
        spread = np.abs(self.K - self.K[0]).max()
        # with the vertex-independent input matrix the LMI optimum has Y_k equal at every vertex (N18):
        # then the PDC sum collapses to one gain and the weights need not be evaluated at run time
        self.single = bool(spread <= 1e-12 * max(1.0, np.abs(self.K).max()))
        self.K0 = self.K[0]

    def scheduling(self, e: np.ndarray) -> np.ndarray:
        p = e[self.indices].copy()
        rel = self.minus >= 0
        p[rel] -= e[self.minus[rel]]
        return p

    def weights(self, e: np.ndarray) -> np.ndarray:
        return self.tp.weights_at(self.scheduling(e))

    def __call__(self, e: np.ndarray) -> np.ndarray:
        if e.shape != (self.n,):
            raise ValueError(f"error state: expected length {self.n}, got shape {e.shape}")
        if self.single:
            return self.K0 @ e
        h = self.weights(e)
        return np.tensordot(h, self.K, axes=1) @ e
