r"""LMI synthesis of the PDC gains: robust H-inf (Theorem 3, (76)) and H2 (Remark 5, (78)-(80)).

This module holds the drivers (:func:`synthesize_hinf`, :func:`synthesize_h2`,
:func:`min_feasible_rho`: working sets, escalation ladder, cutting planes) and re-exports the public
names of the modules that hold the pieces:

    lmi_results     LMIResult, Certificate, RhoSearch, InfeasibleDesign
    lmi_blocks      data preparation, the (76)/(78) blocks with numpy, the certificate
    lmi_cvxpy       the cvxpy route ("SCS", "CLARABEL", "CVXOPT"; "full" or "reduced")
    lmi_structured  the structured interior point ("CVXOPT_KKT"; "reduced")
    lmi_synthetic   example_vertex_set, synthetic vertex sets for tests and benchmarks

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
any ``(W, Y_k)`` satisfies (77), then ``(W, Y*)`` does too.  Because g is vertex independent, Y* is
the same at all vertices.  (77) is therefore equivalent to LMIs in W alone::

    [[A_k W + W A_k^T - g Rt^{-1} g^T + 2I + S_k,  W C^T],
     [C W,                                        -I   ]]  < 0,   C^T C = Qt + dF^T dF,

(``C`` is one eigen-factor of ``Qt + dF^T dF``, at most n rows) and the PDC gains
``K_k = Y* W^{-1} = -Rt^{-1} g^T P`` coincide at every vertex: the design is a common (LQR-like)
gain.  Follower sizes (n = 36, m = 12, L = 160): 666 variables instead of 666 + 160 * 432, blocks
of order n + rows(C) <= 2n = 72 instead of n + m + rank(Qt) + rows(dF).  With constant g the PDC
closed loop is ``sum_k h_k (A_k + g K_k)``, a convex combination of the vertex loops.

Margins.  Strictness is enforced as ``block <= -margin I`` and ``W >= margin I``.  The reduced LMI
is written so that it is *exactly* the statement ``F_k(W, Y*) <= -m I`` of the full block: shifting
the Schur complement by m gives::

    [[A_k W + W A_k^T + 2I + S_k + c0(m), W C^T], [C W, -I]] <= -m I,
    c0(m) = g Y* + Y*^T g^T + Y*^T (Rt^{-1} - m I)^{-1} Y*        (c0(0) = -g Rt^{-1} g^T)

(needs ``m < 1`` and ``m < 1 / lambda_max(Rt)``, else the -Rt^{-1} block of (76) itself cannot
have margin m).  With a margin the exactly optimal Y would be ``-(Rt^{-1} - mI) g^T``; keeping
``Y* = -Rt^{-1} g^T`` costs ``O(m^2)`` in the shifted Schur form, which is negligible.

H2 (Remark 5) and the misprinted (80)
-------------------------------------
(78) is (76) without the ``1/rho^2`` terms.  The design minimises the bound ``V(e0) = e0^T W^{-1}
e0``.  The printed (80), ``[[lambda I, e0^T], [e0, -W]] < 0``, is garbled: its (1, 1) entry forces
``lambda < 0`` and its Schur complement then reads ``lambda < -e0^T W^{-1} e0``, so "min lambda" is
unbounded below and never bounds V(e0) from above.  The correct epigraph of ``e0^T W^{-1} e0``
(Schur complement with respect to ``W > 0``) is::

    [[lambda, e0^T], [e0, W]] >= 0   <=>   lambda >= e0^T W^{-1} e0,

which is what :func:`synthesize_h2` implements (``lambda`` is a scalar: e0 is one vector).

Solvers
-------
* ``"SCS"``, ``"CLARABEL"``, ``"CVXOPT"``: through cvxpy, for either formulation.  Clarabel's KKT
  system holds a dense (N(N+1)/2)^2 block per PSD cone and stock CVXOPT scales every column of G
  per cone, so both slow down quickly with the number of vertices; SCS is the only stock solver
  whose memory fits the full follower problem.
* ``"CVXOPT_KKT"``: CVXOPT's interior point on the reduced problem with a matrix-free G and a
  structure-exploiting KKT solver (:mod:`.lmi_structured`): the iterates of stock CVXOPT, interior
  points, and a Farkas certificate when infeasible (used to name the vertex).
* ``"auto"`` (default): ``"CVXOPT_KKT"`` for the reduced formulation, ``"SCS"`` for the full one.

So the default is the reduced formulation with ``"CVXOPT_KKT"``; ``cutting_planes=True`` speeds up
H-inf further.  For H2 the optimum lies on the margin of many vertices, so cutting planes gain
little there.  Measured wall time, peak memory and certified margin of each route, side by side:
``bench/design_lmi.py`` (synthetic vertex sets of the paper's sizes; ``--methods
reduced-CLARABEL --methods reduced-CVXOPT`` adds the stock interior-point solvers) and
``bench/design.py`` (the paper design).

Certification.  SCS can return points *on* the margin or outside it with status "optimal".  A
solver status is never trusted: every point is certified with numpy (``eigvalsh`` of the full
(76)/(78) block from W and Y, ``lambda >= e0^T W^{-1} e0``), at ``certify_margin`` (default
margin / 2).  A failed SCS point is re-solved with a 4x larger internal margin and ``eps_abs =
eps_rel = 1e-7``; if that fails too and ``fallback=True`` the reduced problem is solved with
``"CVXOPT_KKT"``.  Every attempt is recorded in ``LMIResult.attempts`` / ``notes``;
``escalate=False`` turns the ladder off (then a failed certificate raises).

Cutting planes (``cutting_planes=True``): solve with a few vertices (the hardest-looking one plus
farthest-point samples), certify all L blocks with numpy at the solution, add the most violated
vertices, repeat until all L are certified.  An infeasible sub-problem proves the full problem
infeasible (it is a relaxation).  With the full formulation, vertices not imposed get Y* (the best
Y for the given W).
"""
from __future__ import annotations

