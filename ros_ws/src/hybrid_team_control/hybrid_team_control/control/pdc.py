"""Run-time side of the precomputed gains: the PDC law (69) from a gain artifact.

    u = sum_k h_k(e) K_k e,   h_k from the TP weighting functions at the scheduling vector of e

A controller refuses an artifact whose model hash is not the hash of the nominal model it runs
(stale gains), or whose format it does not know.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..artifact import DesignContract, load_artifact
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
        self.agent_type = str(a["agent_type"])
        self.kind = str(a["design_kind"])
        self.K = np.ascontiguousarray(a["K"])
        self.n = self.K.shape[2]
        self.indices = a["sched_indices"].astype(int)
        self.minus = a["sched_minus"].astype(int) if "sched_minus" in a else np.full(self.indices.size, -1)
        self.tp = TPModel.from_arrays({k[3:]: v for k, v in a.items() if k.startswith("tp_")})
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
