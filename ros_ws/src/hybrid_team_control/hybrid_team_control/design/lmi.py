r"""LMI synthesis of the PDC gains: robust H-inf (Theorem 3, (76)) and H2 (Remark 5, (78)-(80)).

Model (70) and law (69)
-----------------------
``de/dt = sum_k h_k [A_k e + g u + D_k v + Am_k x_other]`` with ``u = sum_k h_k K_k e``.  The input
matrix ``g`` (``\tilde g_o`` in the paper) is the same at every vertex: the control split of the
paper makes it ``[0; I]``.  Arrays: ``A`` (L, n, n), ``D`` (L, n, nv), ``Am`` (L, n, nx), ``g``
(n, m).  ``Rt = R + deps^2 I``; ``C_q`` is a factor with ``C_q^T C_q = Qt`` (eigen-factor, zero rows
dropped: ``Qt`` is PSD and singular in the paper, ``diag(0, Q1, Q2[, 0])``, so no Cholesky).

The (76) block of vertex k, with ``Phi_k = A_k W + W A_k^T + g Y_k + Y_k^T g^T + 2I + S_k`` and
``S_k = (Am_k Am_k^T + D_k D_k^T) / rho^2`` ((78): ``S_k = 0``)::

    F_k(W, Y_k) = [[Phi_k,     Y_k^T,   W C_q^T, W dF^T],
                   [Y_k,     -Rt^{-1},  0,       0     ],
                   [C_q W,    0,       -I,       0     ],
                   [dF W,     0,        0,      -I     ]]  < 0.

Structure: the optimal Y_k is known in closed form
----------------------------------------------------
By the Schur complement (the lower-right block is negative definite), ``F_k < 0`` iff (77)::

    Phi_k + Y_k^T Rt Y_k + W (Qt + dF^T dF) W < 0.

The only Y_k-dependent part is ``g Y_k + Y_k^T g^T + Y_k^T Rt Y_k``.  Completing the square,

    g Y + Y^T g^T + Y^T Rt Y = (Y + Rt^{-1} g^T)^T Rt (Y + Rt^{-1} g^T) - g Rt^{-1} g^T,

and the first term is PSD and vanishes exactly at ``Y = -Rt^{-1} g^T``.  So for *every* W and
every vertex, ``Y* = -Rt^{-1} g^T`` minimises the left-hand side of (77) in the Loewner order: if
any ``(W, Y_k)`` satisfies (77), then ``(W, Y*)`` does too (with at least as much margin in the
Schur form).  Because g is vertex independent, Y* is the same at all vertices.  (77) is therefore
equivalent to LMIs in W alone::

    [[A_k W + W A_k^T - g Rt^{-1} g^T + 2I + S_k,  W C^T],
     [C W,                                        -I   ]]  < 0,   C^T C = Qt + dF^T dF,

(``C`` is one eigen-factor of ``Qt + dF^T dF``, at most n rows; stacking ``[C_q; dF]`` is
equivalent) and the PDC gains ``K_k = Y* W^{-1} = -Rt^{-1} g^T P`` coincide at every vertex: the
design is a common (LQR-like) gain.  Follower sizes (n = 36, m = 12, L = 160): 666 variables instead
of 666 + 160 * 432 = 69 786, blocks of order n + rows(C) <= 2n = 72 instead of
n + m + rank(Qt) + rows(dF) (108 here, 120 with a square Qt^{1/2}).  With constant g the PDC closed
loop is ``sum_k h_k (A_k + g K_k)`` (no cross terms), a convex combination of the vertex loops.

Margins.  Strictness is enforced as ``block <= -margin I`` and ``W >= margin I``.  The reduced LMI
is written so that it is *exactly* the statement ``F_k(W, Y*) <= -m I`` of the full block: shifting
the Schur complement by m gives::

    [[A_k W + W A_k^T + 2I + S_k + c0(m), W C^T], [C W, -I]] <= -m I,
    c0(m) = g Y* + Y*^T g^T + Y*^T (Rt^{-1} - m I)^{-1} Y*        (c0(0) = -g Rt^{-1} g^T)

(needs ``m < 1`` and ``m < 1 / lambda_max(Rt)``, else the -Rt^{-1} block of (76) itself cannot
have margin m).  With a margin the exactly optimal Y would be ``-(Rt^{-1} - mI) g^T``; keeping
``Y* = -Rt^{-1} g^T`` costs ``m^2 g (Rt^{-1} - m I)^{-1} g^T = O(m^2)`` in the shifted Schur form,
which is negligible.

H2 (Remark 5) and the misprinted (80)
-------------------------------------
(78) is (76) without the ``1/rho^2`` terms.  The design minimises the bound ``V(e0) = e0^T W^{-1}
e0``.  The printed (80), ``[[lambda I, e0^T], [e0, -W]] < 0``, is garbled: its (1, 1) entry forces
``lambda < 0`` and its Schur complement then reads ``lambda < -e0^T W^{-1} e0``, so "min lambda" is
unbounded below and never bounds V(e0) from above.  The correct epigraph of ``e0^T W^{-1} e0``
(Schur complement with respect to ``W > 0``) is::

    [[lambda, e0^T], [e0, W]] >= 0   <=>   lambda >= e0^T W^{-1} e0,

which is what :func:`synthesize_h2` implements (``lambda`` is a scalar: e0 is one vector).

Solvers (measured on the shared 2-core machine, ``bench/design_lmi.py``, L = 160, rho = 6.5)
-----------------------------------------------------------------------------------------------
* ``"SCS"``, ``"CLARABEL"``, ``"CVXOPT"``: through cvxpy, for either formulation.  Clarabel's KKT
  system holds a dense (N(N+1)/2)^2 block per PSD cone and stock CVXOPT scales every column of G
  per cone: on the *reduced* follower problem with only 2 vertices Clarabel took 17 s, stock CVXOPT
  2.1 s (13 s with 10 vertices), SCS 1.0 s (10 vertices).
* ``"CVXOPT_KKT"``: CVXOPT's primal-dual interior-point method (``cvxopt.solvers.conelp``) called
  directly on the reduced problem with a matrix-free G and a structure-exploiting KKT solver: for
  ``G_k(W) = U_k W E^T + E W U_k^T`` (``U_k = [A_k; C]``, ``E = [I; 0]``) and cone scalings Z_k the
  Schur-complement matrix is ``2 T^T sum_k (P1_k (x) P2_k + P3_k (x) P3_k^T) T`` with
  ``P1 = U^T Z U``, ``P2 = E^T Z E``, ``P3 = E^T Z U`` (n x n each; T maps the upper triangle of W
  to vec W); the vertex sum is one GEMM.  Same iterates as stock CVXOPT (checked), interior points,
  and a Farkas certificate when infeasible (used to name the vertex).  BLAS is run single-threaded
  inside (see :class:`_BlasThreads`).
* ``"auto"`` (default): ``"CVXOPT_KKT"`` for the reduced formulation, ``"SCS"`` for the full one
  (the only stock solver whose memory fits the full follower problem).

Benchmark (wall time, peak RSS, certified margin = -max block eigenvalue; margin asked 1e-3)::

                         full (76)/(78) + SCS        reduced, CVXOPT_KKT     + cutting planes
    leader   H-inf         9.7 s   302 MB  1.0e-3      1.6 s  107 MB 7e-3     0.13 s  69 MB (6 v.)
    leader   H2          144   s   304 MB  9.8e-4      8.1 s  107 MB 1e-3     1.5 s   74 MB (28 v.)
    follower H-inf        89   s  1846 MB  1.0e-3     10.2 s  342 MB 4e-2     1.5 s  149 MB (8 v.)
    follower H2         > 1200 s (timeout)            54   s  340 MB 1e-3    47   s  209 MB (53 v.)

So the default is the reduced formulation with ``"CVXOPT_KKT"``; use ``cutting_planes=True`` for
H-inf (60-75x faster than full + SCS).  For H2 the optimum is on the margin of ~1/3 of the vertices,
so cutting planes gain little (47 s vs 54 s).

SCS's margin problem.  SCS returns points *on* the margin or outside it with status "optimal"
(here: H2, eps 1e-4: max block eigenvalue +1.9e-3 with margin 1e-3 asked; eps 1e-5: the (80) Schur
block violated).  A solver status is never trusted: every point is certified with numpy
(``eigvalsh`` of the full (76)/(78) block from W and Y, ``lambda >= e0^T W^{-1} e0``), at
``certify_margin`` (default margin / 2).  A failed SCS point is re-solved with a 4x larger internal
margin and ``eps_abs = eps_rel = 1e-7``; if that fails too and ``fallback=True`` the reduced problem
is solved with ``"CVXOPT_KKT"``.  Every attempt is recorded in ``LMIResult.attempts`` / ``notes``;
``escalate=False`` turns the ladder off (then a failed certificate raises).

Cutting planes (``cutting_planes=True``): solve with a few vertices (the hardest-looking one plus
farthest-point samples), certify all L blocks with numpy at the solution, add the most violated
vertices, repeat until all L are certified.  An infeasible sub-problem proves the full problem
infeasible (it is a relaxation).  With the full formulation, vertices not imposed get Y* (the best
Y for the given W).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
import warnings
from typing import Callable, Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

__all__ = [
    "Certificate",
    "InfeasibleDesign",
    "LMIResult",
    "RhoSearch",
    "check_certificate",
    "example_vertex_set",
    "h2_lmi_blocks",
    "hinf_lmi_blocks",
    "min_feasible_rho",
    "psd_factor",
    "structured_Y",
    "synthesize_h2",
    "synthesize_hinf",
]

_LAM_RTOL = 1e-5   # accepted relative shortfall of the solver's lambda below e0^T W^-1 e0
SOLVERS = ("auto", "SCS", "CLARABEL", "CVXOPT", "CVXOPT_KKT")
_IPM = ("CLARABEL", "CVXOPT", "CVXOPT_KKT")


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

    @property
    def worst_vertex(self) -> int:
        return int(np.argmax(self.max_eig))

    @property
    def max_block_eig(self) -> float:
        return float(np.max(self.max_eig))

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


# ----------------------------------------------------------------------------- small helpers
def psd_factor(Q: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """C with C^T C = Q for a PSD (possibly singular) Q; eigen-factor, zero rows dropped."""
    Q = np.asarray(Q, dtype=float)
    Q = 0.5 * (Q + Q.T)
    w, V = np.linalg.eigh(Q)
    scale = max(float(np.max(np.abs(w))) if w.size else 0.0, np.finfo(float).tiny)
    if w.size and w.min() < -1e-9 * scale:
        raise ValueError(f"matrix is not PSD (min eigenvalue {w.min():.3e})")
    keep = w > rtol * scale
    return (V[:, keep] * np.sqrt(w[keep])).T


def structured_Y(g: np.ndarray, Rt: np.ndarray) -> np.ndarray:
    """The optimal Y* = -Rt^{-1} g^T (the same at every vertex; see the module docstring)."""
    return -np.linalg.solve(np.asarray(Rt, float), np.asarray(g, float).T)


def _as_matrix(x, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        return float(x) * np.eye(n)
    if x.ndim == 1:
        if x.shape[0] != n:
            raise ValueError(f"{name}: expected {n} diagonal entries, got {x.shape[0]}")
        return np.diag(x)
    return x


class _BlasThreads:
    """Limit every loaded OpenBLAS (numpy's, scipy's and cvxopt's are three separate copies) to
    ``n`` threads inside the block, like threadpoolctl (not a dependency here) does.

    The structured solver does many small dense operations (orders 36..1300); on a shared 2-core
    machine multi-threaded OpenBLAS calls stall on busy cores: a 667 x 667 Cholesky measured 0.01 to
    0.9 s with 2 threads and 3-5 ms with 1.  No-op where the libraries cannot be found.
    """

    _SET = ("openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
            "scipy_openblas_set_num_threads")
    _GET = ("openblas_get_num_threads", "scipy_openblas_get_num_threads64_",
            "scipy_openblas_get_num_threads")

    def __init__(self, n: int | None):
        self.n = n
        self.saved = []

    @staticmethod
    def _libs():
        import ctypes

        out = []
        try:
            with open("/proc/self/maps") as fh:
                paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()
                                and ln.split()[-1].startswith("/")})
        except OSError:
            return out
        for path in paths:
            try:
                lib = ctypes.CDLL(path, mode=ctypes.RTLD_LOCAL)
            except OSError:
                continue
            st = next((getattr(lib, nm) for nm in _BlasThreads._SET if hasattr(lib, nm)), None)
            gt = next((getattr(lib, nm) for nm in _BlasThreads._GET if hasattr(lib, nm)), None)
            if st is not None and gt is not None:
                gt.restype = ctypes.c_int
                out.append((st, gt))
        return out

    def __enter__(self):
        if self.n is None:
            return self
        try:
            for st, gt in self._libs():
                self.saved.append((st, int(gt())))
                st(int(self.n))
        except Exception:  # pragma: no cover - best effort only
            pass
        return self

    def __exit__(self, *exc):
        for st, old in self.saved:
            try:
                st(old)
            except Exception:  # pragma: no cover
                pass
        self.saved = []
        return False


class _Progress:
    def __init__(self, progress):
        self.t0 = time.perf_counter()
        if progress is False:
            self.fn = None
        elif progress is None:
            self.fn = lambda msg: print(msg, file=sys.stderr, flush=True)
        else:
            self.fn = progress

    def __call__(self, msg: str) -> None:
        if self.fn is not None:
            self.fn(f"[lmi {time.perf_counter() - self.t0:7.2f}s] {msg}")


@dataclasses.dataclass
class _Data:
    kind: str
    A: np.ndarray        # (L, n, n)
    g: np.ndarray        # (n, m)
    const: np.ndarray    # (L, n, n)  2I + S_k/rho^2   (h2: 2I)
    Cq: np.ndarray       # (q, n)     Qt factor
    dF: np.ndarray       # (r, n)
    Rt: np.ndarray       # (m, m)
    Rti: np.ndarray      # (m, m)
    C: np.ndarray        # (p, n)     factor of Qt + dF^T dF
    rho: float | None
    e0: np.ndarray | None

    @property
    def L(self) -> int:
        return self.A.shape[0]

    @property
    def n(self) -> int:
        return self.A.shape[1]

    @property
    def m(self) -> int:
        return self.g.shape[1]

    @property
    def block_name(self) -> str:
        return "(76)" if self.kind == "hinf" else "(78)"

    def c0(self, margin: float) -> np.ndarray:
        """Constant of the margin-exact reduced LMI (module docstring)."""
        Ys = structured_Y(self.g, self.Rt)
        M = self.Rti - margin * np.eye(self.m)
        gY = self.g @ Ys
        return gY + gY.T + Ys.T @ np.linalg.solve(M, Ys)

    def max_margin(self) -> float:
        return float(min(1.0, 1.0 / np.max(np.linalg.eigvalsh(self.Rt))))


def _prepare(kind, A, D, Am, g, Qt, R, dF, deps, rho, e0=None, lemma_rows=None) -> _Data:
    A = np.asarray(A, dtype=float)
    if A.ndim == 2:
        A = A[None]
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise ValueError(f"A must be (L, n, n), got {A.shape}")
    L, n, _ = A.shape
    g = np.asarray(g, dtype=float)
    if g.ndim != 2 or g.shape[0] != n:
        raise ValueError(f"g must be (n, m) = ({n}, m), got {g.shape}")
    m = g.shape[1]
    Qt = _as_matrix(Qt, n, "Qt")
    R = _as_matrix(R, m, "R")
    dF = _as_matrix(0.0 if dF is None else dF, n, "dF")
    if dF.shape[1] != n or Qt.shape != (n, n) or R.shape != (m, m):
        raise ValueError("shape mismatch in Qt (n, n), R (m, m) or dF (r, n)")
    Rt = R + float(deps) ** 2 * np.eye(m)
    if np.min(np.linalg.eigvalsh(0.5 * (Rt + Rt.T))) <= 0:
        raise ValueError("Rt = R + deps^2 I must be positive definite")
    Rti = np.linalg.inv(Rt)
    Rti = 0.5 * (Rti + Rti.T)
    if lemma_rows is None:
        const = np.broadcast_to(2.0 * np.eye(n), (L, n, n)).copy()
    else:   # Lemma 1 applied to E^T dV/de: 2I -> 2 E E^T (uncertainty matched to range(E), N18)
        E = np.asarray(lemma_rows, dtype=float)
        if E.ndim != 2 or E.shape[0] != n:
            raise ValueError(f"lemma_rows must be (n, k) = ({n}, k), got {E.shape}")
        const = np.broadcast_to(2.0 * E @ E.T, (L, n, n)).copy()
    if kind == "hinf":
        if rho is None or not rho > 0:
            raise ValueError("rho must be > 0")
        S = np.zeros((L, n, n))
        for name, X in (("D", D), ("Am", Am)):
            if X is None:
                continue
            X = np.asarray(X, dtype=float)
            if X.ndim == 2:
                X = np.broadcast_to(X, (L,) + X.shape)
            if X.shape[0] != L or X.shape[1] != n:
                raise ValueError(f"{name} must be (L, n, *) = ({L}, {n}, *), got {X.shape}")
            S += X @ X.transpose(0, 2, 1)
        const += S / float(rho) ** 2
    Cq = psd_factor(Qt)
    C = psd_factor(Qt + dF.T @ dF)
    if e0 is not None:
        e0 = np.asarray(e0, dtype=float).reshape(-1)
        if e0.shape[0] != n:
            raise ValueError(f"e0 must have {n} entries")
    return _Data(kind, A, g, const, Cq, dF, Rt, Rti, C, None if kind == "h2" else float(rho), e0)


# ----------------------------------------------------------------------------- numpy blocks
def _full_blocks(d: _Data, W: np.ndarray, Y: np.ndarray, idx=None) -> np.ndarray:
    """Full (76)/(78) blocks, (len(idx), N, N), evaluated with numpy."""
    idx = np.arange(d.L) if idx is None else np.asarray(idx)
    A = d.A[idx]
    Y = np.asarray(Y, dtype=float)
    if Y.ndim == 2:
        Y = np.broadcast_to(Y, (len(idx),) + Y.shape)
    else:
        Y = Y[idx]
    n, m = d.n, d.m
    q, r = d.Cq.shape[0], d.dF.shape[0]
    AW = A @ W
    gY = d.g @ Y
    Phi = AW + AW.transpose(0, 2, 1) + gY + gY.transpose(0, 2, 1) + d.const[idx]
    N = n + m + q + r
    F = np.zeros((len(idx), N, N))
    F[:, :n, :n] = Phi
    F[:, n:n + m, :n] = Y
    F[:, :n, n:n + m] = Y.transpose(0, 2, 1)
    F[:, n:n + m, n:n + m] = -d.Rti
    CqW = d.Cq @ W
    dFW = d.dF @ W
    o = n + m
    F[:, o:o + q, :n] = CqW
    F[:, :n, o:o + q] = CqW.T
    F[:, o:o + q, o:o + q] = -np.eye(q)
    o += q
    F[:, o:o + r, :n] = dFW
    F[:, :n, o:o + r] = dFW.T
    F[:, o:o + r, o:o + r] = -np.eye(r)
    return F


def _blocks_public(kind, W, Y, A_k, D_k, Am_k, g, Qt, Rt, dF, rho, lemma_rows=None):
    A_k = np.asarray(A_k, dtype=float)
    single = A_k.ndim == 2
    Rt = np.atleast_2d(np.asarray(Rt, dtype=float))
    m = np.asarray(g).shape[1]
    # _prepare takes R and deps: pass R = Rt, deps = 0
    d = _prepare(kind, A_k, D_k, Am_k, g, Qt, Rt if Rt.shape == (m, m) else Rt * np.eye(m),
                 dF, 0.0, rho, lemma_rows=lemma_rows)
    Y = np.asarray(Y, dtype=float)
    F = _full_blocks(d, np.asarray(W, dtype=float), Y if (Y.ndim == 2 or not single) else Y[0])
    return F[0] if single else F


def hinf_lmi_blocks(W, Y, A_k, D_k, Am_k, g, Qt, Rt, dF, rho, lemma_rows=None) -> np.ndarray:
    """The (76) block ``[[Phi_k, *, *, *], [Y_k, -Rt^{-1}, *, *], [Qt^{1/2} W, 0, -I, *],
    [dF W, 0, 0, -I]]`` evaluated with numpy (``Phi_k`` includes ``(Am Am^T + D D^T)/rho^2``).

    ``A_k`` (n, n) gives one block; (L, n, n) (with ``D_k``, ``Am_k`` stacked the same way and
    ``Y`` (m, n) or (L, m, n)) gives the (L, N, N) stack.  ``Qt^{1/2}`` is the eigen-factor of
    ``Qt`` with zero rows dropped (:func:`psd_factor`); ``N = n + m + rank(Qt) + rows(dF)``.
    """
    return _blocks_public("hinf", W, Y, A_k, D_k, Am_k, g, Qt, Rt, dF, rho, lemma_rows)


def h2_lmi_blocks(W, Y, A_k, g, Qt, Rt, dF, lemma_rows=None) -> np.ndarray:
    """The (78) block: (76) without the ``1/rho^2`` terms (see :func:`hinf_lmi_blocks`)."""
    return _blocks_public("h2", W, Y, A_k, None, None, g, Qt, Rt, dF, None, lemma_rows)


def _certify(d: _Data, W: np.ndarray, Y: np.ndarray) -> Certificate:
    F = _full_blocks(d, W, Y)
    max_eig = np.linalg.eigvalsh(F)[:, -1]
    minW = float(np.linalg.eigvalsh(0.5 * (W + W.T))[0])
    lam = None
    if d.e0 is not None:
        lam = float(d.e0 @ np.linalg.solve(W, d.e0)) if minW > 0 else math.inf
    return Certificate(d.block_name, max_eig, minW, lam)


def _gains(W: np.ndarray, Y: np.ndarray) -> np.ndarray:
    # K_k = Y_k W^{-1}  (W symmetric)
    return np.linalg.solve(W, Y.transpose(0, 2, 1)).transpose(0, 2, 1)


def check_certificate(result: LMIResult, A, D, Am, g, Qt, R, dF, deps, rho=None,
                      required_margin: float | None = None, e0=None) -> Certificate:
    """Re-evaluate a design with numpy ``eigvalsh``; raise :class:`InfeasibleDesign` unless every
    vertex block has max eigenvalue < -required_margin and W has min eigenvalue > required_margin
    (and, for H2, the solver's lambda >= e0^T W^{-1} e0).  ``D``, ``Am``, ``rho`` are ignored for
    H2 results.  Default ``required_margin``: ``result.certify_margin``.  Returns the certificate.
    """
    kind = result.kind
    rho = result.rho if rho is None else rho
    e0 = result.e0 if e0 is None else e0
    req = result.certify_margin if required_margin is None else float(required_margin)
    d = _prepare(kind, A, D if kind == "hinf" else None, Am if kind == "hinf" else None, g, Qt,
                 R, dF, deps, rho, e0, lemma_rows=getattr(result, "lemma_rows", None))
    W = np.asarray(result.W, dtype=float)
    if W.shape != (d.n, d.n):
        raise ValueError(f"W has shape {W.shape}, expected {(d.n, d.n)}")
    if not np.allclose(W, W.T, rtol=0, atol=1e-9 * max(1.0, np.abs(W).max())):
        raise InfeasibleDesign("W is not symmetric", block="W", kind=kind, rho=rho)
    W = 0.5 * (W + W.T)
    cert = _certify(d, W, result.Y)
    _raise_if_uncertified(d, cert, req, result.lambda_)
    return cert


def _raise_if_uncertified(d: _Data, cert: Certificate, req: float, lam_solver=None,
                          extra: str = "", attempts=None) -> None:
    rho_s = f" at rho={d.rho:g}" if d.rho is not None else ""
    if not cert.min_eig_W > 0:
        raise InfeasibleDesign(
            f"W not positive definite: min eigenvalue {cert.min_eig_W:+.3e}{extra}", block="W",
            max_eig=-cert.min_eig_W, rho=d.rho, kind=d.kind, attempts=attempts)
    k = cert.worst_vertex
    if not cert.max_eig[k] < -req:
        nbad = int(np.sum(~(cert.max_eig < -req)))
        raise InfeasibleDesign(
            f"vertex {k}: max eigenvalue of the {d.block_name} block is {cert.max_eig[k]:+.2e} "
            f"(must be < {-req:.1e}){rho_s}; {nbad} of {d.L} vertices fail{extra}",
            vertex=k, block=d.block_name, max_eig=float(cert.max_eig[k]), rho=d.rho, kind=d.kind,
            attempts=attempts)
    if not cert.min_eig_W > req:
        raise InfeasibleDesign(
            f"W >= margin I fails: min eigenvalue of W {cert.min_eig_W:+.3e} (must be > "
            f"{req:.1e}){extra}", block="W", max_eig=-cert.min_eig_W, rho=d.rho, kind=d.kind,
            attempts=attempts)
    if lam_solver is not None and cert.lambda_ is not None:
        if lam_solver < cert.lambda_ * (1 - _LAM_RTOL) - 1e-12:
            raise InfeasibleDesign(
                f"(80) Schur block [[lambda, e0^T], [e0, W]] is not PSD: lambda = {lam_solver:.6e} "
                f"< e0^T W^-1 e0 = {cert.lambda_:.6e}{extra}", block="(80)", kind=d.kind,
                attempts=attempts)


# ----------------------------------------------------------------------------- cvxpy models
def _cvxpy_model(d: _Data, idx, formulation: str, m_int: float):
    import cvxpy as cp

    n, m = d.n, d.m
    W = cp.Variable((n, n), symmetric=True, name="W")
    cons = [W >> max(m_int, getattr(d, "w_min", 0.0)) * np.eye(n)]   # gain bound (N21)
    blocks = []
    Ys = []
    if formulation == "reduced":
        C = d.C
        p = C.shape[0]
        c0 = d.c0(m_int)
        CW = C @ W if p else None
        for k in idx:
            X = d.A[k] @ W + W @ d.A[k].T + (d.const[k] + c0)
            if p:
                B = cp.bmat([[X, CW.T], [CW, -np.eye(p)]])
            else:
                B = X
            blocks.append(B << -m_int * np.eye(n + p))
    elif formulation == "full":
        q, r = d.Cq.shape[0], d.dF.shape[0]
        CqW = d.Cq @ W if q else None
        dFW = d.dF @ W if r else None
        for k in idx:
            Yk = cp.Variable((m, n), name=f"Y{k}")
            Ys.append(Yk)
            gY = d.g @ Yk
            Phi = d.A[k] @ W + W @ d.A[k].T + gY + gY.T + d.const[k]
            # lower-triangular blocks (i, j), i >= j; the rest is zero / mirrored
            low = {(0, 0): Phi, (1, 0): Yk, (1, 1): -d.Rti}
            sizes = [n, m]
            for Mj, sz in ((CqW, q), (dFW, r)):
                if sz:
                    i = len(sizes)
                    sizes.append(sz)
                    low[(i, 0)] = Mj
                    low[(i, i)] = -np.eye(sz)
            rows = []
            for i, si in enumerate(sizes):
                row = []
                for j, sj in enumerate(sizes):
                    if (i, j) in low:
                        row.append(low[(i, j)])
                    elif (j, i) in low:
                        row.append(low[(j, i)].T)
                    else:
                        row.append(np.zeros((si, sj)))
                rows.append(row)
            B = cp.bmat(rows)
            N = n + m + q + r
            blocks.append(B << -m_int * np.eye(N))
    else:
        raise ValueError(f"formulation must be 'reduced' or 'full', got {formulation!r}")
    cons += blocks
    lam = None
    if d.kind == "h2":
        lam = cp.Variable(name="lambda")
        e0 = d.e0
        cons.append(cp.bmat([[cp.reshape(lam, (1, 1), order="F"), e0[None, :]],
                             [e0[:, None], W]]) >> 0)
        obj = cp.Minimize(lam)
    else:
        obj = cp.Minimize(0)
    return cp.Problem(obj, cons), W, Ys, lam, blocks


_SCS_DEFAULTS = dict(eps_abs=1e-5, eps_rel=1e-5, max_iters=20000)


def _solve_cvxpy(d, idx, formulation, solver, m_int, solver_opts, verbose, prog):
    import cvxpy as cp

    t0 = time.perf_counter()
    prob, W, Ys, lam, blocks = _cvxpy_model(d, idx, formulation, m_int)
    t_build = time.perf_counter() - t0
    if solver_opts is None:     # our defaults; pass {} for plain cvxpy/solver defaults
        opts = dict(_SCS_DEFAULTS) if solver == "SCS" else {}
        opts["canon_backend"] = "SCIPY"
    else:
        opts = dict(solver_opts)
    prog(f"cvxpy {formulation} {d.kind}: {len(idx)} vertices, n={d.n}; solving with {solver} "
         f"(internal margin {m_int:.1e}, options {opts})")
    t1 = time.perf_counter()
    status = "solver_error"
    err = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            prob.solve(solver=solver, verbose=verbose, **opts)
        status = prob.status
        if caught:
            err = "; ".join(str(w.message) for w in caught)
    except cp.error.SolverError as e:  # noqa: PERF203
        err = str(e)
    wall = time.perf_counter() - t1
    comp = (prob.compilation_time or 0.0) + t_build
    st = prob.solver_stats
    solve_t = st.solve_time if (st is not None and st.solve_time is not None) else \
        max(wall - (prob.compilation_time or 0.0), 0.0)
    out = dict(status=status, W=None, Y=None, lam=None, weights=None, compile_time=comp,
               solve_time=solve_t, wall=wall + t_build, error=err)
    if W.value is not None:
        Wv = 0.5 * (W.value + W.value.T)
        out["W"] = Wv
        if formulation == "full":
            out["Y"] = np.stack([Yk.value for Yk in Ys])
        out["lam"] = None if lam is None else float(lam.value)
    if status in ("infeasible", "infeasible_inaccurate"):
        w = []
        for c in blocks:
            dv = c.dual_value
            w.append(np.nan if dv is None else float(np.trace(np.atleast_2d(dv))))
        out["weights"] = np.array(w)
    prog(f"{solver}: status {status}, compile {comp:.2f}s, solve {solve_t:.2f}s")
    return out


# ----------------------------------------------------------------------------- structured IPM
class _StructuredSDP:
    """Reduced (76)/(78) as a cvxopt ``conelp`` with matrix-free G and a structured KKT solver.

    Variables x = [upper-triangle entries of W (row-major), lambda (H2 only)].  Cones (all 's'):
    W - m I >= 0;  -(block_k(W) + m I) >= 0 for k in idx;  H2: [[lambda, e0^T], [e0, W]] >= 0.
    """

    def __init__(self, d: _Data, idx, m_int: float):
        self.d = d
        self.idx = np.asarray(idx)
        self.m = m_int
        n = d.n
        self.n = n
        C = d.C
        self.p = p = C.shape[0]
        self.N = N = n + p
        Ls = len(self.idx)
        self.Ls = Ls
        U = np.empty((Ls, N, n))
        U[:, :n, :] = d.A[self.idx]
        U[:, n:, :] = C
        self.U = U
        self.h2 = d.kind == "h2"
        iu = np.triu_indices(n)
        self.iu = iu
        self.nw = len(iu[0])
        self.nx = self.nw + (1 if self.h2 else 0)
        # T: vec_r(W) = T x_w
        offd = iu[0] != iu[1]
        rows = np.r_[iu[0] * n + iu[1], (iu[1] * n + iu[0])[offd]]
        cols = np.r_[np.arange(self.nw), np.arange(self.nw)[offd]]
        self.T = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n * n, self.nw))
        self.TT = self.T.T.tocsr()
        self.diag_mask = ~offd
        # cone dims and offsets
        self.sdims = [n] + [N] * Ls + ([n + 1] if self.h2 else [])
        self.off_blocks = n * n
        self.off_h2 = n * n + Ls * N * N
        self.K = sum(s * s for s in self.sdims)
        # h
        c0 = d.c0(m_int)
        h = np.zeros(self.K)
        h[:n * n] = (-max(m_int, getattr(d, "w_min", 0.0)) * np.eye(n)).ravel()   # W >= w_min I (N21)
        Kb = np.zeros((Ls, N, N))
        Kb[:, :n, :n] = d.const[self.idx] + c0
        Kb[:, n:, n:] = -np.eye(p)
        hb = -(Kb + m_int * np.eye(N))
        h[self.off_blocks:self.off_h2] = hb.ravel()
        if self.h2:
            H2 = np.zeros((n + 1, n + 1))
            H2[0, 1:] = d.e0
            H2[1:, 0] = d.e0
            h[self.off_h2:] = H2.ravel()
        self.h = h

    # --- vector <-> cones
    def _mat_w(self, x):
        n = self.n
        Wm = np.zeros((n, n))
        Wm[self.iu] = x[:self.nw]
        return Wm + np.triu(Wm, 1).T

    def _split(self, z):
        """Cones of a cvxopt vector as symmetric matrices (lower triangle, column-major)."""
        n, N, Ls = self.n, self.N, self.Ls
        z = np.asarray(z).reshape(-1)
        # column-major lower triangle == row-major upper triangle of the reshaped array
        Z0 = z[:n * n].reshape(n, n)
        Z0 = np.triu(Z0) + np.triu(Z0, 1).T
        Zb = z[self.off_blocks:self.off_h2].reshape(Ls, N, N)
        Zb = np.triu(Zb) + np.transpose(np.triu(Zb, 1), (0, 2, 1))
        Z2 = None
        if self.h2:
            Z2 = z[self.off_h2:].reshape(n + 1, n + 1)
            Z2 = np.triu(Z2) + np.triu(Z2, 1).T
        return Z0, Zb, Z2

    def _G(self, x):
        """Full symmetric cone components of G x (flat)."""
        n, N = self.n, self.N
        W = self._mat_w(x)
        out = np.empty(self.K)
        out[:n * n] = (-W).ravel()
        B = np.zeros((self.Ls, N, N))
        UW = self.U @ W                        # (Ls, N, n) = [A_k W; C W]
        B[:, :, :n] = UW
        B[:, :n, :] += np.transpose(UW, (0, 2, 1))
        out[self.off_blocks:self.off_h2] = B.ravel()
        if self.h2:
            M = np.zeros((n + 1, n + 1))
            M[0, 0] = -x[self.nw]
            M[1:, 1:] = -W
            out[self.off_h2:] = M.ravel()
        return out

    def _GT(self, Z0, Zb, Z2):
        """G^T applied to symmetric cone matrices -> x coordinates."""
        n = self.n
        # sum_k U_k^T Z_k E + E^T Z_k U_k
        Ls, N = self.Ls, self.N
        M = self.U.reshape(Ls * N, n).T @ np.ascontiguousarray(Zb[:, :, :n]).reshape(Ls * N, n)
        M = M + M.T - Z0
        lam = 0.0
        if self.h2:
            M = M - Z2[1:, 1:]
            lam = -Z2[0, 0]
        xw = M[self.iu] + np.where(self.diag_mask, 0.0, M.T[self.iu])
        return xw if not self.h2 else np.r_[xw, lam]

    def G(self, u, v, alpha=1.0, beta=0.0, trans="N"):
        un = np.asarray(u).reshape(-1)
        vn = np.frombuffer(v, dtype=float)
        if trans == "N":
            r = self._G(un)
        else:
            r = self._GT(*self._split(un))
        if beta == 0.0:
            vn[:] = alpha * r
        else:
            vn *= beta
            vn += alpha * r

    def kktsolver(self, Wd):
        n, N, Ls = self.n, self.N, self.Ls

        def np_mat(M, s):
            return np.array(M, dtype=float).reshape(s, s)

        rti = [np_mat(M, s) for M, s in zip(Wd["rti"], self.sdims)]
        Zs = [R @ R.T for R in rti]          # (W^T W)^{-1} (v) = Z v Z
        Z0 = Zs[0]
        Zb = np.stack(Zs[1:1 + Ls])
        RTb = np.stack(rti[1:1 + Ls])
        # Schur complement H = G^T (W^T W)^{-1} G, assembled in vec_r(W) coordinates first
        ZU = Zb @ self.U                                  # (Ls, N, n)
        P1 = np.transpose(self.U, (0, 2, 1)) @ ZU          # U^T Z U
        P2 = Zb[:, :n, :n]                                 # E^T Z E
        P3 = ZU[:, :n, :]                                  # E^T Z U
        nn = n * n
        Gm = P1.reshape(Ls, nn).T @ P2.reshape(Ls, nn)     # [ab, cd] = sum P1_ab P2_cd
        Gm += P3.reshape(Ls, nn).T @ np.transpose(P3, (0, 2, 1)).reshape(Ls, nn)
        Hf = 2.0 * Gm.reshape(n, n, n, n).transpose(0, 2, 1, 3).reshape(nn, nn)
        Hf += np.kron(Z0, Z0)
        if self.h2:
            Z2 = Zs[-1]
            Hf += np.kron(Z2[1:, 1:], Z2[1:, 1:])
        Hw = self.TT @ (self.TT @ Hf.T).T                 # T^T Hf T
        if self.h2:
            Z2 = Zs[-1]
            z = Z2[1:, 0]
            cross = self.TT @ np.outer(z, z).ravel()
            H = np.empty((self.nx, self.nx))
            H[:self.nw, :self.nw] = Hw
            H[:self.nw, -1] = cross
            H[-1, :self.nw] = cross
            H[-1, -1] = Z2[0, 0] ** 2
        else:
            H = Hw
        H = 0.5 * (H + H.T)
        try:
            cf = sla.cho_factor(H, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            H = H + (1e-12 * np.trace(H) / H.shape[0]) * np.eye(H.shape[0])
            cf = sla.cho_factor(H, lower=True, check_finite=False)
        rti2 = rti[-1] if self.h2 else None

        def f(x, y, z):
            xn = np.frombuffer(x, dtype=float)
            zn = np.frombuffer(z, dtype=float)
            B0, Bb, B2 = self._split(zn)
            S0 = Z0 @ B0 @ Z0
            Sb = Zb @ Bb @ Zb
            S2 = (Zs[-1] @ B2 @ Zs[-1]) if self.h2 else None
            rhs = xn + self._GT(S0, Sb, S2)
            ux = sla.cho_solve(cf, rhs, check_finite=False)
            Gu = self._G(ux)
            # z := W uz = W^{-T} (G ux - bz) = rti^T (G ux - bz) rti
            D0 = Gu[:n * n].reshape(n, n) - B0
            out = np.empty_like(zn)
            out[:n * n] = (rti[0].T @ D0 @ rti[0]).ravel()
            Db = Gu[self.off_blocks:self.off_h2].reshape(Ls, N, N) - Bb
            out[self.off_blocks:self.off_h2] = \
                (np.transpose(RTb, (0, 2, 1)) @ Db @ RTb).ravel()
            if self.h2:
                D2 = Gu[self.off_h2:].reshape(n + 1, n + 1) - B2
                out[self.off_h2:] = (rti2.T @ D2 @ rti2).ravel()
            xn[:] = ux
            zn[:] = out

        return f

    def solve(self, verbose=False, options=None, blas_threads=1):
        import cvxopt
        from cvxopt import solvers

        c = np.zeros(self.nx)
        if self.h2:
            c[-1] = 1.0
        # feastol 1e-6: the primal point is certified with numpy anyway; the dual residual only
        # bounds the suboptimality of lambda.
        # refinement 3 (H2): without it the dual residual grows again near the optimum (KKT
        # accuracy, cond(W) ~ 1e4) and conelp stalls at maxiters instead of stopping at ~40.
        opts = dict(show_progress=bool(verbose), maxiters=80, abstol=1e-7, reltol=1e-6,
                    feastol=1e-6, refinement=3 if self.h2 else 1)
        opts.update(options or {})
        dims = {"l": 0, "q": [], "s": self.sdims}
        with _BlasThreads(blas_threads):
            sol = solvers.conelp(cvxopt.matrix(c), self.G, cvxopt.matrix(self.h), dims,
                                 kktsolver=self.kktsolver, options=opts)
        out = dict(status=sol["status"], iters=sol.get("iterations"), W=None, lam=None,
                   weights=None)
        if sol["x"] is not None and sol["status"] != "primal infeasible":
            x = np.asarray(sol["x"]).reshape(-1)
            out["W"] = self._mat_w(x)
            out["lam"] = float(x[-1]) if self.h2 else None
        if sol["status"] == "primal infeasible" and sol["z"] is not None:
            _, Zb, _ = self._split(np.asarray(sol["z"]).reshape(-1))
            out["weights"] = np.trace(Zb, axis1=1, axis2=2)
        return out


def _solve_structured(d, idx, m_int, solver_opts, verbose, prog, blas_threads=1):
    t0 = time.perf_counter()
    sdp = _StructuredSDP(d, idx, m_int)
    t_build = time.perf_counter() - t0
    prog(f"CVXOPT_KKT reduced {d.kind}: {len(idx)} vertices, {sdp.nx} variables, blocks "
         f"{sdp.N}x{sdp.N} (internal margin {m_int:.1e})")
    t1 = time.perf_counter()
    try:
        out = sdp.solve(verbose=verbose, options=solver_opts, blas_threads=blas_threads)
        err = None
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as e:
        out = dict(status="solver_error", W=None, lam=None, weights=None, iters=None)
        err = f"{type(e).__name__}: {e}"
    st = time.perf_counter() - t1
    status = {"optimal": "optimal", "primal infeasible": "infeasible",
              "dual infeasible": "unbounded", "unknown": "optimal_inaccurate"}.get(
        out["status"], out["status"])
    prog(f"CVXOPT_KKT: status {status} ({out.get('iters')} iterations), set-up {t_build:.2f}s, "
         f"solve {st:.2f}s")
    return dict(status=status, W=out["W"], Y=None, lam=out["lam"], weights=out["weights"],
                compile_time=t_build, solve_time=st, wall=st + t_build, error=err)


# ----------------------------------------------------------------------------- driver
def _initial_vertices(d: _Data, n_init: int) -> list[int]:
    """Hardest-looking vertex first, then farthest-point sampling over the vertex data."""
    L = d.L
    if n_init >= L:
        return list(range(L))
    sym = d.A + d.A.transpose(0, 2, 1) + d.const
    score = np.linalg.eigvalsh(sym)[:, -1]
    feats = np.concatenate([d.A.reshape(L, -1), d.const.reshape(L, -1)], axis=1)
    feats = (feats - feats.mean(0)) / (feats.std(0) + 1e-12)
    chosen = [int(np.argmax(score))]
    dist = np.linalg.norm(feats - feats[chosen[0]], axis=1)
    while len(chosen) < n_init:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(feats - feats[k], axis=1))
    return chosen


def _run_solver(d, idx, solver, formulation, m_int, solver_opts, verbose, prog):
    if solver == "CVXOPT_KKT":
        if formulation != "reduced":
            raise ValueError("solver 'CVXOPT_KKT' solves the reduced formulation only")
        return _solve_structured(d, idx, m_int, solver_opts, verbose, prog)
    return _solve_cvxpy(d, idx, formulation, solver, m_int, solver_opts, verbose, prog)


def _complete(d, out, formulation, idx):
    """W, Y (L, m, n) for all vertices from a solver output (Y* for vertices not solved)."""
    W = out["W"]
    Ys = structured_Y(d.g, d.Rt)
    Y = np.broadcast_to(Ys, (d.L,) + Ys.shape).copy()
    if formulation == "full" and out.get("Y") is not None:
        Y[np.asarray(idx)] = out["Y"]
    return W, Y


def _diagnose_infeasible(d, idx, out, solver, formulation, margin, solver_opts, prog):
    """Name the vertex responsible for an infeasible status."""
    idx = list(idx)
    weights = out.get("weights")
    order = None
    if weights is not None and np.all(np.isfinite(weights)) and np.sum(np.abs(weights)) > 0:
        wts = np.abs(weights) / np.sum(np.abs(weights))
        order = list(np.argsort(-wts))
        k = idx[order[0]]
        share = f"; it carries {100 * wts[order[0]]:.0f}% of the infeasibility certificate"
    else:
        k, share = None, ""
    # Confirm with single-vertex problems (cheap: one block each).
    # The reduced problem is equivalent to the full one, so CVXOPT_KKT decides for either.
    cand = [idx[j] for j in order[:3]] if order is not None else idx[:20]
    alone = None
    for kk in cand:
        o = _run_solver(d, [kk], "CVXOPT_KKT", "reduced", margin, None, False, prog)
        if o["status"] in ("infeasible", "infeasible_inaccurate", "solver_error") or o["W"] is None:
            alone = kk
            break
    if alone is not None:
        k = alone
        why = f"its {d.block_name} block cannot be made < 0 even on its own"
    elif k is not None:
        top = [idx[j] for j in order[:5]]
        why = f"jointly infeasible with vertices {top} (common W)"
    else:
        why = "the vertex set is jointly infeasible (no single vertex is infeasible alone)"
    return k, why + share


def _synthesize(kind, d: _Data, *, blas_threads=1, **kw):
    with _BlasThreads(blas_threads):
        return _synthesize_impl(kind, d, **kw)


def _synthesize_impl(kind, d: _Data, *, solver, formulation, margin, certify_margin, vertex_subset,
                cutting_planes, verbose, progress, solver_opts, fallback, n_init, add_per_round,
                max_rounds, escalate=True):
    prog = _Progress(progress)
    t_start = time.perf_counter()
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if formulation not in ("reduced", "full"):
        raise ValueError(f"formulation must be 'reduced' or 'full', got {formulation!r}")
    if solver == "auto":
        solver = "CVXOPT_KKT" if formulation == "reduced" else "SCS"
    if not 0 < margin < d.max_margin():
        raise ValueError(f"margin must be in (0, {d.max_margin():.3g}): the -Rt^-1 and -I blocks "
                         f"of {d.block_name} cannot have a larger margin")
    cmargin = 0.5 * margin if certify_margin is None else float(certify_margin)
    L = d.L
    if vertex_subset is not None:
        work = sorted({int(k) for k in vertex_subset})
        if not work or min(work) < 0 or max(work) >= L:
            raise ValueError("vertex_subset must hold vertex indices in [0, L)")
    elif cutting_planes:
        work = sorted(_initial_vertices(d, n_init))
    else:
        work = list(range(L))
    rho_s = f" rho={d.rho:g}" if d.rho is not None else ""
    prog(f"{kind}{rho_s}: L={L}, n={d.n}, m={d.m}, formulation={formulation}, solver={solver}, "
         f"cutting_planes={cutting_planes}, margin={margin:g} (certified at {cmargin:g})")
    attempts, notes = [], []
    comp_total = solve_total = 0.0
    rounds = 0
    while True:
        rounds += 1
        # --- solve on the working set, with the escalation ladder
        ladder = [(solver, formulation, margin, solver_opts)]
        if not escalate:
            pass
        elif solver == "SCS":
            tight = dict(solver_opts or {"canon_backend": "SCIPY"})
            tight.update(eps_abs=1e-7, eps_rel=1e-7, max_iters=100000)
            ladder.append(("SCS", formulation, 4 * margin, tight))
        else:
            ladder.append((solver, formulation, min(4 * margin, 0.5 * (margin + d.max_margin())),
                           solver_opts))
        if escalate and fallback and solver != "CVXOPT_KKT":
            ladder.append(("CVXOPT_KKT", "reduced", margin, None))
        accepted = None
        last_err = None
        for i_att, (s, f, m_int, so) in enumerate(ladder):
            if m_int >= d.max_margin():
                continue
            out = _run_solver(d, work, s, f, m_int, so, verbose, prog)
            comp_total += out["compile_time"]
            solve_total += out["solve_time"]
            rec = dict(round=rounds, solver=s, formulation=f, internal_margin=m_int,
                       vertices=len(work), status=out["status"], compile_s=out["compile_time"],
                       solve_s=out["solve_time"], error=out.get("error"))
            attempts.append(rec)
            if out["status"] in ("infeasible", "infeasible_inaccurate"):
                if s == "SCS" and i_att + 1 < len(ladder):
                    # a first-order verdict: confirm with the next attempt of the ladder
                    last_err = f"SCS: status {out['status']}"
                    notes.append(f"round {rounds}: SCS reported {out['status']}; confirming")
                    prog(last_err + "; confirming with the next attempt")
                    continue
                k, why = _diagnose_infeasible(d, work, out, s, f, margin, so, prog)
                msg = (f"{d.block_name} LMIs infeasible{rho_s} (solver {s}: {out['status']} on "
                       f"{len(work)} of {L} vertices)")
                if k is not None:
                    msg = f"vertex {k}: " + msg + f"; {why}"
                else:
                    msg += f"; {why}"
                raise InfeasibleDesign(msg, vertex=k, block=d.block_name, rho=d.rho, kind=kind,
                                       attempts=attempts)
            if out["W"] is None:
                rec["certificate"] = None
                last_err = f"{s}: status {out['status']} without a point ({out.get('error')})"
                notes.append(last_err)
                continue
            W, Y = _complete(d, out, f, work)
            cert = _certify(d, W, Y)
            wmax = float(np.max(cert.max_eig[work]))
            rec["cert_max_eig_working"] = wmax
            rec["cert_max_eig_all"] = cert.max_block_eig
            rec["cert_min_eig_W"] = cert.min_eig_W
            ok_work = wmax < -cmargin and cert.min_eig_W > cmargin
            lam_ok = True
            if kind == "h2" and out["lam"] is not None and cert.lambda_ is not None:
                lam_ok = out["lam"] >= cert.lambda_ * (1 - _LAM_RTOL) - 1e-12
            if ok_work and lam_ok:
                accepted = (s, f, m_int, out, W, Y, cert)
                if (s, f) != (solver, formulation) or m_int != margin:
                    notes.append(f"round {rounds}: accepted {s}/{f} with internal margin "
                                 f"{m_int:.1e} after {len(attempts) - 1} failed attempt(s)")
                break
            last_err = (f"{s} ({out['status']}) point not certified on its own vertices: max "
                        f"block eigenvalue {wmax:+.2e} (need < {-cmargin:.1e}), min eig W "
                        f"{cert.min_eig_W:.2e}" + ("" if lam_ok else ", lambda < e0^T W^-1 e0"))
            notes.append(f"round {rounds}: {last_err}")
            prog(last_err + "; escalating")
        if accepted is None:
            raise InfeasibleDesign(
                f"no certified point{rho_s} after {len(ladder)} attempts: {last_err}",
                block=d.block_name, rho=d.rho, kind=kind, attempts=attempts)
        s, f, m_int, out, W, Y, cert = accepted
        bad = np.flatnonzero(~(cert.max_eig < -cmargin))
        prog(f"round {rounds}: {len(work)} vertices imposed, certified max block eigenvalue over "
             f"all {L}: {cert.max_block_eig:+.3e} (vertex {cert.worst_vertex}), {len(bad)} fail")
        if len(bad) == 0:
            break
        if not cutting_planes:
            _raise_if_uncertified(d, cert, cmargin, extra=" (vertices not imposed: "
                                  "use cutting_planes=True or all vertices)", attempts=attempts)
        if rounds >= max_rounds:
            _raise_if_uncertified(d, cert, cmargin, extra=f" after {rounds} cutting-plane rounds",
                                  attempts=attempts)
        new = [int(k) for k in bad[np.argsort(-cert.max_eig[bad])] if k not in set(work)]
        if not new:  # violated vertices are already imposed: solver accuracy, ladder exhausted
            _raise_if_uncertified(d, cert, cmargin, attempts=attempts)
        work = sorted(set(work) | set(new[:add_per_round]))
    K = _gains(W, Y)
    res = LMIResult(W=W, Y=Y, K=K, rho=d.rho, kind=kind, solver=s, formulation=f,
                    status=out["status"], solve_time_s=solve_total, compile_time_s=comp_total,
                    certificate=cert, lambda_=out["lam"], e0=d.e0, margin=margin,
                    certify_margin=cmargin, vertices_used=list(work), rounds=rounds,
                    attempts=attempts, notes=notes, wall_time_s=time.perf_counter() - t_start)
    prog(f"done{rho_s}: {s}/{f}, {len(work)}/{L} vertices imposed in {rounds} round(s); "
         f"certified margin {cert.margin:.3e}" +
         (f", V(e0) <= {cert.lambda_:.6g}" if cert.lambda_ is not None else "") +
         f"; wall {res.wall_time_s:.2f}s")
    return res


def synthesize_hinf(A, D, Am, g, Qt, R, dF, deps, rho, solver: str = "auto",
                    formulation: str = "reduced", margin: float = 1e-3,
                    vertex_subset: Sequence[int] | None = None, cutting_planes: bool = False,
                    verbose: bool = False, progress: Callable[[str], None] | None | bool = None,
                    *, certify_margin: float | None = None, solver_opts: dict | None = None,
                    fallback: bool = True, escalate: bool = True, find_min_rho: bool = False,
                    rho_hi: float = 1e3, n_init: int = 4, add_per_round: int = 4,
                    max_rounds: int = 100, blas_threads: int | None = 1, lemma_rows=None,
                    w_min: float = 0.0) -> LMIResult:
    """Robust H-inf PDC design, Theorem 3 / (76): find W > 0 (and Y_k) with all L blocks < 0.

    ``lemma_rows``: None for (76) as printed (the 2I of Lemma 1 with P = I/2); an (n, k) matrix E
    whose range contains the rows where Delta f~, Delta g~ act replaces 2I by 2 E E^T (N18).

    ``A`` (L, n, n), ``D`` (L, n, nv), ``Am`` (L, n, nx) (either may be None), ``g`` (n, m),
    ``Qt`` (n, n) PSD, ``R`` (m, m), ``dF`` (r, n) (scalar or vector: times I / diagonal),
    ``deps`` scalar.  ``formulation="full"``: W and one Y_k per vertex, the (76) blocks as written
    (``cp.bmat``); ``"reduced"``: W only, Y_k = -Rt^{-1} g^T (exact, see the module docstring).
    ``solver``: "auto" (CVXOPT_KKT for reduced, SCS for full), "SCS", "CLARABEL", "CVXOPT" (via
    cvxpy) or "CVXOPT_KKT" (structured interior point, reduced only).

    Blocks are imposed as ``<= -margin I`` and ``W >= margin I``; the returned design is certified
    with numpy at ``certify_margin`` (default ``margin / 2``) at all L vertices, otherwise
    :class:`InfeasibleDesign` names the vertex and block.  ``escalate``/``fallback``: re-solve an
    uncertified point (larger internal margin, tighter SCS tolerances) / fall back to CVXOPT_KKT.
    ``vertex_subset``: the vertices imposed (the initial working set with ``cutting_planes``); all
    L are always certified.  ``cutting_planes``: ``n_init`` vertices first, then up to
    ``add_per_round`` most violated per round.  ``find_min_rho``: when infeasible, bisect for the
    smallest feasible rho in ``[rho, rho_hi]`` and report it in the exception
    (``exc.min_feasible_rho``).  ``progress``: callback ``progress(msg)`` for the set-up/compile and
    solve stages; default prints to stderr with elapsed time; ``False`` mutes.  ``solver_opts``:
    passed to the solver (``{}`` = plain solver defaults).  ``blas_threads``: OpenBLAS threads during
    the synthesis (None: leave alone).
    """
    d = _prepare("hinf", A, D, Am, g, Qt, R, dF, deps, rho, lemma_rows=lemma_rows)
    d.w_min = float(w_min)
    kw = dict(solver=solver, formulation=formulation, margin=margin, certify_margin=certify_margin,
              vertex_subset=vertex_subset, cutting_planes=cutting_planes, verbose=verbose,
              progress=progress, solver_opts=solver_opts, fallback=fallback, n_init=n_init,
              add_per_round=add_per_round, max_rounds=max_rounds, escalate=escalate,
              blas_threads=blas_threads)
    try:
        res = _synthesize("hinf", d, **kw)
        res.lemma_rows = None if lemma_rows is None else np.asarray(lemma_rows, dtype=float)
        return res
    except InfeasibleDesign as exc:
        if not find_min_rho or not rho < rho_hi:
            raise
        try:
            srch = min_feasible_rho(A, D, Am, g, Qt, R, dF, deps, lo=float(rho), hi=rho_hi,
                                    tol=1e-2, lo_known_infeasible=True, lemma_rows=lemma_rows,
                                    w_min=w_min, **kw)
            extra = (f"; smallest feasible rho ~ {srch.rho:.4g} (bisection, infeasible at "
                     f"{srch.rho_infeasible:.4g})")
            exc.min_feasible_rho = srch.rho
        except InfeasibleDesign as exc2:
            extra = f"; no feasible rho <= {rho_hi:g} either ({exc2})"
        exc.args = (str(exc) + extra,)
        raise exc


def synthesize_h2(A, g, Qt, R, dF, deps, e0, solver: str = "auto",
                  formulation: str = "reduced", margin: float = 1e-3,
                  vertex_subset: Sequence[int] | None = None, cutting_planes: bool = False,
                  verbose: bool = False, progress: Callable[[str], None] | None | bool = None,
                  *, certify_margin: float | None = None, solver_opts: dict | None = None,
                  fallback: bool = True, escalate: bool = True, n_init: int = 4,
                  add_per_round: int = 12, max_rounds: int = 100,
                  blas_threads: int | None = 1, lemma_rows=None, w_min: float = 0.0) -> LMIResult:
    """H2 PDC design, Remark 5: minimise lambda s.t. (78) and ``[[lambda, e0^T], [e0, W]] >= 0``.

    The printed (80) ``[[lambda I, e0^T], [e0, -W]] < 0`` is misprinted (it forces lambda <
    -e0^T W^{-1} e0 < 0, so minimising lambda is unbounded and bounds nothing); the Schur form of
    ``lambda >= e0^T W^{-1} e0`` with ``W > 0`` is the one above.  ``result.lambda_`` is the
    solver's lambda, ``result.certificate.lambda_ = e0^T W^{-1} e0`` (numpy) the certified bound
    on the H2 cost (54).  Other arguments as in :func:`synthesize_hinf`.
    """
    d = _prepare("h2", A, None, None, g, Qt, R, dF, deps, None, e0, lemma_rows=lemma_rows)
    d.w_min = float(w_min)
    if d.e0 is None:
        raise ValueError("e0 is required")
    res = _synthesize("h2", d, solver=solver, formulation=formulation, margin=margin,
                       certify_margin=certify_margin, vertex_subset=vertex_subset,
                       cutting_planes=cutting_planes, verbose=verbose, progress=progress,
                       solver_opts=solver_opts, fallback=fallback, n_init=n_init,
                       add_per_round=add_per_round, max_rounds=max_rounds, escalate=escalate,
                       blas_threads=blas_threads)
    res.lemma_rows = None if lemma_rows is None else np.asarray(lemma_rows, dtype=float)
    return res


def min_feasible_rho(A, D, Am, g, Qt, R, dF, deps, lo: float = 1.0, hi: float = 100.0,
                     tol: float = 1e-2, *, lo_known_infeasible: bool = False,
                     progress: Callable[[str], None] | None | bool = None, **kw) -> RhoSearch:
    """Bisection on rho for (76).  Feasibility is monotone in rho (S_k/rho^2 decreases).

    Returns :class:`RhoSearch` with ``rho`` certified feasible and, unless ``lo`` itself is
    feasible (then ``rho == lo`` and ``rho_infeasible is None``), ``rho_infeasible`` with
    ``rho - rho_infeasible <= tol * rho`` found infeasible (solver infeasible status, or certificate
    failure at every attempt).  Raises :class:`InfeasibleDesign` (naming the vertex/block at ``hi``)
    if ``hi`` is infeasible.  ``kw``: passed to :func:`synthesize_hinf`.
    """
    if not 0 < lo < hi:
        raise ValueError("need 0 < lo < hi")
    prog = _Progress(progress)
    kw = dict(kw)
    kw.pop("find_min_rho", None)
    inner_prog = kw.pop("inner_progress", False)
    history = []

    def feasible(rho):
        try:
            r = synthesize_hinf(A, D, Am, g, Qt, R, dF, deps, rho, progress=inner_prog, **kw)
            history.append((rho, True))
            prog(f"bisection: rho={rho:.6g} feasible (certified margin {r.certificate.margin:.2e})")
            return r
        except InfeasibleDesign as e:
            history.append((rho, False))
            prog(f"bisection: rho={rho:.6g} infeasible ({e})")
            if rho == hi:
                raise InfeasibleDesign(f"infeasible at rho_hi={hi:g}: {e}", vertex=e.vertex,
                                       block=e.block, max_eig=e.max_eig, rho=hi, kind="hinf",
                                       attempts=e.attempts) from e
            return None

    best = feasible(hi)
    if not lo_known_infeasible:
        r_lo = feasible(lo)
        if r_lo is not None:
            return RhoSearch(lo, r_lo, None, history)
    a, b = lo, hi
    while b - a > tol * b:
        mid = 0.5 * (a + b)
        r = feasible(mid)
        if r is None:
            a = mid
        else:
            b, best = mid, r
    return RhoSearch(b, best, a, history)


# ----------------------------------------------------------------------------- synthetic data
def example_vertex_set(n: int = 8, m: int = 2, L: int = 6, nv: int | None = None,
                       nx: int | None = None, seed: int = 0, *, R: float = 1e-2,
                       q: tuple[float, float] = (1e-2, 1e-3),
                       dF: tuple[float, float, float] = (0.05, 0.1, 0.5), deps: float = 0.1,
                       d_ref: float = 25.0, d_err: float = 1.0, am: float = 0.5,
                       spread: float = 0.5, unstable_vertex: int | None = None) -> dict:
    """Synthetic, physically shaped vertex set of (70) for tests and benchmarks.

    e = [x_r (n - 2m reference-model states), e_p (m position errors), e_v (m velocity errors)];
    ``A_k = [[-10 I, 0, 0], [0, 0, I], [N_r,k, N_p,k, -0.5 I + N_v,k]]`` with bounded random
    vertex-dependent couplings of size ``spread``; ``g = [0; 0; I]`` (constant); the first
    ``n - 2m`` disturbance channels are the reference input r (``d_ref I`` into x_r, ``-0.2 d_ref``
    into e_p), the rest act on e_v; ``Am_k`` couples other agents' states into e_v.
    ``Qt = diag(0, q_p I, q_v I)`` (singular), ``dF = diag(dF_r, dF_p, dF_v)``.
    ``unstable_vertex``: make x_r[0] unstable (+1, uncontrollable) at that vertex -> infeasible.
    Returns a dict with A, D, Am, g, Qt, R, dF, deps.
    """
    nv = n if nv is None else nv
    nx = n if nx is None else nx
    nr = n - 2 * m
    if nr < 0:
        raise ValueError("need n >= 2 m")
    rng = np.random.default_rng(seed)
    r_, p_, v_ = slice(0, nr), slice(nr, nr + m), slice(nr + m, n)

    def unif(*shape):
        return rng.uniform(-1.0, 1.0, shape) * math.sqrt(3.0)   # unit variance, bounded

    A = np.zeros((L, n, n))
    D = np.zeros((L, n, nv))
    Am = np.zeros((L, n, nx))
    for k in range(L):
        A[k, r_, r_] = -10.0 * np.eye(nr)
        A[k, p_, v_] = np.eye(m)
        A[k, v_, p_] = spread * unif(m, m) / math.sqrt(m)
        A[k, v_, v_] = -0.5 * np.eye(m) + spread * unif(m, m) / math.sqrt(m)
        if nr:
            A[k, v_, r_] = spread * unif(m, nr) / math.sqrt(nr)
        nref = min(nr, nv)
        D[k, r_, :nref] = d_ref * np.eye(nr, nref)
        jj = min(nref, m)
        if jj:
            D[k, p_, :jj] = -0.2 * d_ref * (1 + 0.2 * unif()) * np.eye(m, jj)
        rest = nv - nref
        if rest > 0:
            D[k, v_, nref:] = d_err * (np.eye(m, rest) + 0.2 * unif(m, rest))
        Am[k, v_, :] = am * unif(m, nx) / math.sqrt(nx)
    if unstable_vertex is not None:
        if nr == 0:
            raise ValueError("unstable_vertex needs reference states (n > 2m)")
        A[unstable_vertex, 0, 0] = 1.0
    g = np.zeros((n, m))
    g[v_] = np.eye(m)
    Qt = np.zeros((n, n))
    Qt[p_, p_] = q[0] * np.eye(m)
    Qt[v_, v_] = q[1] * np.eye(m)
    dFm = np.diag(np.r_[dF[0] * np.ones(nr), dF[1] * np.ones(m), dF[2] * np.ones(m)])
    return dict(A=A, D=D, Am=Am, g=g, Qt=Qt, R=R * np.eye(m), dF=dFm, deps=deps)