import dataclasses
import sys
import time
from typing import Callable, Sequence

import numpy as np

from .lmi_blocks import (_LAM_RTOL, _certify, _Data, _gains, _prepare, _raise_if_uncertified,
                         check_certificate, h2_lmi_blocks, hinf_lmi_blocks, psd_factor,
                         structured_Y)
from .lmi_cvxpy import _solve_cvxpy
from .lmi_results import Certificate, InfeasibleDesign, LMIResult, RhoSearch
from .lmi_structured import _BlasThreads, _solve_structured
from .lmi_synthetic import example_vertex_set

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

SOLVERS = ("auto", "SCS", "CLARABEL", "CVXOPT", "CVXOPT_KKT")
_IPM = ("CLARABEL", "CVXOPT", "CVXOPT_KKT")


class _Progress:
    """Progress messages ``[lmi <elapsed>s] msg``: to stderr (None), muted (False) or a callback."""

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


@dataclasses.dataclass
class _Run:
    """One synthesis in progress: its settings, the attempt log and the running time totals."""
    kind: str
    d: _Data
    prog: _Progress
    solver: str                    # resolved ("auto" replaced)
    formulation: str
    margin: float                  # margin requested from the solver
    cmargin: float                 # margin the certificate must meet
    solver_opts: dict | None
    verbose: bool
    attempts: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)
    comp_total: float = 0.0
    solve_total: float = 0.0
    rounds: int = 0

    @property
    def rho_s(self) -> str:
        return f" rho={self.d.rho:g}" if self.d.rho is not None else ""

    def record(self, s: str, f: str, m_int: float, work, out: dict) -> dict:
        """Add a solver output to the time totals and the attempt log; returns its record."""
        self.comp_total += out["compile_time"]
        self.solve_total += out["solve_time"]
        rec = dict(round=self.rounds, solver=s, formulation=f, internal_margin=m_int,
                   vertices=len(work), status=out["status"], compile_s=out["compile_time"],
                   solve_s=out["solve_time"], error=out.get("error"))
        self.attempts.append(rec)
        return rec


def _check_options(d: _Data, solver, formulation, margin, certify_margin) -> tuple[str, float]:
    """Validate the options; returns the solver ("auto" resolved) and the certificate margin."""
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
    return solver, cmargin


def _initial_working_set(d: _Data, vertex_subset, cutting_planes: bool, n_init: int) -> list[int]:
    """The vertices imposed in the first round."""
    L = d.L
    if vertex_subset is not None:
        work = sorted({int(k) for k in vertex_subset})
        if not work or min(work) < 0 or max(work) >= L:
            raise ValueError("vertex_subset must hold vertex indices in [0, L)")
    elif cutting_planes:
        work = sorted(_initial_vertices(d, n_init))
    else:
        work = list(range(L))
    return work


def _escalation_ladder(d: _Data, solver, formulation, margin, solver_opts, escalate, fallback):
    """The attempts of one round, (solver, formulation, internal margin, solver options), in order:
    as asked; then a larger internal margin (SCS: also tighter tolerances); then CVXOPT_KKT."""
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
    return ladder


