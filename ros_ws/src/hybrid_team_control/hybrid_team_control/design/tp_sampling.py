"""Fast dense sampling of the LPV system matrix A(e) = d f~_o/d e (66) for the TP model
transformation (issue 15 item 2), and the per-axis linearity test that decides the grid.

* `batch_jacobian(es, E)`: A at many error states at once. For the two error systems of
  control/error_system.py the consistent dynamics f~_o are re-implemented as compiled kernels (the
  leader's is kinematics of the tractor-trailer, the follower's the biped's compiled
  `_flow_kinematics`: q_dot = J_E V_h, G V_leg) and differentiated with the same central
  differences (step h) as lpv.numerical_jacobian, one compiled loop over the points
  (tests/test_tp_genuine.py checks it against numerical_jacobian of the Python f); any other error
  system falls back to numerical_jacobian point by point.
* `axis_linearity`: per scheduling axis, the largest deviation of A from the chord between the
  axis' end points (relative to max ||A||), over random base points of the region: ~0 means A is
  affine in that coordinate and 2 grid points are exact (the TP model's piecewise-linear weights
  reproduce it); otherwise the axis is sampled densely and the HOSVD decides the rank.
* `sample_tensor`: the data tensor (65)-(66) on a tensor grid, in chunks, with progress.
"""
from __future__ import annotations

import itertools
import math
import time

import numpy as np
from numba import njit

from ..control.error_system import FollowerErrorSystem, LeaderErrorSystem
from ..models import biped_kernels as bk
from . import tp_model
from .lpv import numerical_jacobian

AXIS_KINDS = ("constant", "affine", "nonlinear")
LINEARITY_TOL = 1e-6          # relative deviation from the chord below which an axis is affine
MAX_GRID_POINTS = 200_000     # tensor grid size refused above this (memory: points x n x n doubles)


# ----------------------------------------------------------------------------- compiled f~_o
@njit(cache=True)
def _leader_f(e, A_r, d, out):
    """LeaderErrorSystem.f: [A_r X_r; dT/dt T^-1 Xe + T (J_t(X_t) V - J_t(X_d) V_d); 0]."""
    for i in range(9):
        s = 0.0
        for j in range(9):
            s += A_r[i, j] * e[j]
        out[i] = s
    f1d, f0d, vd, wd = e[2], e[3], e[4], e[5]
    c, s = math.cos(f1d), math.sin(f1d)
    xe, ye, p1e, p0e = e[9], e[10], e[11], e[12]
    # X_t = X_d + T^T Xe (T = diag(Gamma(phi_d1), I2)): only the headings enter J_t
    f1, f0 = f1d + p1e, f0d + p0e
    v, w = vd + e[13], wd + e[14]
    cd, sd = math.cos(f0d - f1d), math.sin(f0d - f1d)
    ct, st = math.cos(f0 - f1), math.sin(f0 - f1)
    rd = (math.cos(f1d) * cd * vd, math.sin(f1d) * cd * vd, sd * vd / d, wd)
    rt = (math.cos(f1) * ct * v, math.sin(f1) * ct * v, st * v / d, w)
    dx, dy = rt[0] - rd[0], rt[1] - rd[1]
    out[9] = rd[2] * ye + (c * dx + s * dy)
    out[10] = -rd[2] * xe + (-s * dx + c * dy)
    out[11] = rt[2] - rd[2]
    out[12] = rt[3] - rd[3]
    out[13] = 0.0
    out[14] = 0.0


