"""What the LMI synthesis returns and raises: the design (:class:`LMIResult`), its numpy
certificate (:class:`Certificate`, the (76)/(78) blocks of Theorem 3 / Remark 5 re-evaluated), the
rho bisection (:class:`RhoSearch`) and :class:`InfeasibleDesign`.  Re-exported by :mod:`.lmi`."""
from __future__ import annotations

import dataclasses

import numpy as np


class InfeasibleDesign(ValueError):
    """The LMIs have no (certified) solution.  Attributes name what fails."""

    def __init__(self, message: str, *, vertex: int | None = None, block: str | None = None,
                 max_eig: float | None = None, rho: float | None = None, kind: str | None = None,
                 min_feasible_rho: float | None = None, attempts: list | None = None):
        super().__init__(message)
        self.vertex = vertex
        self.block = block
        self.max_eig = max_eig
        self.rho = rho
        self.kind = kind
        self.min_feasible_rho = min_feasible_rho
        self.attempts = attempts or []


@dataclasses.dataclass
class Certificate:
    """Numpy re-evaluation of a design (never the solver's own numbers)."""
    block: str                     # "(76)" or "(78)"
    max_eig: np.ndarray            # (L,) max eigenvalue of the full block at each vertex
    min_eig_W: float               # min eigenvalue of W
    lambda_: float | None = None   # H2: e0^T W^{-1} e0, the certified bound V(e0)
    region_max_eig: np.ndarray | None = None   # (L,) max eigenvalue of the pole-region blocks (N49)
    max_eig_W: float | None = None             # max eigenvalue of W (the W <= w_max I bound, N51)

    @property
    def violation(self) -> np.ndarray:
        """(L,) max eigenvalue over every block of each vertex ((76)/(78) and the pole region)."""
        if self.region_max_eig is None:
            return np.asarray(self.max_eig)
        return np.maximum(self.max_eig, self.region_max_eig)

    @property
    def worst_vertex(self) -> int:
        return int(np.argmax(self.violation))

    @property
    def max_block_eig(self) -> float:
        return float(np.max(self.violation))

    @property
    def margin(self) -> float:
        """Certified margin: min(-max block eigenvalue, min eigenvalue of W)."""
        return float(min(-self.max_block_eig, self.min_eig_W))


@dataclasses.dataclass
class LMIResult:
    W: np.ndarray                  # (n, n)
    Y: np.ndarray                  # (L, m, n)
    K: np.ndarray                  # (L, m, n), K_k = Y_k W^{-1}
    rho: float | None
    kind: str                      # "hinf" | "h2"
    solver: str                    # solver that produced the accepted point
    formulation: str               # "full" | "reduced"
    status: str                    # solver status of the accepted point
    solve_time_s: float            # total solver time (all rounds / attempts)
    compile_time_s: float          # total cvxpy compile / problem set-up time
    certificate: Certificate
    lambda_: float | None = None   # H2: the solver's lambda (certificate.lambda_ is e0^T W^-1 e0)
    e0: np.ndarray | None = None
    margin: float = 1e-3           # margin requested from the solver
    certify_margin: float = 5e-4   # margin the certificate was required to meet
    vertices_used: list[int] = dataclasses.field(default_factory=list)
    rounds: int = 1
    attempts: list[dict] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    wall_time_s: float = 0.0
    lemma_rows: np.ndarray | None = None   # E of the 2 E E^T term (None: the paper's 2I)
    pole_region: object = None     # lmi_regions.PoleRegion imposed with the blocks (None: none)

    @property
    def P(self) -> np.ndarray:
        """Lyapunov matrix P = W^{-1} of (71)."""
        return np.linalg.inv(self.W)


@dataclasses.dataclass
class RhoSearch:
    rho: float                     # smallest certified-feasible rho found
    result: LMIResult              # design at rho
    rho_infeasible: float | None   # largest rho found infeasible (None: lo itself was feasible)
    history: list[tuple[float, bool]]
