"""Obstacle detours of the followers, planned beforehand (Section IV): smooth radial bump offsets
added to a follower's reference input r_{j,i} of (30)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..models.validation import as_vector, positive_scalar
from .layouts import N_R, follower_layout_offset
from .plan_utils import _check_keys, _list, _out, _scalar_or_rows, smoothstep


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle in the plane."""
    center: np.ndarray
    radius: float

    @classmethod
    def from_config(cls, cfg, where: str = "obstacle") -> "Obstacle":
        if isinstance(cfg, Obstacle):
            return cfg
        _check_keys(cfg, ["center", "radius"], [], where)
        return cls(as_vector(f"{where}.center", cfg["center"], 2), positive_scalar(f"{where}.radius", cfg["radius"]))


@dataclass(frozen=True)
class _Bump:
    t_a: float          # full strength on [t_a, t_b] (may be -inf / +inf)
    t_b: float
    ramp: float
    vec: np.ndarray     # 2-vector


class Detour:
    """Sum of smooth bumps a_k n_k b_k(t): C2, exactly zero outside [t_a - ramp, t_b + ramp]."""

    def __init__(self, bumps: Sequence[_Bump] = ()):
        self.bumps = list(bumps)

    @property
    def is_zero(self) -> bool:
        return not self.bumps

    def support(self) -> list:
        """[(start, end)] of each bump's support."""
        return [(b.t_a - b.ramp, b.t_b + b.ramp) for b in self.bumps]

    def evaluate(self, t):
        """(o, do/dt, d2o/dt2), each (2,) or (N, 2)."""
        scalar, tt = _scalar_or_rows(t)
        o, do, ddo = (np.zeros((tt.size, 2)) for _ in range(3))
        for b in self.bumps:
            T = b.ramp
            r, r1, r2 = smoothstep((tt - b.t_a + T) / T)
            f, f1, f2 = smoothstep((b.t_b + T - tt) / T)
            o += np.outer(r * f, b.vec)
            do += np.outer((r1 * f - r * f1) / T, b.vec)
            ddo += np.outer((r2 * f - 2.0 * r1 * f1 + r * f2) / T ** 2, b.vec)
        return _out(scalar, o), _out(scalar, do), _out(scalar, ddo)

    def follower_offset(self, t) -> np.ndarray:
        """The detour in the follower layout (28)."""
        return follower_layout_offset(*self.evaluate(t))


def _runs(mask: np.ndarray) -> list:
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(idx[0::2], idx[1::2] - 1))


def plan_detour(path_fn: Callable, obstacles, margin, t_grid, ramp_time=5.0,
                vectorized: bool = False, max_iter: int = 20) -> Detour:
    """Smooth offset that keeps a follower's nominal path (t -> follower layout (28)) out of every
    obstacle disc of radius + margin at the times t_grid (Section IV: planned beforehand).

    Each window where the path comes too close gets a bump: full strength over the window (padded
    by one sample), quintic ramps of ramp_time on either side, along the direction from the
    obstacle centre to the closest point, with the smallest magnitude that restores the distance
    at every sample of the window (radius inflated by the chord sag between samples, so the path
    also clears between samples).  Repeated on the corrected path until clear (max_iter).
    """
    margin = positive_scalar("margin", margin, allow_zero=True)
    ramp_time = positive_scalar("ramp_time", ramp_time)
    t = np.asarray(t_grid, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("t_grid: expected a strictly increasing finite 1-D array of >= 2 times")
    obs = [Obstacle.from_config(o, f"obstacles[{k}]") for k, o in enumerate(_list("obstacles", obstacles))]
    detour = Detour()
    if not obs:
        return detour
    X = np.asarray(path_fn(t) if vectorized else [path_fn(tk) for tk in t], dtype=np.float64)
    if X.shape != (t.size, N_R) or not np.all(np.isfinite(X)):
        raise ValueError(f"path_fn: expected finite follower-layout rows (N, {N_R}), got {X.shape}")
    P, V = X[:, 0:2], X[:, 3:5]
    for _ in range(max_iter):
        o, do, _ = detour.evaluate(t)
        Q, W = P + o, V + do
        clear = True
        step = np.linalg.norm(np.diff(Q, axis=0), axis=1)
        chord = np.maximum(np.concatenate([[0.0], step]), np.concatenate([step, [0.0]]))
        for k, ob in enumerate(obs):
            # a chord of length L between two samples at distance >= sqrt(R^2 + L^2/4) stays >= R
            R = np.sqrt((ob.radius + margin) ** 2 + 0.25 * chord ** 2)
            rel = Q - ob.center
            dist = np.linalg.norm(rel, axis=1)
            for k0, k1 in _runs(dist < R * (1.0 - 1e-12)):
                clear = False
                km = k0 + int(np.argmin(dist[k0:k1 + 1]))
                if dist[km] > 1e-9 * R[km]:
                    n = rel[km] / dist[km]
                else:                                   # through the centre: go left of the motion
                    v = W[km]
                    nv = np.linalg.norm(v)
                    n = np.array([-v[1], v[0]]) / nv if nv > 0 else np.array([1.0, 0.0])
                q = rel[k0:k1 + 1]
                qn = q @ n
                Rw = R[k0:k1 + 1]
                disc = np.maximum(qn * qn - np.einsum("ij,ij->i", q, q) + Rw * Rw, 0.0)
                a = float(np.max(-qn + np.sqrt(disc))) * (1.0 + 1e-9) + 1e-12 * float(Rw.max())
                t_a = t[k0 - 1] if k0 > 0 else -math.inf
                t_b = t[k1 + 1] if k1 < t.size - 1 else math.inf
                detour.bumps.append(_Bump(float(t_a), float(t_b), ramp_time, a * n))
        if clear:
            return detour
    raise ValueError(f"obstacles: no detour found within {max_iter} passes (obstacles too close "
                     "together for this margin?)")

