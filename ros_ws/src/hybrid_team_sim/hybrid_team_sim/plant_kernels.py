"""Compiled (numba) coupling terms of the plant simulator (hybrid_team_sim.plant): the co-channel
coupling sum_k f_{j,k,i}(X_j) X_k with f(X) = gain diag(X) (Section VI, Assumption III.A.3) of
every agent of one role simulated here, in one call per role and step.

The partners' rows are added one after another in partner order, which is what numpy's axis-0
sum of the stacked rows does, so the terms are bit-identical to summing them with numpy.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def coupling(M, known, indptr, indices, gain, first, stop, out):
    """On the channels first:stop, out[i] = gain M[i] * (sum of the known rows M[j], j in
    indices[indptr[i]:indptr[i + 1]], in that order): M holds the states (row i: agent i's own),
    known which rows hold one; out[i] is left as it is (zero) when no partner is known."""
    for i in range(out.shape[0]):
        found = False
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            if known[j]:
                for c in range(first, stop):
                    out[i, c] = out[i, c] + M[j, c] if found else M[j, c]
                found = True
        if found:
            for c in range(first, stop):
                out[i, c] = gain * M[i, c] * out[i, c]


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel once."""
    coupling(np.zeros((2, 6)), np.ones(2, dtype=np.bool_), np.array([0, 1, 2]), np.array([1, 0]), 0.1, 4, 6,
             np.zeros((2, 6)))