@njit(cache=True)
def _follower_f(e, A_r, S5, S5_inv, q_star, geom, eps, out, q, Vh, qdot, bv, O, A, ank, work):
    """FollowerErrorSystem.f: [A_r X_r; S5 J_E V_h; dT/dt T^-1 XR~ + T_R (G V_leg - Xdot_d); 0]."""
    for i in range(9):
        s = 0.0
        for j in range(9):
            s += A_r[i, j] * e[j]
        out[i] = s
    for i in range(12):
        s = 0.0
        for j in range(12):
            s += S5_inv[i, j] * e[9 + j]
        q[i] = s + q_star[i]
        Vh[i] = e[24 + i]
    phi = e[2] + e[23]
    bk._flow_kinematics(q, Vh, geom, eps, phi, qdot, bv, O, A, ank, work)
    for i in range(12):
        s = 0.0
        for j in range(12):
            s += S5[i, j] * qdot[j]
        out[9 + i] = s
    c, s = math.cos(e[2]), math.sin(e[2])
    w = e[5]
    a0, a1, a2 = bv[0] - e[3], bv[1] - e[4], bv[2] - e[5]
    out[21] = w * e[22] + (c * a0 + s * a1)
    out[22] = -w * e[21] + (-s * a0 + c * a1)
    out[23] = a2
    for i in range(24, 36):
        out[i] = 0.0


@njit(cache=True)
def _leader_jacobians(E, h, A_r, d, J):
    n = E.shape[1]
    fp, fm, x = np.empty(n), np.empty(n), np.empty(n)
    for b in range(E.shape[0]):
        for i in range(n):
            for k in range(n):
                x[k] = E[b, k]
            x[i] = E[b, i] + h
            _leader_f(x, A_r, d, fp)
            x[i] = E[b, i] - h
            _leader_f(x, A_r, d, fm)
            for k in range(n):
                J[b, k, i] = (fp[k] - fm[k]) / (2.0 * h)


@njit(cache=True)
def _follower_jacobians(E, h, A_r, S5, S5_inv, q_star, geom, eps, J):
    n = E.shape[1]
    fp, fm, x = np.empty(n), np.empty(n), np.empty(n)
    q, Vh, qdot, bv = np.empty(12), np.empty(12), np.empty(12), np.empty(3)
    O, A, ank = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6)
    work = bk._kin_work()
    for b in range(E.shape[0]):
        for i in range(n):
            for k in range(n):
                x[k] = E[b, k]
            x[i] = E[b, i] + h
            _follower_f(x, A_r, S5, S5_inv, q_star, geom, eps, fp, q, Vh, qdot, bv, O, A, ank, work)
            x[i] = E[b, i] - h
            _follower_f(x, A_r, S5, S5_inv, q_star, geom, eps, fm, q, Vh, qdot, bv, O, A, ank, work)
            for k in range(n):
                J[b, k, i] = (fp[k] - fm[k]) / (2.0 * h)


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def batch_jacobian(es, E, h: float = 1e-6) -> np.ndarray:
    """A(e) = d f~_o/d e (central differences, step h) at the rows of E (B, n) -> (B, n, n)."""
    E = np.atleast_2d(_f64(E))
    if E.ndim != 2 or E.shape[1] != es.n:
        raise ValueError(f"E: expected shape (B, {es.n}), got {E.shape}")
    if not np.all(np.isfinite(E)):
        raise ValueError("E contains NaN/inf")
    J = np.empty((E.shape[0], es.n, es.n))
    if type(es) is LeaderErrorSystem:
        _leader_jacobians(E, float(h), _f64(es.A_r), float(es.model.params.d), J)
    elif type(es) is FollowerErrorSystem:
        m = es.model
        from ..models.biped import S5
        _follower_jacobians(E, float(h), _f64(es.A_r), _f64(S5), _f64(es.S5_inv), _f64(es.q_star),
                            _f64(m.leg_geometry), float(m.params.stance_switch_width), J)
    else:                                   # any other duck-typed error system: the Python f
        for b, e in enumerate(E):
            J[b] = numerical_jacobian(es.f, e, h)
    return J


