"""The offline design of Section V, from a design YAML to versioned gain artifacts.

    sampling (65)-(66) -> TP model transformation (67)-(68) -> model-error bounds (55)
    -> H-infinity LMIs (76) and H2 LMIs (78)-(80) -> certificate re-checked with numpy -> .npz

Agents of the same kind and parameters share one design (decentralized: the LMIs of different
agents are independent). The design YAML is read into design_config.DesignConfig (`load_design`);
the artifact layout is documented in design/gains/README.md.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..models.biped import S5, Biped
from ..models.params import load_biped, load_tractor_trailer
from ..models.tractor_trailer import TractorTrailer
from ..artifact import FORMAT_VERSION as ARTIFACT_FORMAT_VERSION
from ..artifact import artifact_name, load_artifact, write_artifact
from ..control.error_system import N_REF, FollowerErrorSystem, LeaderErrorSystem, default_reference_matrices
from . import lmi, tp_model
from .design_config import AgentConfig, DesignConfig, load_design
from .lmi_regions import PoleRegion, region_max_eig
from .lpv import AgentLPV, SchedulingBox, coupling_bound, estimate_model_error
from .sampled_loop import sampled_region_check, tp_model_check

SAMPLED_POINTS = 1000   # random region points of the sampled-loop check (N49)


def _log(msg: str) -> None:
    print(f"[design] {msg}", file=sys.stderr, flush=True)


@dataclass
class _BoundRegion:
    """The design region for the Assumption IV.1 estimate with Delta F on `indices` only (N20):
    samples are drawn from the whole region, the ratio is ||Delta f~(e)|| / ||e[indices]||."""
    region: SchedulingBox
    indices: np.ndarray

    @property
    def lower(self):
        return self.region.lower

    @property
    def upper(self):
        return self.region.upper

    def embed(self, p):
        return self.region.embed(p)


# ----------------------------------------------------------------------------- agent set-up
@dataclass
class AgentDesign:
    kind: str
    error_system: object
    true_plant: object
    lpv: AgentLPV
    box: SchedulingBox
    region: SchedulingBox  # scheduled + further coordinates that vary: error checks, Delta F
    Qt: np.ndarray
    R: np.ndarray
    D: np.ndarray          # constant bound, N17
    Am: np.ndarray         # constant bound, N17
    e0: np.ndarray         # initial error of the H2 objective (79)
    model_hash: str
    lmi_states: np.ndarray  # error-state coordinates of the LMI state (the rest are parameters, N20)


def build_agent(kind: str, cfg: DesignConfig) -> AgentDesign:
    acfg = cfg.agent(kind)
    A_r, B_r = default_reference_matrices(cfg.reference_rate)
    gain = cfg.coupling.gain
    n_other = acfg.coupled_agents
    w = acfg.weights
    where = f"{cfg.path}: agents.{kind}"
    if kind == "leader":
        nominal, true = TractorTrailer(load_tractor_trailer()), TractorTrailer(load_tractor_trailer(true_plant=True))
        es = LeaderErrorSystem(nominal, A_r, B_r, n_other=n_other)
        Qt = np.diag(np.r_[np.zeros(9), np.asarray(w.Q1, float), np.asarray(w.Q2, float)])
        D = es.disturbance_matrix(np.zeros(15))      # D D^T does not depend on the heading (S8 S8^T = I)
        xb = np.asarray(cfg.coupling.state_bound_leader, float)
        xb[:2] = xb[:2].max()                      # the rotation T mixes the position entries
        Am = np.hstack([coupling_bound(15, slice(9, 15), np.eye(6), xb, gain, 1)] * n_other)
        nominal_e = np.zeros(15)
        e0 = np.zeros(15)
        e0[9:11] = cfg.h2.initial_position_error
        model_hash = nominal.model_hash
    else:
        nominal, true = Biped(load_biped()), Biped(load_biped(true_plant=True))
        es = FollowerErrorSystem(nominal, A_r, B_r, n_other=n_other)
        Qt = np.diag(np.r_[np.zeros(9), np.asarray(w.Q1, float), np.asarray(w.Q2, float), np.zeros(12)])
        D = es.disturbance_matrix()
        pos = np.asarray(cfg.coupling.state_bound_follower_position, float)
        pos[:2] = pos[:2].max()                    # T_R mixes the position entries (N19)
        q_bound = np.abs(nominal.params.standing_posture) + 0.5
        # |V_h| over the region (at least 0.5): the coupling term scales with it (N17)
        vh_bound = np.full(12, 0.5)
        for item in acfg.scheduling + acfg.region:
            i = item.index - 24
            if 0 <= i < 12:
                vh_bound[i] = max(vh_bound[i], abs(item.lower), abs(item.upper))
        S10 = np.eye(27)
        S10[:12, :12] = S5
        Am = np.hstack([coupling_bound(36, slice(9, 36), S10, np.r_[q_bound, pos, vh_bound], gain, 1)] * n_other)
        nominal_e = np.zeros(36)
        e0 = np.zeros(36)
        e0[21:23] = cfg.h2.initial_position_error
        model_hash = nominal.model_hash
    box = SchedulingBox.from_items(acfg.scheduling, nominal_e, f"{where}.scheduling")
    region = SchedulingBox.from_items(acfg.scheduling + acfg.region, nominal_e, f"{where}.region")
    keep = np.array([i for i in range(es.n) if i not in set(acfg.lmi_exclude)], dtype=int)
    return AgentDesign(kind, es, true, AgentLPV(es, coupling_gain=gain), box, region, Qt,
                       np.diag(np.asarray(w.R, float)), D, Am, e0, model_hash, keep)


# ----------------------------------------------------------------------------- the pipeline
@dataclass
class _TPStage:
    """The TP model (67)-(68) of one agent type, its approximation errors and its time."""
    tp: object
    err: dict              # off-grid points of the scheduling box
    err_region: dict       # the whole region (unscheduled coordinates varying too)
    seconds: float         # sampling + TP model transformation


@dataclass
class _LMIData:
    """What the H-inf (76) and H2 (78)-(80) LMIs of one agent type share, on the LMI state (N20)."""
    A: np.ndarray          # (L, n_l, n_l) vertices
    D: np.ndarray          # (L, n_l, nv) D_c at every vertex
    Am: np.ndarray         # (L, n_l, nx) Am_c at every vertex
    D_c: np.ndarray        # constant bound, N17
    Am_c: np.ndarray       # constant bound, N17
    g: np.ndarray
    Qt: np.ndarray
    e0: np.ndarray
    dF: np.ndarray         # Assumption IV.1 bound Delta F
    deps: float            # Assumption IV.1 bound Delta eps
    dF_coords: np.ndarray  # coordinates Delta F acts on
    rho: float
    E: np.ndarray | None   # lemma rows (None: the 2I of (76) as printed)
    w_min: dict            # {kind: w_min}: W >= w_min I (gain bound, N21)
    keep: np.ndarray       # the LMI state's error coordinates
    n_full: int            # size of the whole error state
    region: PoleRegion | None = None   # closed-loop pole region (N49)


def design_agent(agent: AgentDesign, cfg: DesignConfig, kinds=("hinf", "h2"), rng=None, progress=_log) -> dict:
    """Sampling -> TP -> bounds -> LMIs for one agent type; returns {kind: artifact arrays}."""
    rng = rng if rng is not None else np.random.default_rng(0)
    tps = _tp_stage(agent, cfg, rng, progress)
    data = _lmi_data(agent, cfg, tps.tp.vertices, rng, progress)
    out = {}
    for kind in kinds:
        t1 = time.perf_counter()
        res = _solve_lmis(agent, cfg, kind, data, progress)
        t_lmi = time.perf_counter() - t1
        cert = res.certificate
        progress(f"{agent.kind}: {kind} certified with {res.solver}: max vertex eigenvalue "
                 f"{cert.max_block_eig:.3e}, min eig W {cert.min_eig_W:.3e}  [{t_lmi:.1f} s]")
        sampled = _sampled_stage(agent, kind, res, data, tps, rng, progress)
        out[kind] = _artifact_arrays(agent, cfg, kind, res, t_lmi, data, tps, sampled)
    return out


def _sampled_stage(agent: AgentDesign, kind: str, res, data: _LMIData, tps: _TPStage, rng, progress) -> dict | None:
    """The designed loop discretised by the zero-order hold at the region's sample time, at random
    points of the whole region (N49): the decay rate's image |z| < exp(-alpha h) is checked on every
    sampled loop; InfeasibleDesign if one of them is not even stable."""
    reg = data.region
    if reg is None or reg.sample_time is None:
        return None
    t0 = time.perf_counter()
    K = _expand_gains(res.K, data.keep, data.n_full)
    Rt = agent.R + data.deps ** 2 * np.eye(agent.R.shape[0])
    Y0 = res.Y[0]                       # Y_k = Y* at every vertex (N18); the PDC sum is the same Y
    if kind == "hinf":
        fn = lambda A: lmi.hinf_lmi_blocks(res.W, Y0, A, data.D_c, data.Am_c, data.g, data.Qt, Rt, data.dF, data.rho, data.E)
    else:
        fn = lambda A: lmi.h2_lmi_blocks(res.W, Y0, A, data.g, data.Qt, Rt, data.dF, data.E)
    chk = sampled_region_check(agent, tps.tp, K, res.W, data.keep, reg.sample_time, rng, n_points=SAMPLED_POINTS,
                               block_fn=fn)
    z_max = math.exp(-reg.min_decay * reg.sample_time)
    n_decay = int(np.sum(chk["spectral_radius"] < z_max))
    n_lyap = int(np.sum(chk["P_norm"] < 1.0))
    progress(f"{agent.kind}: {kind} loop with a {1 / reg.sample_time:g} Hz zero-order hold at {chk['n']} random "
             f"region points: max spectral radius {chk['max_spectral_radius']:.6f} (decay-rate image "
             f"exp(-alpha h) = {z_max:.6f}: {n_decay}/{chk['n']} inside), ||Phi + Gamma K||_P < 1 at "
             f"{n_lyap}/{chk['n']} (max {chk['max_P_norm']:.6f})  [{time.perf_counter() - t0:.1f} s]")
    if not chk["max_spectral_radius"] < 1.0:
        bad = int(np.sum(chk["spectral_radius"] >= 1.0))
        raise lmi.InfeasibleDesign(
            f"{agent.kind} {kind}: the zero-order-hold loop at {1 / reg.sample_time:g} Hz is unstable at {bad} of "
            f"{chk['n']} region points (spectral radius up to {chk['max_spectral_radius']:.6f}): choose a smaller "
            f"disk or region (pole_region, N49)", block="sampled loop", kind=kind)
    chk.update(decay_image=z_max, inside_decay=n_decay, inside_lyapunov=n_lyap)
    off = chk["off_vertex"]
    progress(f"{agent.kind}: {kind} {'(76)' if kind == 'hinf' else '(78)'} block with the stored W, Y at the "
             f"Jacobians of the same region points: negative at {off['negative']}/{off['n']} (max eigenvalue "
             f"{off['max_eig']:+.3e})")
    return chk


def _tp_stage(agent: AgentDesign, cfg: DesignConfig, rng, progress) -> _TPStage:
    """Sampling A = d f~/d e over the scheduling box (65)-(66), the TP model transformation
    (67)-(68) and its approximation errors (issue 15 item 2, design/tp_sampling.py): each axis is
    tested for linearity (affine: 2 points exact; nonlinear: its `points`), A is sampled by the
    compiled batched Jacobian, the HOSVD (tp.sv_tol, or the axis' sv_tol) and the hull are taken on
    the LMI state's block of A (N21), and the errors are measured on 1000 random points of the box
    and of the whole region (all of A and the LMI block)."""
    from . import tp_sampling
    box = agent.box
    acfg, tpc = cfg.agent(agent.kind), cfg.tp
    opts = [(it.linearity, it.points, it.sv_tol) for it in acfg.scheduling]
    t0 = time.perf_counter()
    progress(f"{agent.kind}: linearity test per axis, sampling A = d f~/d e over {box.names} and TP model "
             f"transformation (HOSVD sv_tol {tpc.sv_tol:g} unless set per axis, hull {tpc.hull}) ...")
    tp, rep = tp_sampling.build_tp(agent.error_system, box, agent.region, agent.lmi_states, opts,
                                   hull=tpc.hull, sv_tol=tpc.sv_tol, max_rank=tpc.max_rank, rng=0,
                                   progress=tp_model.print_progress(f"{agent.kind} sampling"))
    t_tp = time.perf_counter() - t0
    for ax in rep["axes"]:
        progress(f"{agent.kind}:   {ax['name']}: {ax['kind']} (deviation from the chord {ax['deviation']:.1e}), "
                 f"{ax['points']} points, HOSVD rank kept {ax['kept']}/{ax['total']}, largest discarded "
                 f"sv {ax['discarded_rel']:.2e} (relative), {tp.ranks[rep['axes'].index(ax)]} weights")
    E = np.array([box.embed(rng.uniform(box.lower, box.upper)) for _ in range(1000)])
    err = dict(tp_sampling.relative_errors(agent.error_system, tp, box, E, agent.lmi_states), tp_report=rep)
    err_region = region_approximation_error(agent, tp, rng, n_points=1000)
    progress(f"{agent.kind}: TP model with L = {tp.n_vertices} vertices (ranks {tp.ranks}) from {rep['samples']} "
             f"samples; on the grid: HOSVD bound {rep['hosvd_bound_rel']:.2e}, error {rep['grid_error_rel']:.2e} "
             f"(relative, LMI block)  [{t_tp:.1f} s]")
    progress(f"{agent.kind}: relative error on 1000 random points of the box: max {err['max']:.2e} mean "
             f"{err['mean']:.2e} (LMI block {err['lmi_max']:.2e} / {err['lmi_mean']:.2e}); of the whole region: "
             f"max {err_region['max']:.2e} mean {err_region['mean']:.2e} (LMI block {err_region['lmi_max']:.2e} / "
             f"{err_region['lmi_mean']:.2e})  [{time.perf_counter() - t0:.1f} s]")
    return _TPStage(tp, err, err_region, t_tp)


def _model_error_bounds(agent: AgentDesign, acfg: AgentConfig, rng, progress) -> tuple:
    """Assumption IV.1 bounds (Delta F, Delta eps, the coordinates Delta F acts on), estimated from
    the nominal-vs-true difference or zero (nominal design)."""
    if acfg.model_error == "estimate":
        coords = acfg.model_error_coordinates
        where = agent.region if coords is None else _BoundRegion(agent.region, np.asarray(coords, int))
        bounds = estimate_model_error(agent.error_system, agent.true_plant, where, rng, n_samples=200)
        dF, deps = bounds["delta_F"], bounds["delta_eps"]
        dF_coords = np.asarray(bounds["selected"], int)
        progress(f"{agent.kind}: Assumption IV.1 bounds: ||Delta F|| = {bounds['delta']:.3g} on "
                 f"coordinates {bounds['selected']}, Delta eps = {deps:.3g}")
    else:
        n = agent.error_system.n
        dF, deps = np.zeros((n, n)), 0.0
        dF_coords = np.zeros(0, int)
        progress(f"{agent.kind}: model_error: zero -> nominal design (Delta F = 0, Delta eps = 0)")
    return dF, deps, dF_coords


def _gain_bound(agent: AgentDesign, acfg: AgentConfig, deps: float, progress, kind: str) -> float:
    """w_min of W >= w_min I from the agent type's max_gain for design `kind` (0: no bound)."""
    # ||K_k|| = ||Rt^-1 g^T W^-1|| <= ||Rt^-1|| / lambda_min(W), Rt = R + deps^2 I (||g|| = 1):
    # W >= w_min I bounds the gain (N21; Rt rather than R, N20)
    mg = acfg.max_gain.get(kind) if isinstance(acfg.max_gain, dict) else acfg.max_gain
    rt_min = float(np.linalg.eigvalsh(agent.R + deps ** 2 * np.eye(agent.R.shape[0])).min())
    w_min = 0.0 if mg is None else float(1.0 / (rt_min * float(mg)))
    if w_min:
        progress(f"{agent.kind}: {kind}: gain bound ||K|| <= {float(mg):g} -> W >= {w_min:.4g} I")
    return w_min


def _lmi_data(agent: AgentDesign, cfg: DesignConfig, A: np.ndarray, rng, progress) -> _LMIData:
    """Model-error bounds, then everything restricted to the LMI state (N20): excluded coordinates
    only schedule the vertex matrices A (L, n, n)."""
    acfg = cfg.agent(agent.kind)
    L = A.shape[0]
    dF, deps, dF_coords = _model_error_bounds(agent, acfg, rng, progress)
    keep, n_full = agent.lmi_states, agent.error_system.n
    ix = np.ix_(keep, keep)
    if keep.size < n_full:
        progress(f"{agent.kind}: LMI state = {keep.size} of {n_full} error coordinates "
                 f"(excluded {sorted(set(range(n_full)) - set(keep.tolist()))}: scheduling parameters)")
    A = np.ascontiguousarray(A[:, keep][:, :, keep])
    g = agent.error_system.input_matrix()[keep]
    D_c, Am_c = agent.D[keep], agent.Am[keep]
    rho = cfg.rho
    E = g if acfg.lemma_rows == "matched" else None
    w_min = {k: _gain_bound(agent, acfg, deps, progress, k) for k in ("hinf", "h2")}
    if acfg.pole_region is not None:
        progress(f"{agent.kind}: pole region of every vertex loop: {acfg.pole_region.describe()} (N49)")
    return _LMIData(A=A, D=np.broadcast_to(D_c, (L,) + D_c.shape), Am=np.broadcast_to(Am_c, (L,) + Am_c.shape),
                    D_c=D_c, Am_c=Am_c, g=g, Qt=agent.Qt[ix], e0=agent.e0[keep], dF=dF[ix], deps=deps,
                    dF_coords=dF_coords, rho=rho, E=E, w_min=w_min, keep=keep, n_full=n_full,
                    region=acfg.pole_region)


def _solve_lmis(agent: AgentDesign, cfg: DesignConfig, kind: str, data: _LMIData, progress):
    """The H-infinity (76) or H2 (78)-(80) LMIs of one agent type, certified (lmi.py)."""
    progress(f"{agent.kind}: solving the {'H-infinity (76)' if kind == 'hinf' else 'H2 (78)-(80)'} LMIs "
             f"with {cfg.solver} ...")
    # cutting planes (lmi.py): solve on a few vertices, add the most violated, certify all L
    cp = cfg.cutting_planes.solver_options()
    if kind == "hinf":
        return lmi.synthesize_hinf(data.A, data.D, data.Am, data.g, data.Qt, agent.R, data.dF, data.deps,
                                   data.rho, solver=cfg.solver, margin=cfg.margin,
                                   lemma_rows=data.E, w_min=data.w_min[kind], pole_region=data.region,
                                   w_max=_w_max(agent, cfg, kind, progress), w_blocks=_w_blocks(agent, cfg, data), **cp)
    return lmi.synthesize_h2(data.A, data.g, data.Qt, agent.R, data.dF, data.deps, data.e0, solver=cfg.solver,
                             margin=cfg.margin, lemma_rows=data.E, w_min=data.w_min[kind], pole_region=data.region,
                             w_max=_w_max(agent, cfg, kind, progress), w_blocks=_w_blocks(agent, cfg, data), **cp)


def _w_blocks(agent: AgentDesign, cfg: DesignConfig, data: _LMIData) -> np.ndarray | None:
    """Block labels of W on the LMI state with `decouple_reference` (N52): 0 on the reference-model
    states X_r, 1 on the errors; None without it."""
    if not cfg.agent(agent.kind).decouple_reference:
        return None
    return (data.keep >= N_REF).astype(int)


def _w_max(agent: AgentDesign, cfg: DesignConfig, kind: str, progress) -> float | None:
    """The agent type's W <= w_max I bound for this design kind (N51), or None."""
    w = (cfg.agent(agent.kind).w_max or {}).get(kind)
    if w is not None:
        progress(f"{agent.kind}: {kind}: W <= {w:g} I (a floor on the PDC gains, N51)")
    return w


def _artifact_arrays(agent: AgentDesign, cfg: DesignConfig, kind: str, res, t_lmi: float, data: _LMIData,
                     tps: _TPStage, sampled: dict | None = None) -> dict:
    """The gain artifact of one design (layout: design/gains/README.md)."""
    cert, box, err, err_region = res.certificate, agent.box, tps.err, tps.err_region
    acfg = cfg.agent(agent.kind)
    arrays = {
        "format_version": np.array(ARTIFACT_FORMAT_VERSION), "agent_type": np.array(agent.kind),
        "design_kind": np.array(kind), "model_hash": np.array(agent.model_hash),
        "K": _expand_gains(res.K, data.keep, data.n_full), "Y": res.Y, "W": res.W,
        "lmi_states": data.keep, "w_min": np.array(data.w_min[kind]),
        "rho": np.array(data.rho if kind == "hinf" else np.inf),
        "vertices_A": data.A, "D": data.D_c, "Am": data.Am_c, "g": data.g, "Qt": data.Qt, "R": agent.R,
        "delta_F": data.dF, "delta_eps": np.array(data.deps), "margin": np.array(cfg.margin),
        "lemma_rows": np.eye(data.g.shape[0]) if data.E is None else data.E,
        "model_error": np.array(acfg.model_error), "delta_F_coordinates": data.dF_coords,
        "vertices_imposed": np.asarray(res.vertices_used, int),
        "e0": data.e0, "lambda_h2": np.array(res.lambda_ if kind == "h2" and res.lambda_ is not None else np.nan),
        "cert_max_eig": np.asarray(cert.max_eig), "cert_min_eig_W": np.array(cert.min_eig_W),
        "sched_indices": box.indices, "sched_minus": box.minus, "sched_names": np.array(box.names),
        "approx_error_max": np.array(err["max"]), "approx_error_mean": np.array(err["mean"]),
        "region_error_max": np.array(err_region["max"]), "region_error_mean": np.array(err_region["mean"]),
        "solver": np.array(res.solver), "formulation": np.array(res.formulation),
        "w_max": np.array(np.nan if (acfg.w_max or {}).get(kind) is None else acfg.w_max[kind]),
        "decouple_reference": np.array(acfg.decouple_reference),
        "time_tp_s": np.array(tps.seconds), "time_lmi_s": np.array(t_lmi),
        "config_yaml": np.array(cfg.text), "versions": np.array(json.dumps(_versions())),
        "created": np.array(_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")),
    }
    arrays.update({f"tp_{k}": v for k, v in tps.tp.to_arrays().items()})
    if data.region is not None:       # N49: the region, its certificate and the sampled-loop check
        arrays["pole_region"] = data.region.to_array()
        arrays["cert_region_max_eig"] = np.asarray(cert.region_max_eig if cert.region_max_eig is not None
                                                   else np.full(data.A.shape[0], -np.inf))
    if sampled is not None:
        # [points, h, max spectral radius, max ||.||_P, points inside exp(-alpha h), points with ||.||_P < 1]
        arrays["sampled_check"] = np.array([sampled["n"], sampled["sample_time"], sampled["max_spectral_radius"],
                                            sampled["max_P_norm"], sampled["inside_decay"],
                                            sampled["inside_lyapunov"]], float)
        off = sampled["off_vertex"]     # [points, points where the block is negative, its max eigenvalue]
        arrays["off_vertex_check"] = np.array([off["n"], off["negative"], off["max_eig"]], float)
    return arrays


def _expand_gains(K: np.ndarray, keep: np.ndarray, n: int) -> np.ndarray:
    """K_k on the LMI state -> K_k on the whole error state (zero columns for parameters, N20)."""
    out = np.zeros(K.shape[:2] + (n,))
    out[:, :, keep] = K
    return out


def region_approximation_error(agent: AgentDesign, tp, rng, n_points: int = 1000) -> dict:
    """||A(e) - sum_k h_k(e) A_k|| / ||A(e)|| at random points of the whole region (scheduled and
    unscheduled coordinates random), h from the scheduled coordinates only, as at run time: max /
    mean over all of A and (lmi_max / lmi_mean) on the LMI state's block (batched Jacobians)."""
    from . import tp_sampling
    reg = agent.region
    E = np.array([reg.embed(rng.uniform(reg.lower, reg.upper)) for _ in range(n_points)])
    return tp_sampling.relative_errors(agent.error_system, tp, agent.box, E, agent.lmi_states)


def _versions() -> dict:
    import cvxpy
    import pinocchio
    import scipy
    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "cvxpy": cvxpy.__version__, "pinocchio": pinocchio.__version__}


def _design_one(path: str, agent_type: str, kinds: tuple) -> dict:
    """One agent type's designs, in a worker process (progress to stderr, prefixed by the kind)."""
    cfg = load_design(path)
    return design_agent(build_agent(agent_type, cfg), cfg, kinds, progress=_log)


def _design_all(path, cfg, agent_types, kinds, progress, jobs: int) -> dict:
    """{agent_type: {kind: arrays}}: agent types in parallel processes when `jobs` > 1 (their LMIs are
    independent, decentralized design), else one after the other in this process."""
    if jobs > 1 and len(agent_types) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        progress(f"designing {', '.join(agent_types)} in {jobs} processes")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {t: pool.submit(_design_one, str(path), t, tuple(kinds)) for t in agent_types}
            return {t: f.result() for t, f in futures.items()}
    return {t: design_agent(build_agent(t, cfg), cfg, kinds, progress=progress) for t in agent_types}


def design_jobs(agent_types, progress) -> int:
    """Worker processes for a design: one per agent type up to the cores (HYBRID_TEAM_DESIGN_JOBS
    overrides; a custom progress callback keeps the design in this process)."""
    env = os.environ.get("HYBRID_TEAM_DESIGN_JOBS")
    if env is not None:
        if not env.isdigit() or int(env) < 1:
            raise ValueError(f"HYBRID_TEAM_DESIGN_JOBS={env!r}: expected an integer >= 1")
        return int(env)
    if progress is not _log:
        return 1
    return max(1, min(len(agent_types), os.cpu_count() or 1))


def run_design(path: str | Path, out_dir: str | Path, agent_types=None, kinds=("hinf", "h2"),
               progress=_log) -> dict:
    cfg = load_design(path)
    out_dir = Path(out_dir)
    agent_types = list(agent_types or cfg.agent_types)
    summary = {}
    t0 = time.perf_counter()
    designs = _design_all(path, cfg, agent_types, kinds, progress, design_jobs(agent_types, progress))
    for agent_type in agent_types:
        for kind, arrays in designs[agent_type].items():
            p = out_dir / artifact_name(agent_type, kind)
            write_artifact(p, arrays)
            summary[f"{agent_type}_{kind}"] = {
                "file": str(p), "vertices": int(arrays["K"].shape[0]),
                "max_vertex_eig": float(np.max(arrays["cert_max_eig"])),
                "min_eig_W": float(arrays["cert_min_eig_W"]),
                "approx_error_max": float(arrays["approx_error_max"]),
                "time_tp_s": float(arrays["time_tp_s"]), "time_lmi_s": float(arrays["time_lmi_s"])}
    summary["total_s"] = time.perf_counter() - t0
    progress(f"done in {summary['total_s']:.1f} s -> {out_dir}")
    return summary


# ----------------------------------------------------------------------------- verification
def _verify_region(a, keep: np.ndarray, path) -> dict:
    """The pole-region blocks (N49) at every stored vertex, and the zero-order-hold loop of the stored
    LPV model at its vertices and 1000 random scheduling points (fixed seed)."""
    try:
        reg = PoleRegion.from_array(a["pole_region"])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    W, Y, A, g = a["W"], a["Y"], a["vertices_A"], a["g"]
    eig = region_max_eig(reg, W, Y, A, g)
    out = {"region": reg.describe(), "max_eig": None if eig is None else eig.tolist(), "ok": True}
    if eig is not None:
        out["ok"] = bool(np.max(eig) < 0)
    if reg.sample_time is not None:
        tp = tp_model.TPModel.from_artifact(a)
        chk = tp_model_check(tp, a["K"], A, g, W, keep, reg.sample_time, np.random.default_rng(0))
        out["sampled"] = {k: chk[k] for k in ("n", "sample_time", "max_spectral_radius", "max_P_norm")}
        out["sampled"]["decay_image"] = z_max = math.exp(-reg.min_decay * reg.sample_time)
        # on the LPV model the certificate covers, every sampled loop must contract ||.||_P and have
        # its poles inside the decay rate's image
        out["ok"] = out["ok"] and chk["max_P_norm"] < 1.0 and chk["max_spectral_radius"] < z_max
    return out


XR_TILDE = (21, 22, 23)       # X~_R of the follower error state e_j (44)


def verify_artifact(path: str | Path, position_gain: float | None = None) -> dict:
    """Re-evaluate the stored certificate from the stored arrays alone (numpy eigenvalues).

    A follower artifact is also re-evaluated for the loop with the gait's position correction
    (N29): it walks the body at xdot_d - k_x (X_R - X_d), which adds -k_x on the X~_R diagonal of
    every vertex matrix A_k (the velocity state being V_h - V_hd); k_x = `position_gain`
    (default: GaitParams().position_gain; 0 skips it). Both must hold for "ok"."""
    a = load_artifact(path)
    kind = str(a["design_kind"])
    A, W, Y = a["vertices_A"], a["W"], a["Y"]
    L = A.shape[0]
    D = np.broadcast_to(a["D"], (L,) + a["D"].shape)
    Am = np.broadcast_to(a["Am"], (L,) + a["Am"].shape)
    rho = float(a["rho"]) if kind == "hinf" else None
    Rt = a["R"] + float(a["delta_eps"]) ** 2 * np.eye(a["R"].shape[0])
    E = a["lemma_rows"] if "lemma_rows" in a else None
    keep = a["lmi_states"] if "lmi_states" in a else np.arange(W.shape[0])

    def max_eigs(A):
        out = []
        for k in range(L):
            if kind == "hinf":
                blk = lmi.hinf_lmi_blocks(W, Y[k], A[k], D[k], Am[k], a["g"], a["Qt"], Rt, a["delta_F"], rho, E)
            else:
                blk = lmi.h2_lmi_blocks(W, Y[k], A[k], a["g"], a["Qt"], Rt, a["delta_F"], E)
            out.append(float(np.linalg.eigvalsh(0.5 * (blk + blk.T)).max()))
        return out
    max_eig = max_eigs(A)
    min_w = float(np.linalg.eigvalsh(0.5 * (W + W.T)).min())
    K = a["K"]
    others = np.setdiff1d(np.arange(K.shape[2]), keep)
    gains_ok = (all(np.allclose(K[k][:, keep], Y[k] @ np.linalg.inv(W), rtol=1e-6, atol=1e-9) for k in range(L))
                and not np.any(K[:, :, others]))
    max_w = float(np.linalg.eigvalsh(0.5 * (W + W.T)).max())
    w_max = float(a["w_max"]) if "w_max" in a else float("nan")
    w_max_ok = bool(np.isnan(w_max) or max_w < w_max)          # W <= w_max I (N51)
    ok = bool(max(max_eig) < 0 and min_w > 0 and gains_ok and w_max_ok)
    rep = {"kind": kind, "agent_type": str(a["agent_type"]), "max_eig": max_eig, "min_eig_W": min_w,
           "max_eig_W": max_w, "w_max": w_max, "gains_match": gains_ok}
    if "pole_region" in a:
        rep["pole_region"] = _verify_region(a, keep, path)
        ok = ok and rep["pole_region"]["ok"]
    if rep["agent_type"] == "follower":
        if position_gain is None:
            from ..control.gait_params import GaitParams
            position_gain = GaitParams().position_gain
        if position_gain and all(i in keep for i in XR_TILDE):
            sel = np.zeros(len(keep))
            sel[[list(keep).index(i) for i in XR_TILDE]] = 1.0
            corrected = max_eigs(A - float(position_gain) * np.diag(sel))
            rep["position_correction"] = {"gain": float(position_gain), "max_eig": corrected}
            ok = ok and max(corrected) < 0
    rep["ok"] = ok
    return rep
