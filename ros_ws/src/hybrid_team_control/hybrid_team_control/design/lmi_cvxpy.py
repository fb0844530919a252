"""The cvxpy route of the LMI synthesis (solvers "SCS", "CLARABEL", "CVXOPT"): (76)/(78) written
as cvxpy problems, either formulation -- "full" (W and one Y_k per vertex, the blocks with
``cp.bmat`` as printed) or "reduced" (W only, Y_k = Y*, see the :mod:`.lmi` docstring) -- plus,
for H2, the corrected (80) epigraph ``[[lambda, e0^T], [e0, W]] >= 0`` (Remark 5).

cvxpy is imported inside the functions: importing this module loads no solver.
"""
from __future__ import annotations

import time
import warnings

import numpy as np

from .lmi_blocks import _Data, structured_Y


def _cvxpy_model(d: _Data, idx, formulation: str, m_int: float):
    import cvxpy as cp

    n, m = d.n, d.m
    W = cp.Variable((n, n), symmetric=True, name="W")
    cons = [W >> max(m_int, getattr(d, "w_min", 0.0)) * np.eye(n)]   # gain bound (N21)
    blocks = getattr(d, "w_blocks", None)
    if blocks is not None:                                             # block-diagonal W (N52)
        off = (blocks[:, None] != blocks[None, :]).astype(float)
        cons.append(cp.multiply(off, W) == 0)
    if getattr(d, "w_max", None) is not None:
        cons.append(W << (d.w_max - m_int) * np.eye(n))                 # gain floor (N51)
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
    cons += _region_constraints(d, idx, W, Ys, m_int)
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


def _region_constraints(d: _Data, idx, W, Ys, m_int: float) -> list:
    """The pole-region LMIs of lmi_regions (N49): Y_k a variable ("full") or Y* ("reduced")."""
    import cvxpy as cp

    reg = getattr(d, "region", None)
    if reg is None:
        return []
    n = d.n
    Ystar = structured_Y(d.g, d.Rt)
    out = []
    for j, k in enumerate(idx):
        X = d.A[k] @ W + d.g @ (Ys[j] if Ys else Ystar)          # A_cl,k W
        if reg.decay_block:
            out.append(X + X.T + 2.0 * reg.min_decay * W << -m_int * np.eye(n))
        if reg.has_disk:
            Xc = X + reg.disk_center * W
            B = cp.bmat([[-reg.disk_radius * W, Xc.T], [Xc, -reg.disk_radius * W]])
            out.append(B << -m_int * np.eye(2 * n))
    return out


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
