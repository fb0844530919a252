"""TP model transformation (Baranyi; TPtool-style), Section V.A, eqs. (65)-(68).

Pipeline for a matrix function ``S(p)`` on a hypercube ``Omega = [lower, upper]``:

1. **Sampling** (65)-(66): evaluate ``S`` on a tensor grid ``Psi`` (one increasing
   1-D grid per coordinate), giving the data tensor of shape
   ``(M_1, ..., M_N, rows, cols)``.
2. **Reduced HOSVD** (67): SVD of every parameter-mode unfolding; singular values
   below ``sv_tol * sigma_max`` are discarded. The system-matrix modes are kept whole.
   ``data ~= core x_1 U_1 ... x_N U_N``.
3. **Convex hull of the weighting functions**: each orthonormal basis ``U_n`` is
   replaced by ``W_n`` (sum-normalised, non-negative: SNNN; optionally tightened:
   INO / CNO) with ``U_n = W_n T_n``; the core becomes ``core x_n T_n`` so the
   approximation is unchanged. The transformed core slices are the polytope vertices
   ``S_k`` of (67)/(68).
4. **Run time** (68): the discrete weighting functions are interpolated piecewise
   linearly in each ``p_n`` and multiplied, ``h_k(p) = prod_n w_{n,k_n}(p_n)``, so
   ``S(p) ~= sum_k h_k(p) S_k`` with ``h_k >= 0``, ``sum_k h_k = 1`` (properties (i),
   (ii) after (68)).

Hull algorithms (the facts follow TPtool's ``genhull``/``decomp``; the code is new):

* ``"snnn"``: TPtool's closed form. SN: if the constant vector lies in span(U) a basis
  change makes rows sum to one, otherwise the missing constant direction is added as
  one more column (r' = r+1; TPtool appends ``1 - sum(U, 2)``).
  NN: ``W = Usn (d 11^T + c I)`` with ``c + r' d = 1`` and the largest ``|c|`` that keeps
  all entries non-negative.
* ``"ino"``: SNNN, then every facet of the enclosing simplex is moved until it touches
  the point set (the minimum of every weighting function becomes 0).
* ``"cno"`` (close to normal): search over the facet orientations of tight enclosing
  simplices (always INO) minimising ``-sum_k log(max_m w_k(p_m))``, i.e. pushing the
  maximum of every weighting function towards 1; Nelder-Mead from several starts (the
  INO result, a successive-projection simplex, random rotations), as TPtool's ``cno``
  does with random starts, local re-runs and perturbations.
"""
from __future__ import annotations

import itertools
import math
import sys
import time


import numpy as np

from ..control.tp_weights import TPModel, check_box, evaluate_matrix

__all__ = [
    "TPModel",
    "approx_tensor",
    "convex_hull",
    "find_scheduling_variables",
    "hosvd",
    "print_progress",
    "sample",
    "tp_from_tensor",
    "tp_transform",
    "truncation_bound",
]

HULL_KINDS = ("snnn", "ino", "cno")
_SN_TOL = 1e-7  # max |1 - U U^T 1| for "the constant vector is in span(U)" (TPtool: 1e-5)


# --------------------------------------------------------------------------- helpers
def print_progress(label="sampling", interval=0.5, stream=None):
    """Progress callback ``progress(done, total)`` printing ``label: xx.x% (done/total)``
    to stderr at most every ``interval`` seconds (and always at the end)."""
    state = {"t": -math.inf}

    def progress(done, total):
        now = time.monotonic()
        if done < total and now - state["t"] < interval:
            return
        state["t"] = now
        out = sys.stderr if stream is None else stream
        pct = 100.0 * done / total if total else 100.0
        out.write(f"\r{label}: {pct:5.1f}% ({done}/{total})")
        if done >= total:
            out.write("\n")
        out.flush()

    return progress


