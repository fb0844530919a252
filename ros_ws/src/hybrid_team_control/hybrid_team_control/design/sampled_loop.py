"""The designed PDC loop checked as it runs: discretised by the zero-order hold at the control period
and evaluated at random points of the whole design region (N49).

At each point e the Jacobian A(e) of the nominal error system (not its TP approximation) is taken
on the LMI state, the gain is the PDC sum K(e) = sum_k h_k(p(e)) K_k (69), and the sampled loop is
Phi(e) + Gamma(e) K(e) (lmi_regions.zoh).  Reported: the largest spectral radius and the largest
||.||_P with the certificate's P = W^{-1} (< 1: the frozen sampled loops share one quadratic
Lyapunov function)."""
from __future__ import annotations

import numpy as np

from .lmi_regions import sampled_loop_check
from .tp_sampling import batch_jacobian


def region_points(region, rng, n_points: int) -> list:
    """`n_points` error states drawn uniformly from the region box (scheduled and further
    coordinates), the others at the nominal point."""
    return [region.embed(rng.uniform(region.lower, region.upper)) for _ in range(int(n_points))]


def pdc_gain_at(tp, box, K: np.ndarray, e: np.ndarray) -> np.ndarray:
    """K(e) = sum_k h_k(p) K_k, p the scheduling vector of e (as the run-time PDCLaw computes it)."""
    return np.tensordot(tp.weights_at(box.extract(e)), K, axes=1)


def sampled_region_check(agent, tp, K_full: np.ndarray, W: np.ndarray, keep: np.ndarray, h: float, rng,
                         n_points: int = 1000, points=None, block_fn=None) -> dict:
    """The zero-order-hold PDC loops at `n_points` random region points (or the given `points`),
    on the LMI state `keep` (excluded coordinates are parameters, N21); with `block_fn` (A -> the
    (76)/(78) block) also that block at the same points' Jacobians (`off_vertex`, N51)."""
    pts = region_points(agent.region, rng, n_points) if points is None else list(points)
    ix = np.ix_(keep, keep)
    g = agent.error_system.input_matrix()[keep]
    A_all = batch_jacobian(agent.error_system, np.array(pts))      # the nominal Jacobians (compiled)
    A_list = [A[ix] for A in A_all]
    K_list = [pdc_gain_at(tp, agent.box, K_full, e)[:, keep] for e in pts]
    out = sampled_loop_check(A_list, K_list, g, W, h)
    out["sample_time"] = float(h)
    if block_fn is not None:
        out["off_vertex"] = off_vertex_blocks(A_list, block_fn)
    return out


def off_vertex_blocks(A_list, block_fn) -> dict:
    """The (76)/(78) block with the stored W, Y at the Jacobians A(e) of region points instead of the
    vertices (`block_fn(A) -> block`): where the certificate holds off the vertices (N20 (e), N49)."""
    eig = np.array([float(np.linalg.eigvalsh(0.5 * (B + B.T))[-1]) for B in map(block_fn, A_list)])
    return {"n": int(eig.size), "negative": int(np.sum(eig < 0)), "max_eig": float(eig.max()), "max_eigs": eig}


def tp_model_check(tp, K_full: np.ndarray, A_vertices: np.ndarray, g: np.ndarray, W: np.ndarray,
                   keep: np.ndarray, h: float, rng, n_points: int = 1000) -> dict:
    """The same check on the stored LPV model alone (what `verify-gains` can re-evaluate): the
    vertices, and A(p) = sum_k h_k(p) A_k with K(p) at `n_points` random points of the scheduling box."""
    Ks = K_full[:, :, keep]
    A_list, K_list = list(A_vertices), list(Ks)
    for _ in range(int(n_points)):
        w = tp.weights_at(rng.uniform(tp.lower, tp.upper))
        A_list.append(np.tensordot(w, A_vertices, axes=1))
        K_list.append(np.tensordot(w, Ks, axes=1))
    out = sampled_loop_check(A_list, K_list, g, W, h)
    out["sample_time"] = float(h)
    return out
