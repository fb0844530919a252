"""Synthetic, physically shaped vertex sets of model (70) for the LMI tests and benchmarks
(``bench/design_lmi.py``).  Re-exported by :mod:`.lmi`."""
from __future__ import annotations

import math

import numpy as np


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