# ------------------------------------------------------------- scheduling variables
def find_scheduling_variables(fun, lower, upper, n_samples=64, rtol=1e-9, rng=None):
    """Coordinates of ``p`` that ``fun`` depends on (numerically).

    At ``n_samples`` random base points each coordinate is redrawn at random inside
    its interval; coordinate ``i`` is a scheduling variable if some change
    ``||S(p') - S(p)||_F`` exceeds ``rtol`` times the largest ``||S||_F`` seen.
    Costs ``n_samples * (N + 1)`` evaluations. Degenerate intervals never count.
    """
    lo, up = check_box(lower, upper)
    if int(n_samples) < 1:
        raise ValueError("n_samples must be >= 1")
    rng = np.random.default_rng(rng)
    N = lo.size
    base = rng.uniform(lo, up, size=(int(n_samples), N))
    diffs = np.zeros(N)
    scale = 0.0
    shape = None
    for p in base:
        S0 = evaluate_matrix(fun, p.copy(), shape)
        shape = S0.shape
        scale = max(scale, float(np.linalg.norm(S0)))
        for i in range(N):
            if up[i] == lo[i]:
                continue
            q = p.copy()
            v = p[i]
            while v == p[i]:
                v = rng.uniform(lo[i], up[i])
            q[i] = v
            S1 = evaluate_matrix(fun, q, shape)
            scale = max(scale, float(np.linalg.norm(S1)))
            diffs[i] = max(diffs[i], float(np.linalg.norm(S1 - S0)))
    if scale == 0.0:
        return []
    return [i for i in range(N) if diffs[i] > rtol * scale]


# ----------------------------------------------------------------------- sampling
def _check_grids(grids):
    if isinstance(grids, np.ndarray) and grids.ndim == 1 and grids.dtype != object:
        raise ValueError("grids must be a list of 1-D arrays (one per parameter)")
    out = []
    for n, g in enumerate(grids):
        g = np.asarray(g, dtype=float)
        if g.ndim != 1 or g.size == 0:
            raise ValueError(f"grid {n} must be a non-empty 1-D array")
        if not np.all(np.isfinite(g)):
            raise ValueError(f"grid {n} contains NaN/inf")
        if g.size > 1 and not np.all(np.diff(g) > 0):
            raise ValueError(f"grid {n} must be strictly increasing")
        out.append(g)
    if not out:
        raise ValueError("grids is empty (no parameters)")
    return out