# ----------------------------------------------------------------------------- linearity per axis
def axis_linearity(jac_batch, box, region=None, rng=None, n_base: int = 8, n_inner: int = 3) -> list:
    """For each scheduling axis k of `box`: the relative change of A across the axis and the largest
    relative deviation from the chord, max ||A(t) - ((1-t) A(lo) + t A(hi))|| / max ||A||, over
    `n_base` random base points (of `region` if given, else of the box) and `n_inner` interior
    points t. `jac_batch(E)` maps error states (B, n) to A (B, n, n). Returns one dict per axis."""
    rng = np.random.default_rng(rng)
    src = region if region is not None else box
    base = [src.embed(rng.uniform(src.lower, src.upper)) for _ in range(int(n_base))]
    ts = np.linspace(0.0, 1.0, int(n_inner) + 2)
    out = []
    for k in range(len(box.names)):
        E = []
        for e in base:
            p = box.extract(e)
            for t in ts:
                p[k] = box.lower[k] + t * (box.upper[k] - box.lower[k])
                E.append(_embed_into(box, e, p))
        A = jac_batch(np.array(E)).reshape(len(base), ts.size, -1)
        lo, hi = A[:, :1], A[:, -1:]
        chord = lo + ts[None, :, None] * (hi - lo)
        scale = max(float(np.linalg.norm(A, axis=2).max()), 1e-300)
        change = float(np.linalg.norm(hi - lo, axis=2).max()) / scale
        dev = float(np.linalg.norm(A - chord, axis=2).max()) / scale
        out.append({"name": box.names[k], "change": change, "deviation": dev})
    return out


def _embed_into(box, e, p) -> np.ndarray:
    """e with its scheduled coordinates set so that box.extract(e) == p (the others kept)."""
    e = np.array(e, float)
    e[box.indices] = p
    rel = box.minus >= 0
    e[box.indices[rel]] += e[box.minus[rel]]
    return e


def classify_axis(rep: dict, tol: float) -> str:
    """constant | affine | nonlinear from one `axis_linearity` entry at relative tolerance tol."""
    if rep["change"] <= tol and rep["deviation"] <= tol:    # both: a periodic axis has change ~0
        return "constant"
    return "affine" if rep["deviation"] <= tol else "nonlinear"


# ----------------------------------------------------------------------------- tensor sampling
def grid_points(box, grids) -> np.ndarray:
    """The error states of the tensor grid (last axis fastest), (prod M_n, n)."""
    P = np.array(list(itertools.product(*grids)), float).reshape(-1, len(grids))
    E = np.repeat(box.nominal[None, :].astype(float), P.shape[0], axis=0)
    E[:, box.indices] = P
    rel = np.flatnonzero(box.minus >= 0)
    E[:, box.indices[rel]] += E[:, box.minus[rel]]
    return E


def sample_tensor(jac_batch, box, grids, progress=None, chunk: int = 2048) -> np.ndarray:
    """A on the tensor grid `grids` of the box: (M_1, ..., M_N, n, n); progress(done, total)."""
    E = grid_points(box, grids)
    total = E.shape[0]
    out = None
    for s in range(0, total, chunk):
        A = jac_batch(E[s:s + chunk])
        if out is None:
            out = np.empty((total,) + A.shape[1:])
        out[s:s + A.shape[0]] = A
        if progress is not None:
            progress(min(s + chunk, total), total)
    if not np.all(np.isfinite(out)):
        raise ValueError("A(e) is NaN/inf at some grid point of the scheduling box")
    return out.reshape(tuple(g.size for g in grids) + out.shape[1:])


# ----------------------------------------------------------------------------- the TP stage
def axis_grids(box, kinds, points) -> list:
    """One grid per axis: constant -> its midpoint, affine -> its end points (exact for the
    piecewise-linear weights), nonlinear -> `points` uniform points."""
    grids = []
    for lo, hi, kind, m in zip(box.lower, box.upper, kinds, points):
        if kind == "constant":
            grids.append(np.array([0.5 * (lo + hi)]))
        else:
            grids.append(np.linspace(lo, hi, 2 if kind == "affine" else int(m)))
    size = int(np.prod([g.size for g in grids]))
    if size > MAX_GRID_POINTS:
        raise ValueError(f"TP grid of {'x'.join(str(g.size) for g in grids)} = {size} points over "
                         f"{box.names} exceeds {MAX_GRID_POINTS}: lower `points` of the nonlinear axes")
    return grids


