"""Metrics of a recorded run (Section VI of the paper; issue 6 "Metrics").

Everything here is computed from the recorded arrays of a `RunData` (the MCAP, not in-memory
simulator state).  The first part is pure numpy on (t, x) arrays; `compute_metrics` maps a run onto
it and `compare_runs` puts an H-infinity and an H2 run side by side.

Conventions
-----------
* Times are the recorded simulated times; every integral is the trapezoidal rule on the samples as
  they are (nonuniform grids are fine); a window [t0, t1] is cut with linearly interpolated end
  points, so integrals over windows do not depend on where the samples fall.
* A "vector" signal is (N, k); a "scalar" signal is (N,).  Norms are Euclidean per sample.
* Windows are (t0, t1) in seconds; windows outside the run are clipped to it, and a metric whose
  window holds no sample is reported as unavailable (None) with the reason, never as 0.
* Heading errors are wrapped to [-pi, pi).
"""
from __future__ import annotations

import contextvars
import copy
import math
from typing import Iterable, Mapping

import numpy as np

# ----------------------------------------------------------------------------- configuration
DEFAULT_CONFIG = {
    "band_m": 0.1,                  # transient band on the planar position error [m]
    "step_window": [60.0, 70.0],    # step-load window [s]: the load acts 60-65 s, recovery to 70 s
    "baseline_span_s": 0.5,         # baseline = mean position error over [t0 - span, t0)
    "exclude_step_window": True,    # leave the step window out of transient and steady-state stats
    "steady_window": None,          # [t0, t1] for the steady-state stats; None: transient -> end
    "steady_start_s": None,         # lower bound of the steady-state window (with steady_window None)
    "attenuation_window": None,     # [t0, t_f] of (53); None: the whole recorded run
    "include_reference_input": True,  # v~ = [r; v] of (45): the reference input r is part of it
    "coupling_source": "auto",      # "states" | "injected" | "auto" (states when all recorded)
    "coupling_graph": None,         # {agent_id: [coupled agent ids]}; None: Assumption III.A.3
    "reference_rate": 10.0,         # A_r = -rate I, B_r = rate I (fallback estimate of r only)
    "hitch_length": None,           # tractor-trailer d [m]; None: the package's nominal parameters
}


def resolve_config(config: Mapping | None = None) -> dict:
    """DEFAULT_CONFIG updated with `config`; an unknown key is a ValueError naming it."""
    cfg = copy.deepcopy(DEFAULT_CONFIG)
    for key, value in (config or {}).items():
        if key not in DEFAULT_CONFIG:
            raise ValueError(f"metrics config: unknown key '{key}' (known: {', '.join(DEFAULT_CONFIG)})")
        cfg[key] = value
    for key in ("step_window", "steady_window", "attenuation_window"):
        w = cfg[key]
        if w is not None:
            w = [float(w[0]), float(w[1])]
            if not w[1] > w[0]:
                raise ValueError(f"metrics config: {key}: expected [t0, t1] with t1 > t0, got {w}")
            cfg[key] = w
    if not float(cfg["band_m"]) > 0:
        raise ValueError(f"metrics config: band_m: expected > 0, got {cfg['band_m']}")
    if cfg["coupling_source"] not in ("states", "injected", "auto"):
        raise ValueError(f"metrics config: coupling_source: expected states, injected or auto, "
                         f"got {cfg['coupling_source']!r}")
    return cfg


# ----------------------------------------------------------------------------- numerics
def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


def _t(t) -> np.ndarray:
    return np.asarray(t, dtype=float).ravel()


def _sqnorm(x) -> np.ndarray:
    """Per-sample squared Euclidean norm of a scalar (N,) or vector (N, k) signal."""
    x = np.asarray(x, dtype=float)
    return x * x if x.ndim == 1 else np.einsum("ni,ni->n", x, x)