def _raise_infeasible(run: _Run, work, out: dict, s: str, f: str, so) -> None:
    """An infeasible status: name the vertex responsible and raise :class:`InfeasibleDesign`."""
    d = run.d
    k, why = _diagnose_infeasible(d, work, out, s, f, run.margin, so, run.prog)
    msg = (f"{d.block_name} LMIs infeasible{run.rho_s} (solver {s}: {out['status']} on "
           f"{len(work)} of {d.L} vertices)")
    if k is not None:
        msg = f"vertex {k}: " + msg + f"; {why}"
    else:
        msg += f"; {why}"
    raise InfeasibleDesign(msg, vertex=k, block=d.block_name, rho=d.rho, kind=run.kind,
                           attempts=run.attempts)


def _uncertified_reason(run: _Run, rec: dict, out: dict, cert: Certificate, work) -> str | None:
    """Record a point's certificate in its attempt; None if the point is certified on the working
    set (and, for H2, the solver's lambda bounds e0^T W^-1 e0), else why it is not."""
    cmargin = run.cmargin
    wmax = float(np.max(cert.violation[work]))
    rec["cert_max_eig_working"] = wmax
    rec["cert_max_eig_all"] = cert.max_block_eig
    rec["cert_min_eig_W"] = cert.min_eig_W
    ok_work = wmax < -cmargin and cert.min_eig_W > cmargin
    lam_ok = True
    if run.kind == "h2" and out["lam"] is not None and cert.lambda_ is not None:
        lam_ok = out["lam"] >= cert.lambda_ * (1 - _LAM_RTOL) - 1e-12
    if ok_work and lam_ok:
        return None
    return (f"{rec['solver']} ({out['status']}) point not certified on its own vertices: max "
            f"block eigenvalue {wmax:+.2e} (need < {-cmargin:.1e}), min eig W "
            f"{cert.min_eig_W:.2e}" + ("" if lam_ok else ", lambda < e0^T W^-1 e0"))


def _solve_working_set(run: _Run, work, ladder) -> tuple:
    """Solve on the working set down the escalation ladder; returns the first point certified on
    it as (solver, formulation, internal margin, solver output, W, Y, certificate)."""
    d = run.d
    last_err = None
    for i_att, (s, f, m_int, so) in enumerate(ladder):
        if m_int >= d.max_margin():
            continue
        out = _run_solver(d, work, s, f, m_int, so, run.verbose, run.prog)
        rec = run.record(s, f, m_int, work, out)
        if out["status"] in ("infeasible", "infeasible_inaccurate"):
            if s == "SCS" and i_att + 1 < len(ladder):
                # a first-order verdict: confirm with the next attempt of the ladder
                last_err = f"SCS: status {out['status']}"
                run.notes.append(f"round {run.rounds}: SCS reported {out['status']}; confirming")
                run.prog(last_err + "; confirming with the next attempt")
                continue
            _raise_infeasible(run, work, out, s, f, so)
        if out["W"] is None:
            rec["certificate"] = None
            last_err = f"{s}: status {out['status']} without a point ({out.get('error')})"
            run.notes.append(last_err)
            continue
        W, Y = _complete(d, out, f, work)
        cert = _certify(d, W, Y)
        last_err = _uncertified_reason(run, rec, out, cert, work)
        if last_err is None:
            if (s, f) != (run.solver, run.formulation) or m_int != run.margin:
                run.notes.append(f"round {run.rounds}: accepted {s}/{f} with internal margin "
                                 f"{m_int:.1e} after {len(run.attempts) - 1} failed attempt(s)")
            return s, f, m_int, out, W, Y, cert
        run.notes.append(f"round {run.rounds}: {last_err}")
        run.prog(last_err + "; escalating")
    raise InfeasibleDesign(
        f"no certified point{run.rho_s} after {len(ladder)} attempts: {last_err}",
        block=run.d.block_name, rho=run.d.rho, kind=run.kind, attempts=run.attempts)


