r"""The (76)/(78) blocks of Theorem 3 / Remark 5 with numpy: data preparation, the blocks, the
certificate.

:func:`_prepare` turns the model (70) data into :class:`_Data` (``Rt = R + deps^2 I``, the factors
``C_q`` of ``Qt`` and ``C`` of ``Qt + dF^T dF``, the constant ``2I + S_k`` of each vertex);
:func:`hinf_lmi_blocks` / :func:`h2_lmi_blocks` evaluate the full (76) / (78) blocks, and
:func:`check_certificate` re-evaluates a design with ``eigvalsh`` -- a solver status is never
trusted.  ``structured_Y`` and ``_Data.c0`` are the closed-form ``Y*`` and the constant of the
margin-exact reduced LMI derived in the :mod:`.lmi` docstring ((77), PDC law (69)).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .lmi_regions import region_max_eig
from .lmi_results import Certificate, InfeasibleDesign, LMIResult

_LAM_RTOL = 1e-5   # accepted relative shortfall of the solver's lambda below e0^T W^-1 e0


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
    """The optimal Y* = -Rt^{-1} g^T (the same at every vertex; see the :mod:`.lmi` docstring)."""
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


# ----------------------------------------------------------------------------- prepared data
@dataclasses.dataclass
class _Data:
    """The model (70) data of one synthesis, validated and factored by :func:`_prepare`."""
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
    w_min: float = 0.0   # W >= w_min I (gain bound, N21)
    w_max: float | None = None   # W <= w_max I (a floor on the gains, N51)
    w_blocks: np.ndarray | None = None   # (n,) labels: W[i, j] = 0 unless w_blocks[i] == w_blocks[j] (N52)
    region: object = None   # lmi_regions.PoleRegion (N49) or None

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
        """Constant c0(m) of the margin-exact reduced LMI (:mod:`.lmi` docstring)."""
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
    reg = region_max_eig(getattr(d, "region", None), W, Y, d.A, d.g)
    maxW = float(np.linalg.eigvalsh(0.5 * (W + W.T))[-1])
    return Certificate(d.block_name, max_eig, minW, lam, reg, maxW)


def _gains(W: np.ndarray, Y: np.ndarray) -> np.ndarray:
    # K_k = Y_k W^{-1}  (W symmetric)
    return np.linalg.solve(W, Y.transpose(0, 2, 1)).transpose(0, 2, 1)


def check_certificate(result: LMIResult, A, D, Am, g, Qt, R, dF, deps, rho=None,
                      required_margin: float | None = None, e0=None) -> Certificate:
    """Re-evaluate a design with numpy ``eigvalsh``; raise :class:`InfeasibleDesign` unless every
    vertex block has max eigenvalue < -required_margin and W has min eigenvalue > required_margin
    (and, for H2, the solver's lambda >= e0^T W^{-1} e0); the result's pole region (N49) is
    re-checked with the blocks.  ``D``, ``Am``, ``rho`` are ignored for
    H2 results.  Default ``required_margin``: ``result.certify_margin``.  Returns the certificate.
    """
    kind = result.kind
    rho = result.rho if rho is None else rho
    e0 = result.e0 if e0 is None else e0
    req = result.certify_margin if required_margin is None else float(required_margin)
    d = _prepare(kind, A, D if kind == "hinf" else None, Am if kind == "hinf" else None, g, Qt,
                 R, dF, deps, rho, e0, lemma_rows=getattr(result, "lemma_rows", None))
    d.region = getattr(result, "pole_region", None)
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
    viol = cert.violation
    if not viol[k] < -req:
        nbad = int(np.sum(~(viol < -req)))
        in_region = cert.region_max_eig is not None and cert.region_max_eig[k] >= cert.max_eig[k]
        block = "pole region" if in_region else d.block_name
        what = f"the pole-region block ({d.region.describe()})" if in_region else f"the {d.block_name} block"
        raise InfeasibleDesign(
            f"vertex {k}: max eigenvalue of {what} is {viol[k]:+.2e} "
            f"(must be < {-req:.1e}){rho_s}; {nbad} of {d.L} vertices fail{extra}",
            vertex=k, block=block, max_eig=float(viol[k]), rho=d.rho, kind=d.kind,
            attempts=attempts)
    w_max = getattr(d, "w_max", None)
    if w_max is not None and cert.max_eig_W is not None and not cert.max_eig_W < w_max:
        raise InfeasibleDesign(
            f"W <= w_max I fails: max eigenvalue of W {cert.max_eig_W:.6e} (must be < {w_max:g}){extra}",
            block="W_max", max_eig=cert.max_eig_W - w_max, rho=d.rho, kind=d.kind, attempts=attempts)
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