def sample(fun, grids, progress=None):
    """Sample ``fun`` on the tensor grid (65)-(66).

    ``grids``: list of strictly increasing 1-D arrays; ``fun(p)`` gets a float array
    ``p`` of length ``len(grids)`` and returns a 2-D array. Returns an array of shape
    ``(M_1, ..., M_N, rows, cols)``. ``progress(done, total)`` is called about every
    1 % of the points and at the end. Non-finite values raise ``ValueError``.
    """
    grids = _check_grids(grids)
    sizes = tuple(g.size for g in grids)
    total = int(np.prod(sizes))
    p0 = np.array([g[0] for g in grids])
    first = evaluate_matrix(fun, p0)
    out = np.empty((total,) + first.shape)
    step = max(1, total // 100)
    for k, p in enumerate(itertools.product(*grids)):
        p = np.array(p)
        S = first if k == 0 else np.asarray(fun(p), dtype=float)
        if S.shape != first.shape:
            raise ValueError(
                f"fun(p) at p={p.tolist()} has shape {S.shape}, expected {first.shape}")
        out[k] = S
        if progress is not None and ((k + 1) % step == 0 or k + 1 == total):
            progress(k + 1, total)
    finite = np.isfinite(out.reshape(total, -1)).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        idx = np.unravel_index(k, sizes)
        p = [float(g[i]) for g, i in zip(grids, idx)]
        raise ValueError(
            f"fun returned NaN/inf at {int((~finite).sum())} grid point(s), first at "
            f"index {tuple(int(i) for i in idx)}, p={p}")
    return out.reshape(sizes + first.shape)


# -------------------------------------------------------------------------- HOSVD
def _as3(tensor, mode):
    """View of a C-contiguous tensor as (prod(before), M_mode, prod(after))."""
    sh = tensor.shape
    return tensor.reshape(int(np.prod(sh[:mode], dtype=int)), sh[mode], -1)


def _mode_product(tensor, matrix, mode):
    """``tensor x_mode matrix`` (``matrix`` is (new, old)); batched GEMM, no transposes."""
    tensor = np.ascontiguousarray(tensor)
    out = np.matmul(matrix, _as3(tensor, mode))
    return out.reshape(tensor.shape[:mode] + (matrix.shape[0],) + tensor.shape[mode + 1:])


def _mode_svd(T3, floor2=None, tau=1e-8):
    """Left singular vectors / values of the unfolding of ``T3`` (a, m, b) along m.

    Gram matrix + eigh (cheap, no copies), refined recursively: eigenvalues below
    ``tau * lambda_max`` are only accurate to ~eps*lambda_max, so their subspace is
    re-analysed on the projected data ``Qc^T A`` (computed from A, not squared). The
    singular values are thus accurate to ~eps * sigma_max as with a direct SVD.
    """
    G = np.matmul(T3, T3.transpose(0, 2, 1)).sum(axis=0)
    lam, V = np.linalg.eigh(0.5 * (G + G.T))
    lam, V = lam[::-1], V[:, ::-1]
    lmax = float(lam[0])
    if floor2 is None:
        floor2 = (8 * np.finfo(float).eps) ** 2 * lmax
    p = int(np.sum(lam > tau * lmax))
    if lmax <= floor2 or p == lam.size:
        return V, np.sqrt(np.maximum(lam, 0.0))
    Qc = V[:, p:]
    Us, ss = _mode_svd(np.matmul(Qc.T, T3), floor2, tau)
    U = np.column_stack([V[:, :p], Qc @ Us])
    sv = np.concatenate([np.sqrt(lam[:p]), ss])
    order = np.argsort(-sv, kind="stable")
    return U[:, order], sv[order]


def _fix_signs(U):
    """Deterministic sign: the largest-magnitude entry of every column is positive."""
    idx = np.argmax(np.abs(U), axis=0)
    s = np.sign(U[idx, np.arange(U.shape[1])])
    s[s == 0] = 1.0
    return U * s


def _constant_mode_svd(T3):
    """Basis [1/sqrt(M), left singular vectors of the unfolding with its mean along the mode
    removed] and the values [||projection on the constant||, singular values of the rest]: a
    truncation of this basis keeps the constant, so the SN hull needs no extra weight."""
    M = T3.shape[1]
    u1 = np.full((M, 1), 1.0 / math.sqrt(M))
    proj = np.matmul(u1.T, T3)                      # (a, 1, b)
    V, s = _mode_svd(T3 - np.matmul(u1, proj))
    V = V - u1 @ (u1.T @ V)                         # exactly orthogonal to the constant
    V, _ = np.linalg.qr(V[:, : M - 1])
    return np.column_stack([u1, V]), np.concatenate([[np.linalg.norm(proj)], s[: M - 1]])


def hosvd(tensor, n_params, sv_tol=1e-10, max_rank=None, verbose=False, keep_constant=False):
    """Reduced HOSVD (67) on the first ``n_params`` modes (the matrix modes stay whole).

    For every mode ``n`` the unfolding ``A_n`` (``M_n x rest``) is analysed through its
    ``M_n x M_n`` Gram matrix with a recursive refinement of the small singular values
    (accurate to ~eps * sigma_max like a direct SVD, no unfolding copies); singular
    values ``<= sv_tol * sigma_max(A_n)`` are discarded (``sv_tol``: a number or one per mode) and at most ``max_rank`` (int or
    per-mode sequence) are kept. Returns ``(core, U_list, sv_list)`` with
    ``tensor ~= core x_1 U_1 ... x_N U_N``; ``sv_list[n]`` holds all singular values of
    mode ``n`` (kept rank ``U_list[n].shape[1]``; ``sv_list[n][rank]`` is the largest
    discarded one). ``verbose`` prints ranks and discarded values to stderr. With
    ``keep_constant`` every mode's basis starts with the constant vector and the rest is the
    HOSVD of the unfolding with its mean removed (values ``[||mean part||, sigma_1', ...]``, the
    tolerance relative to the largest): the SN hull then needs no extra weighting function.
    """
    T = np.asarray(tensor, dtype=float)
    n_params = int(n_params)
    if not 0 <= n_params <= T.ndim:
        raise ValueError(f"n_params={n_params} out of range for a {T.ndim}-D tensor")
    if not np.all(np.isfinite(T)):
        raise ValueError("tensor contains NaN/inf")
    sv_tols = [float(sv_tol)] * n_params if np.isscalar(sv_tol) else [float(t) for t in sv_tol]
    if len(sv_tols) != n_params:
        raise ValueError(f"sv_tol has {len(sv_tols)} entries, expected {n_params}")
    if not all(t >= 0 for t in sv_tols):
        raise ValueError("sv_tol must be >= 0")
    if max_rank is None:
        max_ranks = [None] * n_params
    elif np.isscalar(max_rank):
        max_ranks = [int(max_rank)] * n_params
    else:
        max_ranks = [None if m is None else int(m) for m in max_rank]
        if len(max_ranks) != n_params:
            raise ValueError(f"max_rank has {len(max_ranks)} entries, expected {n_params}")
    if any(m is not None and m < 1 for m in max_ranks):
        raise ValueError("max_rank must be >= 1")
    U_list, sv_list = [], []
    T = np.ascontiguousarray(T)
    for n in range(n_params):
        if T.shape[n] == 1:
            u, s = np.ones((1, 1)), np.array([np.linalg.norm(T)])
        elif keep_constant:
            u, s = _constant_mode_svd(_as3(T, n))
        else:
            u, s = _mode_svd(_as3(T, n))
        smax = float(s.max())
        rank = int(np.sum(s > sv_tols[n] * smax)) if smax > 0 else 1
        if keep_constant and T.shape[n] > 1:
            rank = 1 + int(np.sum(s[1:] > sv_tols[n] * smax))
        rank = max(rank, 1)
        if max_ranks[n] is not None:
            rank = min(rank, max_ranks[n])
        U_list.append(u[:, :rank] if keep_constant else _fix_signs(u[:, :rank]))
        sv_list.append(s)
        if verbose:
            disc = s[rank] if rank < s.size else 0.0
            print(f"hosvd mode {n}: kept {rank}/{s.size}, largest discarded sv "
                  f"{disc:.3g} (rel {disc / s[0] if s[0] else 0.0:.3g})", file=sys.stderr)
    core = T
    order = sorted(range(n_params), key=lambda n: U_list[n].shape[1] / T.shape[n])
    for n in order:  # contract the most reducing modes first
        core = _mode_product(core, U_list[n].T, n)
    return np.ascontiguousarray(core), U_list, sv_list


def approx_tensor(core, factors):
    """``core x_1 F_1 ... x_K F_K`` for the first ``len(factors)`` modes."""
    out = core
    for n, F in enumerate(factors):
        out = _mode_product(out, np.asarray(F), n)
    return out


# ---------------------------------------------------------------------- hull (SN/NN)
def _sn_basis(U, sn_tol=_SN_TOL):
    """Orthonormal B (M x r') spanning span(U) (+ the constant if missing) and
    c = B^T 1 (so B c ~= 1)."""
    M = U.shape[0]
    ones = np.ones(M)
    e = ones - U @ (U.T @ ones)
    if np.max(np.abs(e)) <= sn_tol:
        B = U
    else:
        e = e - U @ (U.T @ e)  # re-orthogonalise
        B = np.column_stack([U, e / np.linalg.norm(e)])
    return B, B.T @ ones


def _snnn(B, c):
    """TPtool-style SNNN: SN basis change, then W = Usn (d 11^T + c I)."""
    n = B.shape[1]
    if n == 1:
        return np.ones((B.shape[0], 1))
    j = int(np.argmax(np.abs(c)))
    Usn = B.copy()
    # column j := B c - sum_{k != j} B_k  (= 1 - sum of the others, inside span(B))
    Usn[:, j] = B @ c - (B.sum(axis=1) - B[:, j])
    rs = Usn.sum(axis=1)  # ~= 1
    umin = min(float(Usn.min()), 0.0)
    umax = max(float(Usn.max()), 2.0 / n)
    c1 = 1.0 / (1.0 - umin * n)  # in (0, 1]
    c2 = 1.0 / (1.0 - umax * n)  # in [-1, 0)
    cc = c2 if -c2 > c1 else c1
    d = (1.0 - cc) / n
    return cc * Usn + d * rs[:, None]


def _ino(W):
    """Move every facet of the simplex onto the point set: min of each column -> 0."""
    m = W.min(axis=0)
    s = float(m.sum())
    if s <= 0.0 or s >= 1.0 - 1e-12:
        return W
    return (W - np.outer(W.sum(axis=1), m)) / (1.0 - s)


def _clean(W):
    """Clip rounding-level negatives and renormalise rows to sum 1."""
    W = np.maximum(W, 0.0)
    return W / W.sum(axis=1, keepdims=True)


# -------------------------------------------------------------------------- hull CNO
def _whitened_points(B):
    """Points (rows of B, on the hyperplane x.c = 1) in whitened d = r'-1 coordinates."""
    X = B - B.mean(axis=0)
    P, s, _ = np.linalg.svd(X, full_matrices=False)
    d = B.shape[1] - 1
    return P[:, :d] * math.sqrt(B.shape[0])


def _tight_weights(Y, Nn, minors=None):
    """Barycentric weights w.r.t. the tight simplex with outward facet normals ``Nn``
    (r' x d): offsets h_k = max_m n_k.y_m; with lambda > 0, sum_k lambda_k n_k = 0,
    w_k(y) = lambda_k (h_k - n_k.y) / (lambda.h). None if the normals do not bound."""
    r = Nn.shape[0]
    if minors is None:
        minors = _minor_index(r)
    # lambda_k = (-1)^k det(Nn without row k) solves Nn^T lambda = 0
    lam = np.linalg.det(Nn[minors]) * _ALT[:r]
    if lam.sum() < 0:
        lam = -lam
    scale = float(np.prod(np.linalg.norm(Nn, axis=1)))
    if not lam.min() > 1e-9 * scale:
        return None
    G = Y @ Nn.T
    h = G.max(axis=0)
    den = float(lam @ h)
    if not den > 0:
        return None
    return (h - G) * (lam / den)


_ALT = np.array([(-1.0) ** k for k in range(64)])


def _minor_index(r):
    return np.array([[j for j in range(r) if j != k] for k in range(r)])


def _angles_to_normals(theta, d):
    """Unit vectors in R^d from hyperspherical angles (rows of ``theta``, d-1 each)."""
    r = theta.shape[0]
    out = np.ones((r, d))
    sin_prod = np.ones(r)
    for i in range(d - 1):
        out[:, i] = sin_prod * np.cos(theta[:, i])
        sin_prod = sin_prod * np.sin(theta[:, i])
    out[:, d - 1] = sin_prod
    return out


def _normals_to_angles(Nn):
    Nn = Nn / np.linalg.norm(Nn, axis=1, keepdims=True)
    r, d = Nn.shape
    theta = np.zeros((r, d - 1))
    for i in range(d - 1):
        rest = np.linalg.norm(Nn[:, i + 1:], axis=1)
        theta[:, i] = np.arctan2(rest, Nn[:, i])
    if d >= 2:  # last angle carries the sign of the last component
        theta[:, d - 2] = np.arctan2(Nn[:, d - 1], Nn[:, d - 2])
    return theta


def _normals_from_weights(Y, W):
    """Outward facet normals of the simplex whose barycentric coordinates are W."""
    A = np.column_stack([Y, np.ones(Y.shape[0])])
    G = np.linalg.lstsq(A, W, rcond=None)[0]  # w_k(y) = G[:d,k].y + G[d,k]
    return -G[:-1].T.copy()


def _spa_normals(Y):
    """Normals of the simplex through r' points chosen by successive projection."""
    d = Y.shape[1]
    R = np.column_stack([Y, np.ones(Y.shape[0])])
    picked = []
    for _ in range(d + 1):
        k = int(np.argmax(np.einsum("ij,ij->i", R, R)))
        picked.append(k)
        v = R[k] / np.linalg.norm(R[k])
        R = R - np.outer(R @ v, v)
    Pv = np.column_stack([Y[picked], np.ones(d + 1)])
    if np.linalg.cond(Pv) > 1e12:
        return None
    Binv = np.linalg.inv(Pv)  # [y 1] Binv = barycentric coordinates
    return -Binv[:-1].T.copy()


def _regular_normals(d, rng):
    E = np.eye(d + 1) - 1.0 / (d + 1)
    Q = np.linalg.svd(E)[0][:, :d]  # orthonormal basis of 1^perp
    A = E @ Q  # vertex directions of a regular simplex (sum 0)
    Rot = np.linalg.qr(rng.standard_normal((d, d)))[0]
    return A @ Rot


def _closeness(W):
    m = W.max(axis=0)
    return float(-np.sum(np.log(np.maximum(m, 1e-300))))


def _cno(B, c, n_starts=2, n_screen=128, n_reruns=2, maxiter=None, rng=0):
    from scipy.optimize import minimize

    r = B.shape[1]
    W0 = _ino(_snnn(B, c))
    if r <= 2:
        return W0  # the tight interval is exactly normal
    Y = _whitened_points(B)
    d = r - 1
    minors = _minor_index(r)
    rng = np.random.default_rng(rng)

    alt = _ALT[:r]
    Nn = np.empty((r, d))

    def f(x):  # closeness of the tight simplex with facet normals given by angles x
        th = x.reshape(r, d - 1)
        co, sp = np.cos(th), np.cumprod(np.sin(th), axis=1)
        Nn[:, 0] = co[:, 0]
        Nn[:, 1:d - 1] = sp[:, : d - 2] * co[:, 1:]
        Nn[:, d - 1] = sp[:, d - 2]
        lam = np.linalg.det(Nn[minors]) * alt
        if lam[0] < 0:
            lam = -lam
        if not lam.min() > 1e-9:
            return 1e6
        G = Y @ Nn.T
        h = G.max(axis=0)
        m = lam * (h - G.min(axis=0))  # max_m w_k = lam_k (h_k - min_m G_mk) / lam.h
        den = float(lam @ h)
        if not (den > 0 and m.min() > 1e-300 * den):
            return 1e6
        return float(r * math.log(den) - np.log(m).sum())

    # candidate orientations: the INO simplex, a successive-projection simplex and
    # random rotations of a regular simplex (screened cheaply, TPtool uses random starts)
    cands = [_normals_from_weights(Y, W0), _spa_normals(Y)]
    cands += [_regular_normals(d, rng) for _ in range(int(n_screen))]
    xs = [_normals_to_angles(N0).ravel() for N0 in cands if N0 is not None]
    fs = [f(x) for x in xs]
    order = [int(i) for i in np.argsort(fs)][: max(int(n_starts), 1)]
    if 0 not in order:
        order.append(0)  # always refine the INO start too
    best_x, best_f = None, _closeness(W0)
    nx = r * (d - 1)
    maxiter = maxiter or 150 * nx
    for i in order:
        x, fx = xs[i], fs[i]
        if fx >= 1e6:
            continue
        if fx <= 1e-12:  # already normal (every weight reaches 1)
            best_x, best_f = x, fx
            break
        for _ in range(n_reruns):  # local re-runs (Nelder-Mead stalls), as TPtool's cno
            res = minimize(f, x, method="Nelder-Mead",
                           options={"maxiter": maxiter, "xatol": 1e-4, "fatol": 1e-7,
                                    "adaptive": nx > 6})
            if not res.fun < fx - 1e-7:
                break
            x, fx = res.x, float(res.fun)
        if fx < best_f:
            best_x, best_f = x, fx
    if best_x is None:
        return W0
    W = _tight_weights(Y, _angles_to_normals(best_x.reshape(r, d - 1), d), minors)
    return W0 if W is None else W


def convex_hull(U, kind="snnn", rng=0, n_starts=2, sn_tol=_SN_TOL):
    """Convex (polytopic) weighting functions for one mode's basis ``U`` (M x r).

    Returns ``(W, T)``: ``W`` (M x r', r' = r, or r+1 when the constant vector is not
    in span(U)) with ``W >= 0`` and rows summing to 1 (properties (i)-(ii) after (68)),
    and ``T`` (r' x r) with ``U = W T`` (to rounding). The core of (67) must be
    transformed as ``core x_n T`` (TPtool's ``W*V = U``); when r' == r this is
    ``W = U T^{-1}``. ``kind``: ``"snnn"`` (sum-normalised, non-negative, closed form),
    ``"ino"`` (SNNN with every weight reaching 0), ``"cno"`` (INO and close to normal:
    each weight's maximum pushed towards 1; randomised search seeded by ``rng``,
    ``n_starts`` local searches). If the constant is in span(U) only up to ``sn_tol``
    (max-abs residual), no vertex is added and ``U = W T`` holds to that level.
    """
    U = np.asarray(U, dtype=float)
    if U.ndim != 2 or U.shape[0] < 1 or U.shape[1] < 1:
        raise ValueError(f"U must be a non-empty 2-D array, got shape {U.shape}")
    if not np.all(np.isfinite(U)):
        raise ValueError("U contains NaN/inf")
    kind = str(kind).lower()
    if kind not in HULL_KINDS:
        raise ValueError(f"unknown hull kind {kind!r}, expected one of {HULL_KINDS}")
    # orthonormal basis of the same span (accepts non-orthonormal U too)
    Q, s, _ = np.linalg.svd(U, full_matrices=False)
    if s[-1] <= 1e-12 * s[0]:
        raise ValueError("U does not have full column rank")
    B, c = _sn_basis(Q, sn_tol)
    if kind == "snnn":
        W = _snnn(B, c)
    elif kind == "ino":
        W = _ino(_snnn(B, c))
    else:
        W = _cno(B, c, n_starts=n_starts, rng=rng)
    W = _clean(W)
    T = np.linalg.lstsq(W, U, rcond=None)[0]
    return W, T


# ------------------------------------------------------------------------ pipeline
def tp_transform(fun, lower, upper, grid_sizes, hull="cno", sv_tol=1e-10, max_rank=None,
                 progress=None, detect_dependence=True, rng=0, hull_options=None):
    """TP model transformation (65)-(68) of ``fun`` on ``[lower, upper]``.

    ``grid_sizes``: int or one int per parameter (uniform grids; a size-1 grid samples
    the interval midpoint and gets the single weight 1). With ``detect_dependence``
    parameters ``fun`` does not depend on (:func:`find_scheduling_variables`) are
    sampled at one point only. Then :func:`sample`, :func:`hosvd` (``sv_tol``,
    ``max_rank``) and :func:`convex_hull` (``hull`` in ``"snnn"``, ``"ino"``, ``"cno"``;
    extra keywords in ``hull_options``) per mode; ``rng`` seeds the randomised steps
    (the result is deterministic for a fixed seed). Returns a :class:`TPModel`.
    """
    lo, up = check_box(lower, upper)
    N = lo.size
    if np.isscalar(grid_sizes):
        sizes = [grid_sizes] * N
    else:
        sizes = list(np.asarray(grid_sizes).ravel())
        if len(sizes) != N:
            raise ValueError(f"grid_sizes has {len(sizes)} entries but there are {N} parameters")
    if any(int(m) != m or m < 1 for m in sizes):
        raise ValueError(f"grid_sizes must be positive integers, got {sizes}")
    sizes = [int(m) for m in sizes]
    degenerate = [n for n in range(N) if sizes[n] > 1 and lo[n] == up[n]]
    if degenerate:
        raise ValueError(f"grid_sizes > 1 on zero-width interval(s) {degenerate}")
    if str(hull).lower() not in HULL_KINDS:
        raise ValueError(f"unknown hull kind {hull!r}, expected one of {HULL_KINDS}")
    sched = None
    if detect_dependence:
        sched = find_scheduling_variables(fun, lo, up, rng=rng)
        sizes = [m if n in sched else 1 for n, m in enumerate(sizes)]
    grids = [np.linspace(lo[n], up[n], m) if m > 1 else np.array([0.5 * (lo[n] + up[n])])
             for n, m in enumerate(sizes)]
    data = sample(fun, grids, progress=progress)
    return tp_from_tensor(data, lo, up, grids, hull=hull, sv_tol=sv_tol, max_rank=max_rank, rng=rng,
                          hull_options=hull_options, scheduling=sched)[0]


def tp_from_tensor(data, lower, upper, grids, hull="cno", sv_tol=1e-10, max_rank=None, rng=0,
                   hull_options=None, scheduling=None, keep_constant=False):
    """Steps 2-3 of the TP model transformation on a sampled tensor ``data`` (M_1, ..., M_N, rows,
    cols) on ``grids``: :func:`hosvd` (``sv_tol`` a number or one per mode, ``max_rank``) and
    :func:`convex_hull` per mode. Returns ``(TPModel, sv_list)`` (all singular values per mode)."""
    lo, up = check_box(lower, upper)
    N = lo.size
    if str(hull).lower() not in HULL_KINDS:
        raise ValueError(f"unknown hull kind {hull!r}, expected one of {HULL_KINDS}")
    if len(grids) != N or tuple(np.asarray(data).shape[:N]) != tuple(len(g) for g in grids):
        raise ValueError(f"data of shape {np.asarray(data).shape} does not fit grids of sizes "
                         f"{[len(g) for g in grids]}")
    core, U_list, sv_list = hosvd(data, N, sv_tol=sv_tol, max_rank=max_rank, keep_constant=keep_constant)
    mat_shape = np.asarray(data).shape[N:]
    kept = tuple(U.shape[1] for U in U_list)
    disc = tuple(float(s[k]) if k < s.size else 0.0 for s, k in zip(sv_list, kept))
    weights = []
    for n, U in enumerate(U_list):
        W, T = convex_hull(U, kind=hull, rng=rng, **(hull_options or {}))
        core = _mode_product(core, T, n)
        weights.append(W)
    vertices = core.reshape((-1,) + mat_shape)
    tp = TPModel(lower=lo, upper=up, grids=grids, weights=weights, vertices=vertices,
                 kept_ranks=kept, discarded=disc, hull=str(hull).lower(), scheduling=scheduling)
    return tp, sv_list


def truncation_bound(sv_list, kept) -> float:
    """HOSVD truncation bound on the sampled tensor: ||data - approx||_F <= sqrt(sum over modes of
    the discarded sigma^2) (De Lathauwer et al. 2000, property 10)."""
    return float(math.sqrt(sum(float(np.sum(np.asarray(s)[k:] ** 2)) for s, k in zip(sv_list, kept))))
