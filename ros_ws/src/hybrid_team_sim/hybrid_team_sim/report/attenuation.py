"""Achieved attenuation of the H-infinity index (53) (the inequality (62)/(75) made a ratio): the
pure computation on (t, x) arrays, and its inputs for one recorded agent (reference input r of
(27)-(30), injected disturbance, coupled states, the agent's gain artifact)."""
from __future__ import annotations

import contextvars
import math
from typing import Mapping

import numpy as np

from .numerics import _interp, _t, energy, lyapunov_value, quadratic_integral
from .signals import _rows, _sort, coupled_agents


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


# per-run cache, set by metrics.compute_metrics for the duration of one call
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


def reference_input(run, agent, cfg, reference_rate: float | None = None) -> tuple:
    """(t, r, how): the reference input r(t) of the agent's reference model (27)/(28).

    Leader: r_{0,i} = r_{0,1} + d_{0,i} (29) from the recorded /formation/reference (r01 and the
    agent's offset, both on reference_t).  Follower: the trailer-point motion of r_{0,1} in the
    follower layout (reference.trailer_planar_from_leader, hitch length d) + the agent's offset
    d_{0,i} + d_{j,i} (+ detour) (30).  If the formation reference is not recorded: estimated from
    the controller's reference-model state, r = B_r⁻¹(Ẋ_r − A_r X_r) = X_r + Ẋ_r / rate, with the
    rate the agent's gain artifact was designed for (`reference_rate`), else the config's, said so.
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
        rate, whose = ((float(reference_rate), "the design's") if reference_rate is not None
                       else (float(cfg["reference_rate"]), "assumed, no gain artifact:"))
        return t, Xr + np.gradient(Xr, t, axis=0) / rate, \
            f"estimated from reference_state: X_r + dX_r/dt / {rate:g} ({whose} reference rate; no /formation/reference)"
    return np.zeros(0), np.zeros((0, 9)), "unavailable"


def _design_reference_rate(arrays) -> float | None:
    """The reference rate of Remark 1 the artifact was designed for (its DesignContract), or None."""
    from hybrid_team_control.artifact import ArtifactError, DesignContract
    try:
        return DesignContract.of(arrays).reference_rate
    except (ArtifactError, KeyError, TypeError):
        return None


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
    rt, r, how = reference_input(run, agent, cfg, _design_reference_rate(g))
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

