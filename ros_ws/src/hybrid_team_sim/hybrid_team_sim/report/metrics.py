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

import copy
import math
from typing import Mapping

import numpy as np

# The computations are split along these seams; this module assembles metrics.json and keeps the
# names callers import:
#   numerics      norms, interpolation, trapezoidal/energy/quadratic integrals over windows, V of (71)
#   transients    transient (settling) time, steady-state window stats, control effort, step peak
#   signals       an agent's recorded error signals (position, X~, heading, velocity), coupled agents
#   attenuation   the achieved attenuation of (53) and its inputs from a recorded agent
#   coverage      the fraction of steps inside the certified region of the gain artifact (issue 15)
#   formation_error  the position error relative to the actual leader's pose (29)/(30) (issue 15)
from hybrid_team_control.control.angles import wrap_angle

from .attenuation import _RUN_CACHE, achieved_attenuation, agent_attenuation, reference_input
from .coverage import agent_coverage, coverage_summary, run_start
from .formation_error import formation_metrics, formation_summary
from .numerics import clip_series, energy, integral, kept_intervals, lyapunov_value, quadratic_integral, trapezoid
from .signals import (FOLLOWER_ERR, FOLLOWER_STATE, LEADER_ERR, LEADER_STATE, _rows, _sort, agent_signals, align,
                      coupled_agents)
from .transients import control_effort, step_peak_deviation, transient_time, window_stats

__all__ = ["DEFAULT_CONFIG", "METHOD", "resolve_config", "compute_metrics", "compare_runs", "agent_metrics",
           "diverged_at", "jsonable", "wrap_angle", "trapezoid", "clip_series", "integral", "energy",
           "quadratic_integral", "lyapunov_value", "kept_intervals", "transient_time", "window_stats",
           "control_effort", "step_peak_deviation", "achieved_attenuation", "agent_attenuation",
           "reference_input", "agent_signals", "align", "coupled_agents", "LEADER_STATE", "FOLLOWER_STATE",
           "LEADER_ERR", "FOLLOWER_ERR"]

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
    "reference_rate": 10.0,         # A_r = -rate I, B_r = rate I: estimate of r without a gain artifact only
    "hitch_length": None,           # tractor-trailer d [m]; None: the package's nominal parameters
    "coverage_after_s": 5.0,        # certificate coverage is also reported from this long after the start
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
    "coverage": "fraction of the recorded control steps (diagnostics) at which ẽ = error_state lies inside "
                "every box of the gain artifact's certified region: the scheduling box p = ẽ[sched_indices] − "
                "ẽ[sched_minus] in [tp_lower, tp_upper] and the design's region (DesignContract.region, from "
                "config_yaml); a full-turn box is any angle; coordinates not in the recorded ẽ are listed as "
                "missing; over the run and from coverage_after_s after its start",
    "formation_error": "(29)/(30) with the anchor's actual pose: follower ‖X_R − (P1_{0,i} + d^w_{j,i}(φ₁_{0,i}) "
                       "+ detour)‖, leader ‖P1_{0,i} − (P1_{0,1} + d^w_{0,i}(φ₁_{0,1}))‖, P1 and φ₁ the recorded "
                       "trailer point and heading, offsets from the recorded scenario's formation plan; "
                       "RMS (time-weighted) / max / final over the run beside the tracking error",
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
    t0, form = run_start(run), formation_metrics(run)
    for aid, a in run.agents.items():
        agents[aid]["coverage"] = agent_coverage(a, gains, t0, float(cfg["coverage_after_s"]))
        agents[aid]["formation_error"] = form[aid]
    times = [x for a in agents.values() for x in (a.get("t_start_s"), a.get("t_end_s")) if x is not None]
    summary = _agg(agents)
    summary["by_role"] = {role: _agg({k: v for k, v in agents.items() if v["role"] == role})
                          for role in ("leader", "follower")
                          if any(v["role"] == role for v in agents.values())}
    summary["coverage"], summary["formation"] = coverage_summary(agents), formation_summary(agents)
    for role, agg in summary["by_role"].items():
        agg["coverage"], agg["formation"] = summary["coverage"].get(role), summary["formation"].get(role)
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