def block_tp(data, box, grids, block, hull, sv_tol, max_rank, rng=0):
    """TP model of the full matrices with the HOSVD (ranks, discarded values) and the hull taken on
    data[..., block, block] (the LMI state, N21: the other rows/columns never enter the LMIs); the
    vertices are the least-squares coefficients of the full data in the hull weights,
    data x_n pinv(W_n) (for the block: the HOSVD projection itself). Returns (TPModel, sv_list)."""
    N = len(grids)
    sub = data[(Ellipsis, block, slice(None))][..., block]
    tp_b, sv = tp_model.tp_from_tensor(sub, box.lower, box.upper, grids, hull=hull, sv_tol=sv_tol,
                                       max_rank=max_rank, rng=rng, keep_constant=True)
    core = data
    for n in range(N):
        core = tp_model._mode_product(core, np.linalg.pinv(tp_b.weights[n]), n)
    tp = tp_model.TPModel(lower=tp_b.lower, upper=tp_b.upper, grids=tp_b.grids, weights=tp_b.weights,
                          vertices=core.reshape((-1,) + data.shape[N:]), kept_ranks=tp_b.kept_ranks,
                          discarded=tp_b.discarded, hull=tp_b.hull,
                          scheduling=[n for n in range(N) if grids[n].size > 1])
    return tp, sv


def build_tp(es, box, region, block, axis_options, hull="cno", sv_tol=1e-6, max_rank=None, rng=0,
             progress=None) -> tuple:
    """Linearity test per axis -> dense grid -> batched sampling -> HOSVD/hull on the LMI block.

    `axis_options`: per axis (linearity 'auto' | 'affine' | 'nonlinear', points, sv_tol or None).
    Returns (TPModel, report) with the axis kinds, grid sizes, kept/total ranks, largest discarded
    singular value per mode (relative to the mode's largest), the HOSVD bound and the error on the
    grid (both relative to ||data||_F, on the block)."""
    t0 = time.perf_counter()
    jb = lambda E: batch_jacobian(es, E)
    lin = axis_linearity(jb, box, region, rng=rng)
    kinds = [classify_axis(r, LINEARITY_TOL) if o[0] == "auto" else o[0] for r, o in zip(lin, axis_options)]
    grids = axis_grids(box, kinds, [o[1] for o in axis_options])
    data = sample_tensor(jb, box, grids, progress=progress)
    tols = [sv_tol if o[2] is None else o[2] for o in axis_options]
    tp, sv = block_tp(data, box, grids, block, hull, tols, max_rank, rng=rng)
    N = len(grids)
    sub = data[(Ellipsis, block, slice(None))][..., block]
    norm = float(np.linalg.norm(sub))
    V = tp.vertices.reshape(tuple(tp.ranks) + data.shape[N:])[(Ellipsis, block, slice(None))][..., block]
    grid_err = float(np.linalg.norm(tp_model.approx_tensor(V, tp.weights) - sub)) / norm
    report = {"axes": [dict(r, kind=k, points=int(g.size), kept=int(tp.kept_ranks[n]), total=int(sv[n].size),
                            discarded_rel=float(tp.discarded[n] / sv[n].max()) if sv[n].max() > 0 else 0.0)
                       for n, (r, k, g) in enumerate(zip(lin, kinds, grids))],
              "samples": int(np.prod([g.size for g in grids])), "L": int(tp.n_vertices),
              "hosvd_bound_rel": tp_model.truncation_bound(sv, tp.kept_ranks) / norm,
              "grid_error_rel": grid_err, "seconds": time.perf_counter() - t0}
    return tp, report


def relative_errors(es, tp, box, E, block=None) -> dict:
    """||A(e) - sum_k h_k(p) A_k|| / ||A(e)|| at the error states E (p = box.extract(e), as the
    run-time controller computes it): max / mean over all of A and, with `block`, on the LMI block."""
    A = batch_jacobian(es, E)
    Ah = np.array([tp.evaluate(box.extract(e)) for e in E])
    out = {}
    for key, sel in (("", None), ("lmi_", block)):
        if key and sel is None:
            continue
        X, Y = (A, Ah) if sel is None else (A[:, sel][:, :, sel], Ah[:, sel][:, :, sel])
        r = np.linalg.norm((X - Y).reshape(len(E), -1), axis=1) / np.maximum(
            np.linalg.norm(X.reshape(len(E), -1), axis=1), 1e-300)
        out[key + "max"], out[key + "mean"] = float(r.max()), float(r.mean())
    return out