def _next_working_set(run: _Run, work, cert: Certificate, cutting_planes: bool, max_rounds: int,
                      add_per_round: int) -> list[int] | None:
    """After a round: None if all L vertices are certified, else the working set with the most
    violated vertices added (cutting planes); raises when no further round can help."""
    d, cmargin, attempts = run.d, run.cmargin, run.attempts
    viol = cert.violation
    bad = np.flatnonzero(~(viol < -cmargin))
    run.prog(f"round {run.rounds}: {len(work)} vertices imposed, certified max block eigenvalue "
             f"over all {d.L}: {cert.max_block_eig:+.3e} (vertex {cert.worst_vertex}), "
             f"{len(bad)} fail")
    if len(bad) == 0:
        return None
    if not cutting_planes:
        _raise_if_uncertified(d, cert, cmargin, extra=" (vertices not imposed: "
                              "use cutting_planes=True or all vertices)", attempts=attempts)
    if run.rounds >= max_rounds:
        _raise_if_uncertified(d, cert, cmargin, extra=f" after {run.rounds} cutting-plane rounds",
                              attempts=attempts)
    new = [int(k) for k in bad[np.argsort(-viol[bad])] if k not in set(work)]
    if not new:  # violated vertices are already imposed: solver accuracy, ladder exhausted
        _raise_if_uncertified(d, cert, cmargin, attempts=attempts)
    return sorted(set(work) | set(new[:add_per_round]))


def _accepted_result(run: _Run, accepted: tuple, work, t_start: float) -> LMIResult:
    """The design of the last round's accepted point, reported on the progress callback."""
    s, f, _m_int, out, W, Y, cert = accepted
    d = run.d
    K = _gains(W, Y)
    res = LMIResult(W=W, Y=Y, K=K, rho=d.rho, kind=run.kind, solver=s, formulation=f,
                    status=out["status"], solve_time_s=run.solve_total,
                    compile_time_s=run.comp_total, certificate=cert, lambda_=out["lam"], e0=d.e0,
                    margin=run.margin, certify_margin=run.cmargin, vertices_used=list(work),
                    rounds=run.rounds, attempts=run.attempts, notes=run.notes,
                    wall_time_s=time.perf_counter() - t_start)
    run.prog(f"done{run.rho_s}: {s}/{f}, {len(work)}/{d.L} vertices imposed in {run.rounds} "
             f"round(s); certified margin {cert.margin:.3e}" +
             (f", V(e0) <= {cert.lambda_:.6g}" if cert.lambda_ is not None else "") +
             f"; wall {res.wall_time_s:.2f}s")
    return res


def _synthesize(kind, d: _Data, *, blas_threads=1, **kw):
    with _BlasThreads(blas_threads):
        return _synthesize_impl(kind, d, **kw)


def _synthesize_impl(kind, d: _Data, *, solver, formulation, margin, certify_margin, vertex_subset,
                     cutting_planes, verbose, progress, solver_opts, fallback, n_init,
                     add_per_round, max_rounds, escalate=True):
    """Rounds on a working set of vertices until all L are certified (one round without cutting
    planes); each round goes down the escalation ladder until a point is certified on the set."""
    prog = _Progress(progress)
    t_start = time.perf_counter()
    solver, cmargin = _check_options(d, solver, formulation, margin, certify_margin)
    work = _initial_working_set(d, vertex_subset, cutting_planes, n_init)
    run = _Run(kind, d, prog, solver, formulation, margin, cmargin, solver_opts, verbose)
    prog(f"{kind}{run.rho_s}: L={d.L}, n={d.n}, m={d.m}, formulation={formulation}, "
         f"solver={solver}, cutting_planes={cutting_planes}, margin={margin:g} "
         f"(certified at {cmargin:g})")
    while True:
        run.rounds += 1
        ladder = _escalation_ladder(d, solver, formulation, margin, solver_opts, escalate,
                                    fallback)
        accepted = _solve_working_set(run, work, ladder)
        new_work = _next_working_set(run, work, accepted[-1], cutting_planes, max_rounds,
                                     add_per_round)
        if new_work is None:
            return _accepted_result(run, accepted, work, t_start)
        work = new_work


def _check_w_max(w_max, w_min) -> float | None:
    """W <= w_max I (N51): a number above w_min, or None."""
    if w_max is None:
        return None
    w_max = float(w_max)
    if not (np.isfinite(w_max) and w_max > max(float(w_min), 0.0)):
        raise ValueError(f"w_max must be a finite number > w_min = {float(w_min):g}, got {w_max!r}")
    return w_max


def _check_w_blocks(w_blocks, n: int) -> np.ndarray | None:
    """(n,) integer block labels of a block-diagonal W (N52), or None."""
    if w_blocks is None:
        return None
    b = np.asarray(w_blocks)
    if b.shape != (n,) or b.dtype.kind not in "iu":
        raise ValueError(f"w_blocks must be {n} integer block labels, got {b.dtype} {b.shape}")
    return b.astype(int)


