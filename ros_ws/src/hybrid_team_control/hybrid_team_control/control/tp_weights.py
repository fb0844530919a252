"""The polytopic TP model (68) at run time: S(p) ~= sum_k h_k(p) S_k with the weighting functions
h_k(p) = prod_n w_{n,k_n}(p_n), interpolated piecewise linearly on the stored grids, and its storage
in gain artifacts. Built offline by design/tp_model.py (sampling -> HOSVD -> convex hull); the PDC
law (control/pdc.py) evaluates the weights every control step.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

__all__ = ["TPModel", "check_box", "evaluate_matrix"]


def check_box(lower, upper):
    """The parameter box [lower, upper] as two float vectors; ValueError naming what is wrong."""
    lo = np.atleast_1d(np.asarray(lower, dtype=float))
    up = np.atleast_1d(np.asarray(upper, dtype=float))
    if lo.ndim != 1 or up.ndim != 1:
        raise ValueError("lower/upper bounds must be 1-D sequences")
    if lo.shape != up.shape:
        raise ValueError(f"lower/upper bounds differ in length ({lo.size} vs {up.size})")
    if lo.size == 0:
        raise ValueError("lower/upper bounds are empty (no parameters)")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(up))):
        raise ValueError("lower/upper bounds must be finite")
    bad = np.flatnonzero(lo > up)
    if bad.size:
        raise ValueError(f"lower bound > upper bound for parameter(s) {bad.tolist()}")
    return lo, up


def evaluate_matrix(fun, p, shape=None):
    """fun(p) as a finite 2-D float array (of `shape` if given); ValueError naming p otherwise."""
    try:
        S = np.asarray(fun(p), dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"fun(p) at p={np.asarray(p).tolist()} is not a real array: {exc}") from exc
    if S.ndim != 2:
        raise ValueError(f"fun(p) must return a 2-D array, got shape {S.shape}")
    if shape is not None and S.shape != shape:
        raise ValueError(
            f"fun(p) at p={np.asarray(p).tolist()} has shape {S.shape}, expected {shape}")
    if not np.all(np.isfinite(S)):
        raise ValueError(f"fun(p) returned NaN/inf at p={np.asarray(p).tolist()}")
    return S


# ------------------------------------------------------------------------- TP model
@dataclass(eq=False, repr=False)
class TPModel:
    """Polytopic TP model (68): ``S(p) ~= sum_k h_k(p) S_k``.

    ``weights[n]`` (M_n x r_n) are the discrete weighting functions on ``grids[n]``;
    ``vertices`` (L x rows x cols), ``L = prod r_n``, is ordered lexicographically over
    the modes (last mode fastest), i.e. vertex ``k = (k_1, ..., k_N)`` has weight
    ``h_k(p) = prod_n w_{n,k_n}(p_n)``. ``kept_ranks``: HOSVD ranks; ``discarded``:
    largest discarded singular value per mode (0 if none); ``hull``: hull kind;
    ``scheduling``: parameters the function depends on (None if not analysed).
    """

    lower: np.ndarray
    upper: np.ndarray
    grids: list
    weights: list
    vertices: np.ndarray
    kept_ranks: tuple = ()
    discarded: tuple = ()
    hull: str = "cno"
    scheduling: list | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.lower, self.upper = check_box(self.lower, self.upper)
        self.grids = [np.asarray(g, dtype=float) for g in self.grids]
        self.weights = [np.ascontiguousarray(w, dtype=float) for w in self.weights]
        self.vertices = np.ascontiguousarray(self.vertices, dtype=float)
        N = self.lower.size
        if len(self.grids) != N or len(self.weights) != N:
            raise ValueError(f"need {N} grids and {N} weights tables, got {len(self.grids)} "
                             f"grids and {len(self.weights)} weights tables")
        for n, (g, w) in enumerate(zip(self.grids, self.weights)):
            if w.ndim != 2 or w.shape[0] != g.size:
                raise ValueError(f"weights[{n}] has shape {w.shape}, grid {n} has {g.size} points")
        ranks = tuple(w.shape[1] for w in self.weights)
        if self.vertices.ndim != 3 or self.vertices.shape[0] != int(np.prod(ranks)):
            raise ValueError(f"vertices has shape {self.vertices.shape}, expected "
                             f"({int(np.prod(ranks))}, rows, cols)")
        self.kept_ranks = tuple(int(k) for k in self.kept_ranks) or ranks
        self.discarded = tuple(float(x) for x in self.discarded) or (0.0,) * N
        self.hull = str(self.hull)
        self._precompute()

    # -- run-time tables
    def _precompute(self):
        N = len(self.grids)
        ranks = [w.shape[1] for w in self.weights]
        rmax = max(ranks)
        rows_W, rows_D, offsets = [], [], []
        off = 0
        for w in self.weights:
            Wp = np.zeros((w.shape[0], rmax))
            Wp[:, : w.shape[1]] = w
            Dp = np.zeros_like(Wp)
            Dp[:-1] = np.diff(Wp, axis=0)
            rows_W.append(Wp)
            rows_D.append(Dp)
            offsets.append(off)
            off += w.shape[0]
        c = self._cache
        c["W"] = np.vstack(rows_W)
        c["D"] = np.vstack(rows_D)
        c["offsets"] = offsets
        c["glist"] = [g.tolist() for g in self.grids]
        c["modes"] = np.arange(N)[:, None]
        c["idx"] = np.indices(ranks).reshape(N, -1)
        c["ranks"] = ranks
        c["vflat"] = self.vertices.reshape(self.vertices.shape[0], -1)
        c["gather"] = int(np.prod(ranks)) <= 128

    def __repr__(self):
        return (f"TPModel(grid={tuple(g.size for g in self.grids)}, ranks={self.ranks}, "
                f"L={self.n_vertices}, matrix={self.vertices.shape[1:]}, hull={self.hull!r})")

    def summary(self):
        """Human-readable report: scheduling variables, grids, kept ranks, discarded
        singular values, vertices."""
        lines = [repr(self), f"scheduling variables: {self.scheduling}"]
        for n, g in enumerate(self.grids):
            lines.append(f"  p{n}: [{self.lower[n]:.4g}, {self.upper[n]:.4g}], {g.size} pts, "
                         f"HOSVD rank {self.kept_ranks[n]} (largest discarded sv "
                         f"{self.discarded[n]:.3g}), {self.weights[n].shape[1]} weights")
        return "\n".join(lines)

    @property
    def n_vertices(self):
        return self.vertices.shape[0]

    @property
    def ranks(self):
        """Number of weighting functions per mode (r_n of ``L = prod r_n``)."""
        return tuple(w.shape[1] for w in self.weights)

    def _locate(self, p):
        c = self._cache
        glist = c["glist"]
        if len(p) != len(glist):
            raise ValueError(f"p has {len(p)} entries, the model has {len(glist)} parameters")
        rows, fracs = [], []
        for g, off, x in zip(glist, c["offsets"], p):
            M = len(g)
            if M == 1 or x <= g[0]:
                i, t = 0, 0.0
            elif x >= g[-1]:
                i, t = M - 2, 1.0
            else:
                i = bisect.bisect_right(g, x) - 1
                t = (x - g[i]) / (g[i + 1] - g[i])
            rows.append(off + i)
            fracs.append(t)
        return rows, fracs

    def weights_at(self, p):
        """Convex weights ``h_k(p)`` (L,) of (68): per-mode piecewise-linear
        interpolation of the weighting functions (p clamped to the box), tensor product."""
        p = p.tolist() if isinstance(p, np.ndarray) else list(p)
        if any(x != x for x in p):
            raise ValueError("p contains NaN")
        c = self._cache
        rows, fracs = self._locate(p)
        w = c["W"][rows] + np.array(fracs)[:, None] * c["D"][rows]
        if c["gather"]:
            return w[c["modes"], c["idx"]].prod(axis=0)
        h = w[0, : c["ranks"][0]]
        for n in range(1, len(rows)):
            h = np.multiply.outer(h, w[n, : c["ranks"][n]]).ravel()
        return h

    def evaluate(self, p):
        """``sum_k h_k(p) S_k`` (68)."""
        h = self.weights_at(p)
        return (h @ self._cache["vflat"]).reshape(self.vertices.shape[1:])

    def approximation_error(self, fun, n_points=1000, rng=None):
        """Relative Frobenius error ``||S(p) - sum_k h_k(p) S_k|| / ||S(p)||`` at
        ``n_points`` uniform random points of the box that are not grid points.
        Returns ``dict(max=, mean=, max_abs=)``."""
        rng = np.random.default_rng(rng)
        multi = [(n, g) for n, g in enumerate(self.grids) if g.size > 1]
        rel, ab = [], []
        while len(rel) < int(n_points):
            p = rng.uniform(self.lower, self.upper)
            if multi and all(np.min(np.abs(g - p[n])) < 1e-12 for n, g in multi):
                continue  # a grid point (probability ~0)
            S = evaluate_matrix(fun, p)
            e = float(np.linalg.norm(S - self.evaluate(p)))
            nS = float(np.linalg.norm(S))
            ab.append(e)
            rel.append(e / nS if nS > 0 else e)
        return {"max": float(np.max(rel)), "mean": float(np.mean(rel)),
                "max_abs": float(np.max(ab))}

    # -- storage
    def to_arrays(self):
        """Arrays for ``np.savez``: ``lower``, ``upper``, ``vertices``, ``grid_<n>``,
        ``weights_<n>`` (n = 0..N-1), ``n_params``, ``kept_ranks``, ``discarded``,
        ``hull`` (0-d str), ``scheduling`` (int array, ``[-1]`` if unknown)."""
        N = self.lower.size
        d = {"lower": self.lower.copy(), "upper": self.upper.copy(),
             "vertices": self.vertices.copy(), "n_params": np.array(N),
             "kept_ranks": np.array(self.kept_ranks, dtype=int),
             "discarded": np.array(self.discarded, dtype=float),
             "hull": np.array(self.hull),
             "scheduling": np.array([-1] if self.scheduling is None else self.scheduling,
                                    dtype=int)}
        for n in range(N):
            d[f"grid_{n}"] = self.grids[n].copy()
            d[f"weights_{n}"] = self.weights[n].copy()
        return d

    @classmethod
    def from_artifact(cls, artifact, prefix: str = "tp_"):
        """The TP model stored in a gain artifact's ``tp_*`` arrays (dict or ``np.load`` npz)."""
        return cls.from_arrays({k[len(prefix):]: artifact[k] for k in artifact.keys() if k.startswith(prefix)})

    @classmethod
    def from_arrays(cls, d):
        """Inverse of :meth:`to_arrays` (accepts a dict or an ``np.load`` npz file)."""
        try:
            N = int(d["n_params"])
            sched = [int(x) for x in np.asarray(d["scheduling"]).ravel()]
            return cls(lower=np.asarray(d["lower"]), upper=np.asarray(d["upper"]),
                       grids=[np.asarray(d[f"grid_{n}"]) for n in range(N)],
                       weights=[np.asarray(d[f"weights_{n}"]) for n in range(N)],
                       vertices=np.asarray(d["vertices"]),
                       kept_ranks=tuple(np.asarray(d["kept_ranks"]).tolist()),
                       discarded=tuple(np.asarray(d["discarded"]).tolist()),
                       hull=str(np.asarray(d["hull"])),
                       scheduling=None if sched == [-1] else sched)
        except KeyError as exc:
            raise ValueError(f"TP model arrays lack entry {exc}") from exc
