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

import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from .lmi_blocks import _Data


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
