r"""The structured interior-point route of the LMI synthesis (solver "CVXOPT_KKT"): the reduced
(76)/(78) LMIs (Theorem 3, Remark 5; W only, ``Y_k = Y*``, see the :mod:`.lmi` docstring) solved
by CVXOPT's primal-dual method (``cvxopt.solvers.conelp``) with a matrix-free G and a
structure-exploiting KKT solver.

Each block is ``-(G_k(W) + K_k)`` with ``G_k(W) = U_k W E^T + E W U_k^T``, ``U_k = [A_k; C]``,
``E = [I; 0]``.  For cone scalings ``Z_k`` the Schur-complement matrix of the KKT system is
``2 T^T sum_k (P1_k (x) P2_k + P3_k (x) P3_k^T) T`` with ``P1 = U^T Z U``, ``P2 = E^T Z E``,
``P3 = E^T Z U`` (n x n each; T maps the upper triangle of W to vec W); the vertex sum is one
GEMM.  The iterates are those of stock CVXOPT on the same problem, the points are interior, and an
infeasible problem returns a Farkas certificate whose weights name the vertex.  BLAS is run
single-threaded inside (:class:`_BlasThreads`).

cvxopt is imported inside :meth:`_StructuredSDP.solve`: importing this module loads no solver.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from .lmi_blocks import _Data, structured_Y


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


@dataclasses.dataclass
class _Family:
    """One family of cones, a block per imposed vertex: ``-(G(W) + const + m I) >= 0`` with
    ``G(W) = sum_j (U_j W V_j^T + V_j W U_j^T)``; U_j, V_j are (Ls, N, n) (or (N, n), shared)."""
    name: str
    N: int
    pairs: list
    const: np.ndarray            # (count, N, N): one block per imposed vertex, or one block

    @property
    def count(self) -> int:
        return self.const.shape[0]


def _kron_like(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """M[(a,b),(c,d)] = sum_k P_k[b,c] Q_k[d,a]: tr(W P W' Q) = vec_r(W)^T M vec_r(W'), summed over k."""
    Ls, n, _ = P.shape
    nn = n * n
    Gm = P.reshape(Ls, nn).T @ Q.reshape(Ls, nn)        # [(b,c),(d,a)]
    return Gm.reshape(n, n, n, n).transpose(3, 0, 1, 2).reshape(nn, nn)


def _main_family(d: _Data, idx, m_int: float) -> _Family:
    """The reduced (76)/(78) blocks: U = [A_k; C], V = [I; 0], const = diag(2I + S_k + c0, -I)."""
    n, C = d.n, d.C
    p = C.shape[0]
    N, Ls = n + p, len(idx)
    U = np.empty((Ls, N, n))
    U[:, :n, :] = d.A[idx]
    U[:, n:, :] = C
    E = np.zeros((N, n))
    E[:n] = np.eye(n)
    Kb = np.zeros((Ls, N, N))
    Kb[:, :n, :n] = d.const[idx] + d.c0(m_int)
    Kb[:, n:, n:] = -np.eye(p)
    return _Family("main", N, [(U, E)], Kb)


def _region_families(d: _Data, idx) -> list:
    """The pole-region blocks (lmi_regions) with Y_k = Y*: decay U = A_k + alpha I, V = I; disk
    (U1, V1) = ([-r/2 I; A_k + c I], [I; 0]), (U2, V2) = ([0; -r/2 I], [0; I])."""
    reg = getattr(d, "region", None)
    if reg is None:
        return []
    n, Ls = d.n, len(idx)
    gY = d.g @ structured_Y(d.g, d.Rt)
    out = []
    if reg.decay_block:
        out.append(_Family("decay", n, [(d.A[idx] + reg.min_decay * np.eye(n), np.eye(n))],
                           np.broadcast_to(gY + gY.T, (Ls, n, n)).copy()))
    if reg.has_disk:
        r, c = reg.disk_radius, reg.disk_center
        U1 = np.zeros((Ls, 2 * n, n))
        U1[:, :n] = -0.5 * r * np.eye(n)
        U1[:, n:] = d.A[idx] + c * np.eye(n)
        U2 = np.zeros((2 * n, n))
        U2[n:] = -0.5 * r * np.eye(n)
        V1, V2 = np.zeros((2 * n, n)), np.zeros((2 * n, n))
        V1[:n], V2[n:] = np.eye(n), np.eye(n)
        K = np.zeros((2 * n, 2 * n))
        K[n:, :n], K[:n, n:] = gY, gY.T
        out.append(_Family("disk", 2 * n, [(U1, V1), (U2, V2)], np.broadcast_to(K, (Ls, 2 * n, 2 * n)).copy()))
    return out


def _upper_bound_family(d: _Data) -> list:
    """W <= w_max I (N51): one block -(W - w_max I + m I) >= 0, i.e. U = I/2, V = I, const = -w_max I."""
    w_max = getattr(d, "w_max", None)
    if w_max is None:
        return []
    n = d.n
    return [_Family("W_max", n, [(0.5 * np.eye(n), np.eye(n))], (-w_max * np.eye(n))[None])]


class _StructuredSDP:
    """Reduced (76)/(78) (and the pole-region LMIs, N49) as a cvxopt ``conelp`` with matrix-free G
    and a structured KKT solver.

    Variables x = [upper-triangle entries of W (row-major), lambda (H2 only)].  Cones (all 's'):
    W - max(m, w_min) I >= 0;  for every family (main (76)/(78), decay, disk) and k in idx:
    -(G_f,k(W) + const_f,k + m I) >= 0;  W <= w_max I (one block);  H2: [[lambda, e0^T], [e0, W]] >= 0.
    """

    def __init__(self, d: _Data, idx, m_int: float):
        self.d = d
        self.idx = np.asarray(idx)
        self.m = m_int
        n = d.n
        self.n = n
        self.Ls = len(self.idx)
        self.families = ([_main_family(d, self.idx, m_int)] + _region_families(d, self.idx)
                         + _upper_bound_family(d))
        self.N = self.families[0].N
        self.h2 = d.kind == "h2"
        iu = np.triu_indices(n)
        blocks = getattr(d, "w_blocks", None)
        if blocks is not None:            # block-diagonal W: only the entries inside a block are variables
            same = blocks[iu[0]] == blocks[iu[1]]
            iu = (iu[0][same], iu[1][same])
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
        self.sdims = [n] + [f.N for f in self.families for _ in range(f.count)] + ([n + 1] if self.h2 else [])
        offs, o = [], n * n
        for f in self.families:
            offs.append(o)
            o += f.count * f.N * f.N
        self.off_fam = offs
        self.off_h2 = o
        self.K = sum(s * s for s in self.sdims)
        h = np.zeros(self.K)
        h[:n * n] = (-max(m_int, getattr(d, "w_min", 0.0)) * np.eye(n)).ravel()   # W >= w_min I (N21)
        for f, o in zip(self.families, offs):
            h[o:o + f.count * f.N * f.N] = (-(f.const + m_int * np.eye(f.N))).ravel()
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

    @staticmethod
    def _sym(flat, shape):
        """Symmetric matrices from cvxopt's lower triangle, column-major (== row-major upper)."""
        Z = flat.reshape(shape)
        return np.triu(Z) + np.swapaxes(np.triu(Z, 1), -1, -2)

    def _split(self, z):
        """Cones of a cvxopt vector as symmetric matrices: (Z0, [Z_f (Ls, N, N)], Z2)."""
        n = self.n
        z = np.asarray(z).reshape(-1)
        Z0 = self._sym(z[:n * n], (n, n))
        Zf = [self._sym(z[o:o + f.count * f.N * f.N], (f.count, f.N, f.N)) for f, o in zip(self.families, self.off_fam)]
        Z2 = self._sym(z[self.off_h2:], (n + 1, n + 1)) if self.h2 else None
        return Z0, Zf, Z2

    def _G(self, x):
        """Full symmetric cone components of G x (flat)."""
        n = self.n
        W = self._mat_w(x)
        out = np.empty(self.K)
        out[:n * n] = (-W).ravel()
        for f, o in zip(self.families, self.off_fam):
            B = np.zeros((f.count, f.N, f.N))
            for U, V in f.pairs:
                UWV = (U @ W) @ np.swapaxes(V, -1, -2)
                B += UWV + np.swapaxes(UWV, -1, -2)
            out[o:o + f.count * f.N * f.N] = B.ravel()
        if self.h2:
            M = np.zeros((n + 1, n + 1))
            M[0, 0] = -x[self.nw]
            M[1:, 1:] = -W
            out[self.off_h2:] = M.ravel()
        return out

    def _GT(self, Z0, Zf, Z2):
        """G^T applied to symmetric cone matrices -> x coordinates."""
        n = self.n
        M = np.zeros((n, n))
        for f, Z in zip(self.families, Zf):      # sum_k U_k^T Z_k V_k (+ its transpose below)
            c = f.count
            for U, V in f.pairs:
                U3 = np.broadcast_to(U, (c, f.N, n))
                M += U3.reshape(c * f.N, n).T @ np.ascontiguousarray(Z @ V).reshape(c * f.N, n)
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

    def _hessian(self, Z0, Zf, Z2) -> np.ndarray:
        """H = G^T (W^T W)^{-1} G in x coordinates for the cone scalings Z (the Schur complement of
        the KKT system): per family 2 sum_{i,j} [U_i^T Z U_j (x) V_j^T Z V_i + U_i^T Z V_j (x) U_j^T Z V_i]
        (:func:`_kron_like` order), summed over the vertices with one GEMM each."""
        n = self.n
        Hf = np.kron(Z0, Z0)
        for f, Z in zip(self.families, Zf):
            ZU = [Z @ U for U, _ in f.pairs]
            ZV = [Z @ V for _, V in f.pairs]
            Ut = [np.swapaxes(np.broadcast_to(U, (f.count, f.N, n)), 1, 2) for U, _ in f.pairs]
            Vt = [np.swapaxes(np.broadcast_to(V, (f.count, f.N, n)), 1, 2) for _, V in f.pairs]
            Ps, Qs = [], []
            for i in range(len(f.pairs)):
                for j in range(len(f.pairs)):
                    Ps += [Ut[i] @ ZU[j], Ut[i] @ ZV[j]]
                    Qs += [Vt[j] @ ZV[i], Ut[j] @ ZV[i]]
            Hf += 2.0 * _kron_like(np.concatenate(Ps), np.concatenate(Qs))
        if self.h2:
            Hf += np.kron(Z2[1:, 1:], Z2[1:, 1:])
        Hw = self.TT @ (self.TT @ Hf.T).T                 # T^T Hf T
        if not self.h2:
            return Hw
        z = Z2[1:, 0]
        cross = self.TT @ np.outer(z, z).ravel()
        H = np.empty((self.nx, self.nx))
        H[:self.nw, :self.nw] = Hw
        H[:self.nw, -1] = cross
        H[-1, :self.nw] = cross
        H[-1, -1] = Z2[0, 0] ** 2
        return H

    def kktsolver(self, Wd):
        n = self.n

        rti = [np.array(M, dtype=float).reshape(s, s) for M, s in zip(Wd["rti"], self.sdims)]
        Zs = [R @ R.T for R in rti]          # (W^T W)^{-1} (v) = Z v Z
        Z0 = Zs[0]
        Zf, RTf, o = [], [], 1
        for f in self.families:
            Zf.append(np.stack(Zs[o:o + f.count]))
            RTf.append(np.stack(rti[o:o + f.count]))
            o += f.count
        Z2 = Zs[-1] if self.h2 else None
        H = self._hessian(Z0, Zf, Z2)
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
            B0, Bf, B2 = self._split(zn)
            S0 = Z0 @ B0 @ Z0
            Sf = [Z @ B @ Z for Z, B in zip(Zf, Bf)]
            S2 = (Z2 @ B2 @ Z2) if self.h2 else None
            rhs = xn + self._GT(S0, Sf, S2)
            ux = sla.cho_solve(cf, rhs, check_finite=False)
            Gu = self._G(ux)
            # z := W uz = W^{-T} (G ux - bz) = rti^T (G ux - bz) rti
            D0 = Gu[:n * n].reshape(n, n) - B0
            out = np.empty_like(zn)
            out[:n * n] = (rti[0].T @ D0 @ rti[0]).ravel()
            for fam, off, B, RT in zip(self.families, self.off_fam, Bf, RTf):
                size = fam.count * fam.N * fam.N
                Db = Gu[off:off + size].reshape(fam.count, fam.N, fam.N) - B
                out[off:off + size] = (np.transpose(RT, (0, 2, 1)) @ Db @ RT).ravel()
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
            _, Zf, _ = self._split(np.asarray(sol["z"]).reshape(-1))
            out["weights"] = sum(np.trace(Z, axis1=1, axis2=2) for Z, f in zip(Zf, self.families)
                                 if f.count == self.Ls)
        return out


def _solve_structured(d, idx, m_int, solver_opts, verbose, prog, blas_threads=1):
    t0 = time.perf_counter()
    sdp = _StructuredSDP(d, idx, m_int)
    t_build = time.perf_counter() - t0
    fams = ", ".join(f"{f.name} {f.N}x{f.N}" for f in sdp.families)
    prog(f"CVXOPT_KKT reduced {d.kind}: {len(idx)} vertices, {sdp.nx} variables, blocks {fams} "
         f"(internal margin {m_int:.1e})")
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