def synthesize_hinf(A, D, Am, g, Qt, R, dF, deps, rho, solver: str = "auto",
                    formulation: str = "reduced", margin: float = 1e-3,
                    vertex_subset: Sequence[int] | None = None, cutting_planes: bool = False,
                    verbose: bool = False, progress: Callable[[str], None] | None | bool = None,
                    *, certify_margin: float | None = None, solver_opts: dict | None = None,
                    fallback: bool = True, escalate: bool = True, find_min_rho: bool = False,
                    rho_hi: float = 1e3, n_init: int = 4, add_per_round: int = 4,
                    max_rounds: int = 100, blas_threads: int | None = 1, lemma_rows=None,
                    w_min: float = 0.0, pole_region=None, w_max: float | None = None,
                    w_blocks=None) -> LMIResult:
    """Robust H-inf PDC design, Theorem 3 / (76): find W > 0 (and Y_k) with all L blocks < 0.

    ``lemma_rows``: None for (76) as printed (the 2I of Lemma 1 with P = I/2); an (n, k) matrix E
    whose range contains the rows where Delta f~, Delta g~ act replaces 2I by 2 E E^T (N18).
    ``pole_region``: a :class:`~.lmi_regions.PoleRegion`; its decay-rate and disk LMIs are imposed
    at every vertex with the same W and certified with the blocks (N49).  ``w_min``: W >= w_min I
    (the gain bound of N21); ``w_max``: W <= w_max I (a floor on the gains, N51); ``w_blocks``:
    (n,) labels, W[i, j] = 0 unless the labels of i and j agree (block-diagonal W, N52).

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
    d.region = pole_region
    d.w_max = _check_w_max(w_max, w_min)
    d.w_blocks = _check_w_blocks(w_blocks, d.n)
    kw = dict(solver=solver, formulation=formulation, margin=margin, certify_margin=certify_margin,
              vertex_subset=vertex_subset, cutting_planes=cutting_planes, verbose=verbose,
              progress=progress, solver_opts=solver_opts, fallback=fallback, n_init=n_init,
              add_per_round=add_per_round, max_rounds=max_rounds, escalate=escalate,
              blas_threads=blas_threads)
    try:
        res = _synthesize("hinf", d, **kw)
        res.lemma_rows = None if lemma_rows is None else np.asarray(lemma_rows, dtype=float)
        res.pole_region = pole_region
        return res
    except InfeasibleDesign as exc:
        if not find_min_rho or not rho < rho_hi:
            raise
        try:
            srch = min_feasible_rho(A, D, Am, g, Qt, R, dF, deps, lo=float(rho), hi=rho_hi,
                                    tol=1e-2, lo_known_infeasible=True, lemma_rows=lemma_rows,
                                    w_min=w_min, pole_region=pole_region, w_max=w_max,
                                    w_blocks=w_blocks, **kw)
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
                  blas_threads: int | None = 1, lemma_rows=None, w_min: float = 0.0,
                  pole_region=None, w_max: float | None = None, w_blocks=None) -> LMIResult:
    """H2 PDC design, Remark 5: minimise lambda s.t. (78) and ``[[lambda, e0^T], [e0, W]] >= 0``.

    The printed (80) ``[[lambda I, e0^T], [e0, -W]] < 0`` is misprinted (it forces lambda <
    -e0^T W^{-1} e0 < 0, so minimising lambda is unbounded and bounds nothing); the Schur form of
    ``lambda >= e0^T W^{-1} e0`` with ``W > 0`` is the one above.  ``result.lambda_`` is the
    solver's lambda, ``result.certificate.lambda_ = e0^T W^{-1} e0`` (numpy) the certified bound
    on the H2 cost (54).  Other arguments as in :func:`synthesize_hinf`.
    """
    d = _prepare("h2", A, None, None, g, Qt, R, dF, deps, None, e0, lemma_rows=lemma_rows)
    d.w_min = float(w_min)
    d.region = pole_region
    d.w_max = _check_w_max(w_max, w_min)
    d.w_blocks = _check_w_blocks(w_blocks, d.n)
    if d.e0 is None:
        raise ValueError("e0 is required")
    res = _synthesize("h2", d, solver=solver, formulation=formulation, margin=margin,
                       certify_margin=certify_margin, vertex_subset=vertex_subset,
                       cutting_planes=cutting_planes, verbose=verbose, progress=progress,
                       solver_opts=solver_opts, fallback=fallback, n_init=n_init,
                       add_per_round=add_per_round, max_rounds=max_rounds, escalate=escalate,
                       blas_threads=blas_threads)
    res.lemma_rows = None if lemma_rows is None else np.asarray(lemma_rows, dtype=float)
    res.pole_region = pole_region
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