def _norm(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.abs(x) if x.ndim == 1 else np.sqrt(np.einsum("ni,ni->n", x, x))


def _interp(tq, t, y):
    """Linear interpolation of y (N,) or (N, k) at tq (clamped at the ends)."""
    y = np.asarray(y, dtype=float)
    tq = np.asarray(tq, dtype=float)
    if y.ndim == 1:
        return np.interp(tq, t, y)
    return np.stack([np.interp(tq, t, y[:, k]) for k in range(y.shape[1])], axis=-1)


def trapezoid(t, y) -> float:
    """Trapezoidal-rule integral of y over the sample times t (nonuniform allowed); 0 for < 2 samples."""
    t = _t(t)
    y = np.asarray(y, dtype=float)
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def clip_series(t, y, t0=None, t1=None):
    """The samples of y inside [t0, t1] (clipped to the run), with linearly interpolated end points
    at t0 and t1, so that a windowed trapezoidal integral is exact for piecewise-linear y."""
    t = _t(t)
    y = np.asarray(y, dtype=float)
    if t.size == 0:
        return t, y
    lo = t[0] if t0 is None else max(float(t0), t[0])
    hi = t[-1] if t1 is None else min(float(t1), t[-1])
    if hi < lo:
        return t[:0], y[:0]
    if t.size == 1 or hi == lo:
        return np.array([lo]), np.asarray(_interp([lo], t, y))
    inside = (t > lo) & (t < hi)
    tt = np.concatenate([[lo], t[inside], [hi]])
    ends = _interp([lo, hi], t, y)
    yy = np.concatenate([ends[:1], y[inside], ends[1:]], axis=0)
    return tt, yy


def integral(t, y, t0=None, t1=None) -> float:
    """∫_{t0}^{t1} y dt, trapezoidal on the recorded samples, window cut by interpolation."""
    tt, yy = clip_series(t, y, t0, t1)
    return trapezoid(tt, yy)


def energy(t, x, t0=None, t1=None) -> float:
    """∫ x(t)ᵀ x(t) dt over [t0, t1] (the energy terms ∫ṽᵀṽ, ∫X̃₋ⱼᵀX̃₋ⱼ of (53), ∫‖U‖²)."""
    return integral(t, _sqnorm(x), t0, t1)


def quadratic_integral(t, x, M, t0=None, t1=None) -> float:
    """∫ x(t)ᵀ M x(t) dt over [t0, t1] (the terms ∫ẽᵀQ̃ẽ and ∫uᵀRu of the numerator of (53))."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    M = np.asarray(M, dtype=float)
    if x.shape[0] == 0:
        return 0.0
    return integral(t, np.einsum("ni,ij,nj->n", x, M, x), t0, t1)


def lyapunov_value(e0, W) -> float:
    """V(ẽ(0)) = ẽ(0)ᵀ P ẽ(0) with P = W⁻¹ (the quadratic Lyapunov function (71); W of the LMIs (76))."""
    e0 = np.asarray(e0, dtype=float).ravel()
    W = np.asarray(W, dtype=float)
    W = 0.5 * (W + W.T)
    return float(e0 @ np.linalg.solve(W, e0))


def kept_intervals(t0: float, t1: float, exclude: Iterable = ()) -> list:
    """[t0, t1] minus the union of the `exclude` windows, as a list of (a, b) intervals."""
    pieces = [(float(t0), float(t1))] if t1 >= t0 else []
    for w in exclude or ():
        a, b = float(w[0]), float(w[1])
        nxt = []
        for lo, hi in pieces:
            if b <= lo or a >= hi:
                nxt.append((lo, hi))
                continue
            if a > lo:
                nxt.append((lo, a))
            if b < hi:
                nxt.append((b, hi))
        pieces = nxt
    return pieces


def _in_windows(t, windows) -> np.ndarray:
    mask = np.zeros(t.shape, dtype=bool)
    for w in windows or ():
        mask |= (t >= float(w[0])) & (t <= float(w[1]))
    return mask


def transient_time(t, err, band: float = 0.1, exclude: Iterable = ()) -> float | None:
    """Transient (settling) time: the first time after which ‖err‖ stays within `band` until the end
    of the record (Section VI, "transient responses ... around 0s-40s").

    The crossing is located by linear interpolation between the last out-of-band sample and the
    next one; samples inside the `exclude` windows (e.g. the step load) are not tested.  Returns
    t[0] if the error is always within the band, None if the last tested sample is outside it
    (never settles) or there is no sample.
    """
    t = _t(t)
    e = _norm(err)
    if t.size == 0:
        return None
    tested = ~_in_windows(t, exclude)
    out = np.flatnonzero(tested & (e > band))
    if out.size == 0:
        return float(t[0])
    k = int(out[-1])
    last_tested = int(np.flatnonzero(tested)[-1])
    if k == last_tested:
        return None
    if tested[k + 1] and e[k] != e[k + 1]:
        frac = (e[k] - band) / (e[k] - e[k + 1])
        return float(t[k] + min(max(frac, 0.0), 1.0) * (t[k + 1] - t[k]))
    return float(t[k + 1])


def window_stats(t, x, t0=None, t1=None, exclude: Iterable = ()) -> dict:
    """Time-weighted RMS, peak and mean of ‖x‖ over [t0, t1] minus the `exclude` windows.

    rms = sqrt(∫‖x‖²dt / T) with T the kept duration (trapezoidal, nonuniform-safe; the plain sample
    RMS for a single sample), peak = max ‖x‖ over the kept samples.  None values when no sample is
    kept.  Used for the steady-state errors after the transient (Figs. 6-8).
    """
    t = _t(t)
    out = {"rms": None, "peak": None, "mean": None, "duration_s": 0.0, "n_samples": 0}
    if t.size == 0:
        return out
    lo = t[0] if t0 is None else max(float(t0), t[0])
    hi = t[-1] if t1 is None else min(float(t1), t[-1])
    if hi < lo:
        return out
    sq = _sqnorm(x)
    nrm = np.sqrt(sq)
    pieces = kept_intervals(lo, hi, exclude)
    mask = np.zeros(t.shape, dtype=bool)
    for a, b in pieces:
        mask |= (t >= a) & (t <= b)
    n = int(mask.sum())
    if n == 0:
        return out
    dur = float(sum(b - a for a, b in pieces))
    if dur > 0:
        rms = math.sqrt(max(sum(integral(t, sq, a, b) for a, b in pieces), 0.0) / dur)
        mean = sum(integral(t, nrm, a, b) for a, b in pieces) / dur
    else:
        rms, mean = float(np.sqrt(np.mean(sq[mask]))), float(np.mean(nrm[mask]))
    return {"rms": rms, "peak": float(nrm[mask].max()), "mean": float(mean), "duration_s": dur, "n_samples": n}


def control_effort(t, U, t0=None, t1=None) -> dict:
    """Control effort: energy ∫‖U‖²dt, its RMS sqrt(∫‖U‖²dt / T), the RMS of each channel and the
    peak |U_i| over [t0, t1] (torques of (46)/(47); Fig. 10)."""
    U = np.asarray(U, dtype=float)
    t = _t(t)
    if t.size == 0 or U.size == 0:
        return {"energy": None, "rms": None, "rms_per_channel": None, "peak_abs": None, "duration_s": 0.0}
    U2 = U[:, None] if U.ndim == 1 else U
    tt, uu = clip_series(t, U2, t0, t1)
    if tt.size == 0:
        return {"energy": None, "rms": None, "rms_per_channel": None, "peak_abs": None, "duration_s": 0.0}
    dur = float(tt[-1] - tt[0])
    en = energy(tt, uu)
    if dur > 0:
        per = [math.sqrt(max(integral(tt, uu[:, k] ** 2), 0.0) / dur) for k in range(uu.shape[1])]
        rms = math.sqrt(en / dur)
    else:
        per = [float(abs(v)) for v in uu[0]]
        rms = float(np.linalg.norm(uu[0]))
    return {"energy": en, "rms": rms, "rms_per_channel": per, "peak_abs": float(np.abs(uu).max()),
            "duration_s": dur}


def step_peak_deviation(t, err, window=(60.0, 70.0), baseline_span: float = 0.5) -> dict:
    """Peak deviation of an error signal inside the step-load window (Figs. 11-13: 60-65 s load,
    compared between the H-infinity and H2 schemes).

    baseline = the mean of err over [t0 - baseline_span, t0) (its value just before the window; the
    value interpolated at t0 if no sample falls there); peak_deviation = max over the samples in
    [t0, t1] of ‖err(t) - baseline‖.  The window is clipped to the run; None when it holds no sample.
    """
    t = _t(t)
    e = np.asarray(err, dtype=float)
    w0, w1 = float(window[0]), float(window[1])
    res = {"window_s": [w0, w1], "baseline": None, "peak_deviation": None, "time_of_peak_s": None,
           "n_samples": 0, "clipped": False, "reason": None}
    if t.size == 0:
        res["reason"] = "no samples"
        return res
    if w0 > t[-1] or w1 < t[0]:
        res["reason"] = f"window {w0:g}-{w1:g} s outside the run ({t[0]:g}-{t[-1]:g} s)"
        return res
    c0, c1 = max(w0, t[0]), min(w1, t[-1])
    res["window_s"], res["clipped"] = [c0, c1], bool(c0 != w0 or c1 != w1)
    before = (t >= c0 - baseline_span) & (t < c0)
    if before.any():
        base = e[before].mean(axis=0)
    else:
        base = _interp(c0, t, e)
    inside = (t >= c0) & (t <= c1)
    if not inside.any():
        res["reason"] = "no sample inside the window"
        return res
    dev = _norm(e[inside] - base)
    k = int(np.argmax(dev))
    res.update(baseline=np.asarray(base).tolist(), peak_deviation=float(dev[k]),
               time_of_peak_s=float(t[inside][k]), n_samples=int(inside.sum()))
    return res


def achieved_attenuation(t_e, e, Qt, t_u, u, R, W, exogenous: Mapping, t0=None, t1=None,
                         rho=None) -> dict:
    """Achieved attenuation of the H-infinity index (53) (the inequality (62)/(75) made a ratio):

        ratio = [∫_{t0}^{t1} (ẽᵀQ̃ẽ + uᵀRu) dt − V(ẽ(t0))] / ∫_{t0}^{t1} (ṽᵀṽ + X̃₋ⱼᵀX̃₋ⱼ) dt

    with V(ẽ) = ẽᵀ W⁻¹ ẽ (the paper's P = W⁻¹, Lyapunov function (71)), ẽ(t0) the first error
    sample in the window, trapezoidal integrals on each signal's own recorded times.  `exogenous`
    maps a name to (t, x) or to an energy already integrated (float): the denominator is the sum of
    their energies ∫xᵀx dt over the window (for (53): the
    reference input r and the disturbance v of ṽ = [r; v] (45), and the coupled states X̃₋ⱼ).  The
    design guarantees ratio ≤ ρ² (Theorem 2); `rho` (None/inf for H2) only adds the comparison.
    The ratio is negative when V(ẽ(0)) exceeds the cost integral (the initial-condition term
    dominates); ratio_without_initial_term = ∫(ẽᵀQ̃ẽ + uᵀRu)dt / denominator is given beside it.
    """
    t_e, e = _t(t_e), np.atleast_2d(np.asarray(e, dtype=float))
    lo = t_e[0] if t0 is None else max(float(t0), t_e[0])
    hi = t_e[-1] if t1 is None else min(float(t1), t_e[-1])
    e0 = _interp(lo, t_e, e)
    J_e = quadratic_integral(t_e, e, Qt, lo, hi)
    J_u = quadratic_integral(t_u, u, R, lo, hi) if np.size(u) else 0.0
    V0 = lyapunov_value(e0, W)
    parts = {}
    for name, val in exogenous.items():
        if isinstance(val, (int, float, np.floating)):
            parts[name] = float(val)
        else:
            tx, x = val
            parts[name] = energy(tx, x, lo, hi) if np.size(x) else 0.0
    den = float(sum(parts.values()))
    num = J_e + J_u - V0
    ratio = num / den if den > 0 else None
    out = {"ratio": ratio, "rho_bar": (math.sqrt(ratio) if ratio is not None and ratio >= 0 else None),
           "numerator": num, "error_cost": J_e, "control_cost": J_u, "V_e0": V0,
           "denominator": den, "exogenous_energy": parts, "window_s": [float(lo), float(hi)],
           "ratio_without_initial_term": (J_e + J_u) / den if den > 0 else None}
    if rho is not None and math.isfinite(float(rho)):
        r2 = float(rho) ** 2
        out.update(rho=float(rho), rho_squared=r2,
                   below_rho_squared=(bool(ratio <= r2) if ratio is not None else None),
                   bound_holds=bool(num <= r2 * den))
    else:
        out.update(rho=None, rho_squared=None, below_rho_squared=None, bound_holds=None)
    return out


# ----------------------------------------------------------------------------- run -> signals
LEADER_STATE, FOLLOWER_STATE = 6, 27
LEADER_ERR, FOLLOWER_ERR = 15, 36


def _sort(t, *arrays):
    t = _t(t)
    if t.size > 1 and np.any(np.diff(t) < 0):
        o = np.argsort(t, kind="stable")
        return (t[o],) + tuple(np.asarray(a)[o] if np.size(a) and len(a) == t.size else a for a in arrays)
    return (t,) + tuple(np.asarray(a) for a in arrays)


def _rows(a, width=None) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a.reshape(-1, 1) if a.size else a.reshape(0, 0)
    if width is not None and (a.ndim != 2 or a.shape[1] != width):
        return np.zeros((0, width))
    return a


def align(src_t, src_step, src, dst_t, dst_step=None) -> np.ndarray:
    """Rows of `src` for each destination sample: matched by lock-step index where every destination
    step has a source sample (diagnostics answer the state of the same step), else linearly
    interpolated in time."""
    src = np.asarray(src, dtype=float)
    src_t, dst_t = _t(src_t), _t(dst_t)
    if src_step is not None and dst_step is not None and np.size(src_step) == len(src) and \
            np.size(dst_step) == dst_t.size and np.size(src_step):
        ss, ds = np.asarray(src_step).ravel(), np.asarray(dst_step).ravel()
        order = np.argsort(ss, kind="stable")
        pos = np.searchsorted(ss[order], ds)
        pos = np.clip(pos, 0, ss.size - 1)
        if np.all(ss[order][pos] == ds):
            return src[order][pos]
    return _interp(dst_t, src_t, src)


def _leader_tilde_from_state(X, Xr) -> np.ndarray:
    """X~_0 = [T(X_r)(X_t - S3 X_r) (4); V_t - S4 X_r (2)] of (31)-(37), headings wrapped."""
    d = X[:, :4] - Xr[:, :4]
    d[:, 2:4] = wrap_angle(d[:, 2:4])
    c, s = np.cos(Xr[:, 2]), np.sin(Xr[:, 2])
    out = np.empty((X.shape[0], 6))
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2:4] = d[:, 2:4]
    out[:, 4:6] = X[:, 4:6] - Xr[:, 4:6]
    return out


def agent_signals(agent) -> dict:
    """Error signals of one agent on its diagnostics time grid.

    Source of each (recorded in "sources"):
      position  the controller's `position_error` (planar Euclidean distance of the tracked point to
                X_r[:2]); else ‖X[:2] − X_r[:2]‖ (leader, trailer point P1) / ‖X_R[:2] − X_r[:2]‖.
      X~        `tracking_error` (6 / 27); else ẽ[9:] of `error_state`; else (leader) from X and X_r.
      heading   leader φ̃1 = X~[2] (trailer, tracked), φ̃0 = X~[3]; follower φ̃ = X~[14] (XR~ φ).
      velocity  leader ṽ = X~[4], ω̃0 = X~[5] (Fig. 7); follower: the planar velocity error
                d/dt X_R − X_r[3:6], d/dt by finite differences of the recorded X_R (np.gradient on
                the recorded times), since the biped state has no planar velocity.
    """
    leader = agent.role == "leader"
    nx, ne = (LEADER_STATE, LEADER_ERR) if leader else (FOLLOWER_STATE, FOLLOWER_ERR)
    t, pe, Xr, E, U, Xt, step = _sort(agent.diag_t, agent.position_error, agent.reference_state,
                                      agent.error_state, agent.feedback, agent.tracking_error,
                                      agent.diag_step)
    Xr, E, U, Xt = _rows(Xr), _rows(E), _rows(U), _rows(Xt)
    st, S, sstep = _sort(agent.state_t, agent.state, agent.state_step)
    S = _rows(S, nx)
    have_state = S.shape[0] > 0 and st.size == S.shape[0]
    have_ref = Xr.shape[0] == t.size and t.size > 0 and Xr.shape[1] == 9
    sources = {}
    sig = {"t": t, "sources": sources, "reference_state": Xr if have_ref else None}
    X = align(st, sstep, S, t, step) if (have_state and t.size) else None
    sig["state_on_diag"] = X
    # position
    pe = np.asarray(pe, dtype=float).ravel()
    if pe.size == t.size and t.size:
        sig["position"] = pe
        sources["position"] = "diagnostics.position_error"
    elif X is not None and have_ref:
        cols = slice(0, 2) if leader else slice(12, 14)
        sig["position"] = np.linalg.norm(X[:, cols] - Xr[:, :2], axis=1)
        sources["position"] = "state and reference_state"
    else:
        sig["position"] = None
    # X~
    ntil = nx
    if Xt.shape == (t.size, ntil) and t.size:
        til, sources["tracking_error"] = Xt, "diagnostics.tracking_error"
    elif E.shape == (t.size, ne) and t.size:
        til, sources["tracking_error"] = E[:, 9:], "diagnostics.error_state[9:]"
    elif leader and X is not None and have_ref:
        til, sources["tracking_error"] = _leader_tilde_from_state(X, Xr), "state and reference_state"
    else:
        til = None
    sig["tracking_error"] = til
    sig["heading"], sig["velocity"] = {}, {}
    if leader:
        if til is not None:
            sig["heading"] = {"phi1": wrap_angle(til[:, 2]), "phi0": wrap_angle(til[:, 3])}
            sig["velocity"] = {"v": til[:, 4], "w0": til[:, 5]}
        sig["primary_heading"], sig["primary_velocity"] = "phi1", "v"
    else:
        if til is not None:
            sig["heading"] = {"phi": wrap_angle(til[:, 14])}
            sig["joint_redundant"] = til[:, 8:12]
        elif X is not None and have_ref:
            sig["heading"] = {"phi": wrap_angle(X[:, 14] - Xr[:, 2])}
            sources["heading"] = "state and reference_state"
        if have_state and have_ref and st.size >= 2:
            dXR = np.gradient(S[:, 12:15], st, axis=0)
            dXR = align(st, sstep, dXR, t, step)
            verr = dXR - Xr[:, 3:6]
            sig["velocity"] = {"planar": verr[:, :2], "yaw_rate": verr[:, 2]}
            sources["velocity"] = "finite differences of state X_R minus reference_state[3:6]"
        sig["primary_heading"], sig["primary_velocity"] = "phi", "planar"
    sig["error_state"] = E if E.shape == (t.size, ne) and t.size else None
    sig["feedback"] = U if U.shape[0] == t.size and t.size else None
    return sig


def coupled_agents(run, agent_id: str, graph: Mapping | None = None) -> list:
    """Agents whose states enter X̃₋ⱼ of agent_id: `graph[agent_id]` if given, else Assumption
    III.A.3 (Section VI): a leader couples with the other teams' leaders, a follower with the other
    followers of its team (n₋ₓ = n_L (N_T − 1), n_F (N_i − 1) of (45))."""
    if graph is not None:
        return [a for a in graph.get(agent_id, []) if a in run.agents]
    me = run.agents[agent_id]
    if me.role == "leader":
        return [a.agent_id for a in run.agents.values() if a.role == "leader" and a.agent_id != agent_id]
    return [a.agent_id for a in run.agents.values()
            if a.role == "follower" and a.team == me.team and a.agent_id != agent_id]


_RUN_CACHE: contextvars.ContextVar = contextvars.ContextVar("metrics_run_cache", default=None)


def _hitch_length(cfg) -> float | None:
    if cfg.get("hitch_length") is not None:
        return float(cfg["hitch_length"])
    cache = _RUN_CACHE.get()                  # one compute_metrics: the YAML is read once, not per agent
    if cache is not None and "hitch_length" in cache:
        return cache["hitch_length"]
    try:
        from hybrid_team_control.models.params import load_tractor_trailer
        d = float(load_tractor_trailer().d)
    except Exception:  # noqa: BLE001 - the fallback below says how r was obtained
        d = None
    if cache is not None:
        cache["hitch_length"] = d
    return d


def reference_input(run, agent, cfg) -> tuple:
    """(t, r, how): the reference input r(t) of the agent's reference model (27)/(28).

    Leader: r_{0,i} = r_{0,1} + d_{0,i} (29) from the recorded /formation/reference (r01 and the
    agent's offset, both on reference_t).  Follower: the trailer-point motion of r_{0,1} in the
    follower layout (reference.trailer_planar_from_leader, hitch length d) + the agent's offset
    d_{0,i} + d_{j,i} (+ detour) (30).  If the formation reference is not recorded: estimated from
    the controller's reference-model state, r = B_r⁻¹(Ẋ_r − A_r X_r) = X_r + Ẋ_r / rate.
    Samples where the agent's offset is missing (NaN rows of `RunData.offsets`) are left out.
    """
    rt = _t(getattr(run, "reference_t", []))
    r01 = _rows(getattr(run, "r01", np.zeros((0, 9))))
    off = (getattr(run, "offsets", None) or {}).get(agent.agent_id)
    recorded = bool(rt.size and r01.shape == (rt.size, 9) and off is not None and np.shape(off) == (rt.size, 9))
    if recorded:
        rt, r01, off = _sort(rt, r01, np.asarray(off, dtype=float))
        ok = np.isfinite(r01).all(axis=1) & np.isfinite(off).all(axis=1)   # NaN: agent absent from a sample
        rt, r01, off = rt[ok], r01[ok], off[ok]
        recorded = rt.size >= 2
    if recorded:
        if agent.role == "leader":
            return rt, r01 + off, "r01 + offset (29), recorded /formation/reference"
        d = _hitch_length(cfg)
        if d is not None:
            from hybrid_team_control.control.reference import trailer_planar_from_leader
            return rt, trailer_planar_from_leader(r01, d) + off, \
                f"trailer point of r01 (hitch {d:g} m) + offset (30), recorded /formation/reference"
    t, Xr = _sort(agent.diag_t, agent.reference_state)
    Xr = _rows(Xr, 9)
    if t.size >= 2 and Xr.shape[0] == t.size:
        rate = float(cfg.get("reference_rate", 10.0))
        return t, Xr + np.gradient(Xr, t, axis=0) / rate, \
            f"estimated from reference_state: X_r + dX_r/dt / {rate:g} (no /formation/reference)"
    return np.zeros(0), np.zeros((0, 9)), "unavailable"


def _state_series(agent) -> tuple:
    t, S = _sort(agent.state_t, agent.state)
    return t, _rows(S)


def _gains_for(agent, gains):
    if not gains:
        return None
    g = gains.get(agent.agent_id, gains.get(agent.role))
    if g is None:
        return None
    if not isinstance(g, Mapping):
        from hybrid_team_control.artifact import load_artifact
        g = load_artifact(g)
    return g


def _scalar(a):
    a = np.asarray(a)
    if a.dtype.kind in "US":
        return str(a)
    return float(a)


def agent_attenuation(run, agent, sig, gains, cfg) -> dict:
    """(53) for one agent from its recorded ẽ, u, reference input, injected disturbance and coupling.

    Numerator: ∫ẽᵀQ̃ẽ + uᵀRu − ẽ(0)ᵀW⁻¹ẽ(0) with Q̃ = `Qt`, R, W of the agent's gain artifact.
    Denominator ∫(ṽᵀṽ + X̃₋ⱼᵀX̃₋ⱼ), ṽ = [r; v] (45):
      reference_input  ∫rᵀr, r from `reference_input` (left out with include_reference_input False)
      disturbance      ∫vᵀv, v the recorded injected disturbance (/injected.disturbance, the v of
                       (25)/(26)); the model-mismatch part the design also lumps into v (N14) is not
                       recorded and not counted
      coupling         "states": Σ_k ∫X_kᵀX_k over the coupled agents' recorded states (X₋ⱼ of (45),
                       the raw states the paper couples through f₋ⱼ); "injected": ∫cᵀc of the
                       injected coupling term c = Σ_k f_{j,k}(X_j) X_k (the coupling after the 0.01
                       diag(X_j) gain, i.e. f₋ⱼX₋ⱼ, not X₋ⱼ itself) when the coupled states are not all
                       recorded ("auto") or when asked for.
    Also reported: the ratio without the reference input (disturbance + coupling only), since ∫rᵀr
    of absolute positions dominates the paper's denominator.
    """
    g = _gains_for(agent, gains)
    if g is None:
        return {"available": False, "reason": "no gain artifact for this agent (pass --gains-dir)"}
    for key in ("W", "Qt", "R"):
        if key not in g:
            return {"available": False, "reason": f"gain artifact lacks '{key}'"}
    W, Qt, R = np.asarray(g["W"], float), np.asarray(g["Qt"], float), np.asarray(g["R"], float)
    E, U = sig["error_state"], sig["feedback"]
    if E is None or E.shape[0] < 2:
        return {"available": False, "reason": "no recorded error_state (diagnostics)"}
    if "lmi_states" in g and E.shape[1] != W.shape[0]:
        keep = np.asarray(g["lmi_states"], int)       # the LMI state of the design (N21): the
        if keep.size == W.shape[0] and keep.max() < E.shape[1]:   # other coordinates are parameters
            E = E[:, keep]
    if E.shape[1] != W.shape[0]:
        return {"available": False, "reason": f"error_state has {E.shape[1]} entries, W is {W.shape}"}
    t = sig["t"]
    if U is None or U.shape[1] != R.shape[0]:
        U = np.zeros((0, R.shape[0]))
        tu = np.zeros(0)
        u_note = "feedback u not recorded: ∫uᵀRu taken as 0"
    else:
        tu, u_note = t, "diagnostics.feedback"
    win = cfg["attenuation_window"] or [t[0], t[-1]]
    win = [max(float(win[0]), float(t[0])), min(float(win[1]), float(t[-1]))]
    if win[1] <= win[0]:
        return {"available": False, "reason": f"attenuation window outside the diagnostics {t[0]:g}-{t[-1]:g} s"}
    exo, notes = {}, {"feedback": u_note}
    rt, r, how = reference_input(run, agent, cfg)
    notes["reference_input"] = how
    if cfg["include_reference_input"]:
        exo["reference_input"] = (rt, r)
    it, v, c = _sort(agent.injected_t, agent.disturbance, agent.coupling)
    v, c = _rows(v), _rows(c)
    exo["disturbance"] = (it, v) if v.shape[0] == it.size else (np.zeros(0), np.zeros((0, 1)))
    notes["disturbance"] = "injected.disturbance" if v.shape[0] == it.size and it.size else "not recorded: 0"
    others = coupled_agents(run, agent.agent_id, cfg.get("coupling_graph"))
    series = [_state_series(run.agents[o]) for o in others]
    all_states = all(s[0].size >= 2 and s[1].shape[0] == s[0].size for s in series)
    src = cfg["coupling_source"]
    if src == "auto":
        src = "states" if all_states else "injected"
    coupling_injected = energy(it, c, *win) if c.shape[0] == it.size and it.size else None
    if src == "states":
        exo["coupling"] = float(sum(energy(ts, Xs, *win) for ts, Xs in series if ts.size))
        notes["coupling"] = (f"states X_k of the coupled agents {others}" if others else
                             "no coupled agent in this run: X₋ⱼ empty")
    else:
        exo["coupling"] = coupling_injected or 0.0
        notes["coupling"] = ("injected coupling term Σ f(X_j) X_k" + ("" if cfg["coupling_source"] == "injected"
                             else " (coupled states not all recorded)")
                             if coupling_injected is not None else "not recorded: 0")
    rho = float(g["rho"]) if "rho" in g else None
    res = achieved_attenuation(t, E, Qt, tu, U, R, W, exo, win[0], win[1], rho)
    den = res["denominator"]
    den_no_r = den - res["exogenous_energy"].get("reference_input", 0.0)
    res["ratio_without_reference_input"] = res["numerator"] / den_no_r if den_no_r > 0 else None
    res["coupling_injected_energy"] = coupling_injected
    res.update(available=True, coupling_source=src, sources=notes,
               design_kind=_scalar(g["design_kind"]) if "design_kind" in g else None,
               coupled_agents=others)
    return res


# ----------------------------------------------------------------------------- per agent
def diverged_at(agent) -> float | None:
    """The first recorded time the simulator reported the agent frozen (AgentState.STATUS_FROZEN:
    diverged or failed, its state held; N25 (g)), or None."""
    st = np.asarray(getattr(agent, "state_status", ()))
    hit = np.flatnonzero(st == 1)
    return float(np.asarray(agent.state_t)[hit[0]]) if hit.size else None


def agent_metrics(run, agent, gains, cfg) -> dict:
    """All metrics of one agent (see `compute_metrics`)."""
    sig = agent_signals(agent)
    t, pos = sig["t"], sig["position"]
    out = {"team": int(agent.team), "index": int(agent.index), "role": agent.role,
           "n_diagnostics": int(t.size), "n_states": int(np.size(agent.state_t)),
           "t_start_s": float(t[0]) if t.size else None, "t_end_s": float(t[-1]) if t.size else None,
           "sources": sig["sources"], "diverged_at_s": diverged_at(agent)}
    if pos is None or t.size == 0:
        out["available"] = False
        out["reason"] = "no diagnostics/reference to compute tracking errors from"
        out["effort"] = _effort(agent, sig)
        out["attenuation"] = {"available": False, "reason": "no diagnostics"}
        return out
    out["available"] = True
    step = cfg["step_window"]
    excl = [step] if (cfg["exclude_step_window"] and step is not None) else []
    band = float(cfg["band_m"])
    tt = transient_time(t, pos, band, excl)
    out["transient"] = {"band_m": band, "time_s": tt, "settled": tt is not None,
                        "time_including_step_s": transient_time(t, pos, band) if excl else tt,
                        "excluded_s": excl}
    if cfg["steady_window"] is not None:
        s0, s1 = cfg["steady_window"]
    else:
        s0 = tt if tt is not None else float(t[-1])
        if cfg["steady_start_s"] is not None:
            s0 = max(s0, float(cfg["steady_start_s"]))
        s1 = float(t[-1])
    ss = {"window_s": [float(s0), float(s1)], "excluded_s": excl,
          "position_m": window_stats(t, pos, s0, s1, excl)}
    h, v = sig["heading"], sig["velocity"]
    ph, pv = sig["primary_heading"], sig["primary_velocity"]
    ss["heading_rad"] = window_stats(t, h[ph], s0, s1, excl) if ph in h else None
    ss["heading_signal"] = ph
    ss["velocity"] = window_stats(t, v[pv], s0, s1, excl) if pv in v else None
    ss["velocity_signal"] = pv
    ss["velocity_unit"] = "m/s"
    ss["components"] = {f"heading_{k}": window_stats(t, x, s0, s1, excl) for k, x in h.items()}
    ss["components"].update({f"velocity_{k}": window_stats(t, x, s0, s1, excl) for k, x in v.items()})
    if not cfg["steady_window"] and tt is None:
        ss["note"] = "never settled inside the band: steady-state window empty"
    out["steady_state"] = ss
    out["final_position_error_m"] = float(pos[-1])
    out["peak_position_error_m"] = float(np.max(np.abs(pos)))
    out["effort"] = _effort(agent, sig)
    if step is not None:
        span = float(cfg["baseline_span_s"])
        sw = {"position_m": step_peak_deviation(t, pos, step, span)}
        if pv in v:
            sw["velocity"] = step_peak_deviation(t, v[pv], step, span)
        if ph in h:
            sw["heading_rad"] = step_peak_deviation(t, h[ph], step, span)
        out["step_window"] = sw
    try:
        out["attenuation"] = agent_attenuation(run, agent, sig, gains, cfg)
    except (ValueError, np.linalg.LinAlgError) as exc:
        out["attenuation"] = {"available": False, "reason": f"{type(exc).__name__}: {exc}"}
    return out


def _effort(agent, sig) -> dict:
    ct, tau = _sort(agent.command_t, agent.torque)
    tau = _rows(tau)
    eff = {"torque": control_effort(ct, tau) if tau.shape[0] == ct.size and ct.size else
           control_effort([], [])}
    U = sig.get("feedback")
    eff["feedback_u"] = control_effort(sig["t"], U) if U is not None else control_effort([], [])
    return eff


# ----------------------------------------------------------------------------- whole run
def _vals(d: dict, path: tuple) -> list:
    out = []
    for a in d.values():
        x = a
        for p in path:
            x = x.get(p) if isinstance(x, dict) else None
            if x is None:
                break
        if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x):
            out.append(float(x))
    return out


def _agg(all_agents: dict) -> dict:
    """Aggregates over the agents the simulator did not freeze (a frozen agent's errors describe a
    robot that has fallen); those are listed in `diverged`."""
    diverged = {k: a["diverged_at_s"] for k, a in all_agents.items() if a.get("diverged_at_s") is not None}
    agents = {k: a for k, a in all_agents.items() if k not in diverged}

    def mx(path):
        v = _vals(agents, path)
        return max(v) if v else None

    def mean(path):
        v = _vals(agents, path)
        return sum(v) / len(v) if v else None

    ok = [a for a in agents.values() if a.get("available")]
    att = [a["attenuation"] for a in agents.values() if a.get("attenuation", {}).get("available")]
    ratios = [x["ratio"] for x in att if x.get("ratio") is not None]
    below = [x["below_rho_squared"] for x in att if x.get("below_rho_squared") is not None]
    rhos = sorted({x["rho"] for x in att if x.get("rho") is not None})
    return {
        "n_agents": len(all_agents), "n_with_errors": len(ok),
        "n_diverged": len(diverged), "diverged": diverged,
        "all_settled": bool(ok) and all(a["transient"]["settled"] for a in ok),
        "transient_time_max_s": mx(("transient", "time_s")),
        "transient_time_mean_s": mean(("transient", "time_s")),
        "steady_position_rms_max_m": mx(("steady_state", "position_m", "rms")),
        "steady_position_rms_mean_m": mean(("steady_state", "position_m", "rms")),
        "steady_position_peak_max_m": mx(("steady_state", "position_m", "peak")),
        "steady_heading_rms_max_rad": mx(("steady_state", "heading_rad", "rms")),
        "steady_velocity_rms_max": mx(("steady_state", "velocity", "rms")),
        "step_peak_deviation_max_m": mx(("step_window", "position_m", "peak_deviation")),
        "step_peak_deviation_mean_m": mean(("step_window", "position_m", "peak_deviation")),
        "torque_rms_max": mx(("effort", "torque", "rms")),
        "attenuation": {"n": len(att), "mean_ratio": (sum(ratios) / len(ratios) if ratios else None),
                        "max_ratio": max(ratios) if ratios else None,
                        "min_ratio": min(ratios) if ratios else None,
                        "rho": rhos[0] if len(rhos) == 1 else (rhos or None),
                        "rho_squared": rhos[0] ** 2 if len(rhos) == 1 else None,
                        "all_below_rho_squared": (all(below) if below else None)},
    }


def jsonable(obj):
    """Numpy scalars/arrays to Python; NaN and ±inf to None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


METHOD = {
    "integration": "trapezoidal rule on the recorded simulated times (nonuniform-safe); windows cut "
                   "by linear interpolation",
    "attenuation": "(53): [∫(ẽᵀQ̃ẽ + uᵀRu)dt − ẽ(0)ᵀW⁻¹ẽ(0)] / ∫(ṽᵀṽ + X̃₋ⱼᵀX̃₋ⱼ)dt over the run, "
                   "ẽ and u from the controller diagnostics, Q̃ (Qt), R, W from the agent's gain "
                   "artifact; ṽ = [r; v]: r the reference input (29)/(30) rebuilt from the recorded "
                   "/formation/reference, v the injected disturbance; X̃₋ⱼ the recorded states of the "
                   "coupled agents (leaders: other leaders; followers: other followers of the team), "
                   "or the injected coupling term where those are not recorded (coupling_source per "
                   "agent). Compared with ρ²; rho_bar = sqrt(ratio) when ratio ≥ 0. "
                   "ratio_without_reference_input drops ∫rᵀr from the denominator; "
                   "ratio_without_initial_term drops −V(ẽ(0)) from the numerator.",
    "transient": "first time after which the position error stays within band_m until the end "
                 "(linear interpolation of the crossing); the step window is not tested when "
                 "exclude_step_window",
    "steady_state": "time-weighted RMS and peak over [transient time, end] (or steady_window), "
                    "step window excluded when exclude_step_window; heading: leader φ̃1 (trailer), "
                    "follower φ̃; velocity: leader ṽ (tractor speed error), follower planar velocity "
                    "error ‖d/dt(x,y) − (ẋ_d,ẏ_d)‖ by finite differences",
    "effort": "∫‖U‖²dt of the commanded torques and their RMS sqrt(∫‖U‖²dt/T); same for the "
              "feedback u",
    "step_window": "max over the window of ‖err(t) − err_before‖, err_before = mean over "
                   "baseline_span_s before the window",
}


def compute_metrics(run, gains: Mapping | None = None, config: Mapping | None = None) -> dict:
    """Metrics of a recorded run, JSON-serializable.

    gains: {agent_id or "leader"/"follower": artifact arrays (load_artifact) or a .npz path}, or
    None (then the attenuation of (53) is reported unavailable).  config: see DEFAULT_CONFIG.

    Returns {"run": ..., "config": ..., "method": ..., "agents": {agent_id: ...}, "summary": {...}},
    summary with "by_role" aggregates.
    """
    cfg = resolve_config(config)
    token = _RUN_CACHE.set({})
    try:
        agents = {aid: agent_metrics(run, a, gains, cfg) for aid, a in run.agents.items()}
    finally:
        _RUN_CACHE.reset(token)
    times = [x for a in agents.values() for x in (a.get("t_start_s"), a.get("t_end_s")) if x is not None]
    summary = _agg(agents)
    summary["by_role"] = {role: _agg({k: v for k, v in agents.items() if v["role"] == role})
                          for role in ("leader", "follower")
                          if any(v["role"] == role for v in agents.values())}
    res = {
        "run": {"path": str(run.path), "truncated": bool(getattr(run, "truncated", False)),
                "t_start_s": min(times) if times else None, "t_end_s": max(times) if times else None,
                "n_agents": len(agents), "message_counts": dict(getattr(run, "message_counts", {}) or {})},
        "config": cfg, "method": METHOD, "agents": agents, "summary": summary}
    return jsonable(res)


def compare_runs(hinf: Mapping, h2: Mapping) -> dict:
    """H-infinity vs H2 in the step window (Figs. 11-13): per agent the peak position (and velocity)
    deviation of both runs from `compute_metrics` and ratio = H∞ / H2 (< 1: H∞ deviates less)."""
    def peak(m, aid, key):
        a = m.get("agents", {}).get(aid, {})
        return (a.get("step_window") or {}).get(key, {}).get("peak_deviation")

    def ratio(a, b):
        return a / b if (a is not None and b not in (None, 0)) else None

    rows = {}
    for aid in hinf.get("agents", {}):
        if aid not in h2.get("agents", {}):
            continue
        row = {"role": hinf["agents"][aid]["role"],
               "diverged_at_s": {"hinf": hinf["agents"][aid].get("diverged_at_s"),
                                 "h2": h2["agents"][aid].get("diverged_at_s")}}
        for key in ("position_m", "velocity", "heading_rad"):
            a, b = peak(hinf, aid, key), peak(h2, aid, key)
            row[key] = {"hinf": a, "h2": b, "ratio_hinf_over_h2": ratio(a, b)}
        rows[aid] = row
    # agents frozen in either run (a fallen robot's deviation compares nothing) are left out
    live = {aid: r for aid, r in rows.items() if not any(v is not None for v in r["diverged_at_s"].values())}
    pos = [r["position_m"] for r in live.values()]
    rat = [p["ratio_hinf_over_h2"] for p in pos if p["ratio_hinf_over_h2"] is not None]
    vel = [r["velocity"]["ratio_hinf_over_h2"] for r in live.values()
           if r["velocity"]["ratio_hinf_over_h2"] is not None]
    hv = [p["hinf"] for p in pos if p["hinf"] is not None]
    bv = [p["h2"] for p in pos if p["h2"] is not None]
    window = (hinf.get("config") or {}).get("step_window")
    summary = {"n_agents": len(rows), "n_compared": len(live), "diverged": sorted(set(rows) - set(live)),
               "position_peak_max_hinf_m": max(hv) if hv else None,
               "position_peak_max_h2_m": max(bv) if bv else None,
               "position_ratio_of_max": ratio(max(hv) if hv else None, max(bv) if bv else None),
               "position_ratio_mean": sum(rat) / len(rat) if rat else None,
               "velocity_ratio_mean": sum(vel) / len(vel) if vel else None,
               "agents_hinf_smaller": sum(1 for r in rat if r < 1.0)}
    return jsonable({"step_window_s": window, "agents": rows, "summary": summary})
