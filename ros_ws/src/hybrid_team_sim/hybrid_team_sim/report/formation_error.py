"""Formation as the robots see it (issue 15 item 7): each agent's position error relative to the
*actual* pose of the agent its formation place is defined from, beside its tracking error.

The plan (control/formation.py) gives the reference inputs (29)/(30) from the references:
    r_{0,i}(t) = r_{0,1}(t) + d_{0,i}(t)                                           (29)
    r_{j,i}(t) = P1[r_{0,i}](t) + d_{j,i}(t) + o_{j,i}(t)                          (30)
offsets in the world frame d^w(t; φ) = d(t) (frame world) or R(φ) d(t) (frame leader, φ the trailer
heading φ₁ of r_{0,1}: `OffsetSchedule.world`), o_{j,i} the follower's pre-planned obstacle detour
(world frame). Here the reference anchor is replaced by the recorded actual one,
P1 = X_0[0:2] (trailer point) and φ₁ = X_0[2] (trailer heading) of the anchor's AgentState:
    ε_{0,i}(t) = P1_{0,i}(t) − (P1_{0,1}(t) + d^w_{0,i}(t; φ₁_{0,1}(t)))                 (29), i ≥ 2
    ε_{j,i}(t) = X_R,{j,i}(t)[x, y] − (P1_{0,i}(t) + d^w_{j,i}(t; φ₁_{0,i}(t)) + o_{j,i}(t))   (30)
(while leader i's reference heading leaves team 1's during a leader-offset change, N54, a
follower's leader-frame offset turns by φ₁_{0,i} − φ₁[r_{0,i}] + φ₁[r_{0,1}]: its plan's frame).
X_R = X_j[12:14] the biped's planar position. The detour o_{j,i} is included: it is part of the
follower's planned place relative to its leader (a planned detour is not a formation error).
Team 1's leader is the formation's reference (d_{0,1} = 0): it has no such error.

The plan is the scenario's (`Scenario.plan()`: the recorded scenario YAML's `formation`); without it,
the recorded /formation/reference offsets stand in (world-frame vectors at the reference heading:
d_{j,i} + o = offset_{j,i} − offset_{0,i}; a leader-frame offset is then not re-rotated).
"""
from __future__ import annotations

import copy
import functools
from typing import Mapping

import numpy as np

from .numerics import _interp
from .signals import _rows, _sort, align
from .transients import window_stats

def rotate(phi, d) -> np.ndarray:
    """R(φ) d per row: d (N, 2), φ (N,)."""
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])


def formation_error(position, anchor, anchor_heading, offset, leader_frame: bool, detour=None) -> np.ndarray:
    """ε = position − (anchor + d^w(offset; anchor_heading) + detour), rows (N, 2): the right-hand
    sides of (29)/(30) with the anchor's actual trailer point and heading (module docstring)."""
    pos, anc, off = (np.asarray(x, dtype=float).reshape(-1, 2) for x in (position, anchor, offset))
    phi = np.asarray(anchor_heading, dtype=float).ravel()
    dw = rotate(phi, off) if leader_frame else off
    place = anc + dw + (0.0 if detour is None else np.asarray(detour, dtype=float).reshape(-1, 2))
    return pos - place


def error_stats(t, err) -> dict:
    """RMS (time-weighted), max and final of ‖err‖ over the record."""
    t = np.asarray(t, dtype=float).ravel()
    e = np.linalg.norm(np.asarray(err, dtype=float).reshape(t.size, -1), axis=1) if t.size else np.zeros(0)
    ws = window_stats(t, e)
    return {"rms": ws["rms"], "max": ws["peak"], "final": float(e[-1]) if e.size else None,
            "n_samples": int(t.size)}


# ----------------------------------------------------------------------------- the plan of a run
@functools.lru_cache(maxsize=4)
def _plan_from_text(text: str):
    import yaml
    from hybrid_team_control.control.reference import FormationPlan
    from hybrid_team_control.models.params import load_tractor_trailer
    doc = yaml.safe_load(text)
    if not isinstance(doc, dict) or not isinstance(doc.get("formation"), dict):
        raise ValueError("the recorded scenario has no formation section")
    return FormationPlan.from_config(copy.deepcopy(doc["formation"]), load_tractor_trailer().d,
                                     where="recorded scenario: formation")


def run_plan(run):
    """(FormationPlan or None, why not) from the scenario YAML recorded in the run's metadata."""
    text = ((getattr(run, "metadata", None) or {}).get("hybrid_team") or {}).get("scenario_yaml")
    if not text:
        return None, "no scenario recorded in the MCAP metadata"
    try:
        return _plan_from_text(str(text)), None
    except Exception as exc:  # noqa: BLE001 - any unusable scenario falls back to the recorded offsets
        return None, f"recorded scenario unusable ({type(exc).__name__}: {exc})"


def anchor_id(agent) -> str | None:
    """The agent whose actual pose anchors this one's formation place (None: team 1's leader)."""
    if agent.role == "leader":
        return None if agent.team == 1 else "team1/leader"
    return f"team{agent.team}/leader"


def _planned_offset(plan, agent, t, anchor_heading) -> tuple:
    """(offset (N, 2), leader_frame, detour (N, 2) or None) of (29)/(30) from the plan."""
    i = agent.team
    if agent.role == "leader":
        sched, detour = plan.leader_offsets[i - 1], None
    else:
        sched = plan.follower_offsets[i - 1][agent.index - 1]
        d = plan.detours[i - 1][agent.index - 1]
        detour = None if d.is_zero else np.atleast_2d(d.evaluate(t)[0])
    off = np.atleast_2d(sched.evaluate(t)[0])
    return off, sched.frame == "leader", detour


def _recorded_offset(run, agent, anchor, t) -> np.ndarray | None:
    """World-frame offset of `agent` from its anchor on times t from /formation/reference (None: not
    recorded); samples where either offset is missing (NaN rows) are left out of the interpolation."""
    rt = np.asarray(getattr(run, "reference_t", ()), dtype=float).ravel()
    offs = getattr(run, "offsets", None) or {}
    rows = [offs.get(agent.agent_id)] + ([offs.get(anchor)] if agent.role == "follower" else [])
    if rt.size < 1 or any(r is None or np.shape(r) != (rt.size, 9) for r in rows):
        return None
    rt, *rows = _sort(rt, *[np.asarray(r, dtype=float)[:, :2] for r in rows])
    d = rows[0] - rows[1] if len(rows) == 2 else rows[0]
    ok = np.isfinite(d).all(axis=1)
    return _interp(t, rt[ok], d[ok]) if ok.any() else None


def _planar_state(agent) -> tuple:
    """(t, step, X) of the recorded states, sorted."""
    t, step, X = _sort(agent.state_t, agent.state_step, agent.state)
    return t, np.asarray(step), _rows(X)


def formation_series(run, agent, plan=None, why=None) -> dict:
    """ε(t) of (29)/(30) for one agent on its state times: {"t", "error" (N, 2), "anchor", "source",
    "detour_included"}, or {"available": False, "reason"}."""
    anchor = anchor_id(agent)
    if anchor is None:
        return {"available": False, "reason": "team 1's leader is the formation's reference (d_{0,1} = 0)"}
    if anchor not in run.agents:
        return {"available": False, "reason": f"anchor {anchor} not recorded"}
    t, step, X = _planar_state(agent)
    at, astep, A = _planar_state(run.agents[anchor])
    cols = slice(0, 2) if agent.role == "leader" else slice(12, 14)
    if t.size == 0 or X.shape[1] < cols.stop or at.size == 0 or A.shape[1] < 3:
        return {"available": False, "reason": f"no recorded states of {agent.agent_id} or of {anchor}"}
    A = align(at, astep, A, t, step)
    pos, anc, phi = X[:, cols], A[:, 0:2], A[:, 2]
    out = {"available": True, "t": t, "anchor": anchor, "equation": "(29)" if agent.role == "leader" else "(30)"}
    if plan is not None:
        off, frame, detour = _planned_offset(plan, agent, t, phi)
        if frame and agent.role == "follower":
            # the plan turns a follower's leader-frame offset with team 1's trailer heading, which its
            # own leader's reference leaves while a leader offset changes (N54): turn it by the actual
            # leader's heading relative to that reference
            phi = phi - plan.leader_input(agent.team, t)[:, 2] + plan.leader_input(1, t)[:, 2]
        out["error"] = formation_error(pos, anc, phi, off, frame, detour)
        out.update(source="scenario formation plan (recorded scenario YAML)",
                   offset_frame="leader" if frame else "world",
                   detour_included=agent.role == "follower", detour_nonzero=detour is not None)
        return out
    off = _recorded_offset(run, agent, anchor, t)
    if off is None:
        return {"available": False, "reason": f"{why or 'no plan'}; no recorded /formation/reference offsets"}
    out["error"] = formation_error(pos, anc, phi, off, False)
    out.update(source=f"recorded /formation/reference offsets as world-frame vectors ({why})",
               offset_frame="as recorded", detour_included=agent.role == "follower", detour_nonzero=None)
    return out


def _tracking_stats(agent) -> dict:
    t, pe = _sort(agent.diag_t, agent.position_error)
    pe = np.asarray(pe, dtype=float).ravel()
    return error_stats(t, pe) if pe.size == t.size and t.size else {"rms": None, "max": None, "final": None}


def formation_metrics(run) -> dict:
    """{agent_id: formation error relative to the actual anchor (RMS / max / final, m) beside the
    tracking error (the controller's position_error vs X_r, same statistics)}."""
    plan, why = run_plan(run)
    out = {}
    for aid, agent in run.agents.items():
        s = formation_series(run, agent, plan, why)
        row = {"tracking_position_m": _tracking_stats(agent)}
        if not s.get("available"):
            row.update(available=False, reason=s["reason"])
        else:
            row.update({k: v for k, v in s.items() if k not in ("t", "error")})
            row["position_m"] = error_stats(s["t"], s["error"])
            row["final_vector_m"] = [float(x) for x in s["error"][-1]]
        out[aid] = row
    return out


def formation_summary(agents: Mapping) -> dict:
    """Per role: max and mean of the formation-error RMS, max of max and of final, and the same of
    the tracking error (agents with a formation error only; frozen ones left out, listed)."""
    res = {}
    for role in ("leader", "follower"):
        mine = {k: a for k, a in agents.items()
                if a.get("role") == role and (a.get("formation_error") or {}).get("available")}
        diverged = sorted(k for k, a in mine.items() if a.get("diverged_at_s") is not None)
        rows = [a["formation_error"] for k, a in mine.items() if k not in diverged]
        if not rows:
            continue
        part = {"n_agents": len(rows), "diverged": diverged}
        for key, name in (("position_m", "formation"), ("tracking_position_m", "tracking")):
            for stat in ("rms", "max", "final"):
                v = [r[key][stat] for r in rows if r[key].get(stat) is not None]
                part[f"{name}_{stat}_max_m"] = max(v) if v else None
                if stat == "rms":
                    part[f"{name}_rms_mean_m"] = sum(v) / len(v) if v else None
        res[role] = part
    return res


# ----------------------------------------------------------------------------- report.md
def _f(x) -> str:
    return "—" if x is None else f"{x:.3g}"


def _triple(d: dict) -> str:
    return " / ".join(_f((d or {}).get(k)) for k in ("rms", "max", "final"))


def formation_markdown(m: dict) -> list:
    """The formation-error table of one run's metrics (followers vs their leader, leaders vs team 1's)."""
    lines = ["Position error relative to the anchor's *actual* pose (followers: their team's leader, (30); "
             "leaders: team 1's leader, (29)), with the offsets (and a follower's planned detour) of the "
             "formation plan, beside the tracking error ‖X − X_r‖ (controller position_error). "
             "RMS (time-weighted) / max / final over the run, m.", "",
             "| agent | anchor | tracking error [m] | formation error vs actual anchor [m] | source |",
             "|---|---|---|---|---|"]
    for aid, a in m.get("agents", {}).items():
        f = a.get("formation_error") or {}
        if not f.get("available"):
            lines.append(f"| {aid} | — | {_triple(f.get('tracking_position_m'))} | {f.get('reason', 'not computed')} | |")
            continue
        src = "plan" if f["source"].startswith("scenario") else "recorded offsets"
        dv = a.get("diverged_at_s")
        dv = f" (diverged at {dv:.2f} s)" if dv is not None else ""
        lines.append(f"| {aid}{dv} | {f['anchor']} | {_triple(f['tracking_position_m'])} | {_triple(f['position_m'])} | "
                     f"{src} |")
    for role, s in ((m.get("summary") or {}).get("formation") or {}).items():
        lines.append(f"\n{role}s: formation-error RMS max {_f(s['formation_rms_max_m'])} m (mean "
                     f"{_f(s['formation_rms_mean_m'])}), final max {_f(s['formation_final_max_m'])} m; tracking RMS "
                     f"max {_f(s['tracking_rms_max_m'])} m, final max {_f(s['tracking_final_max_m'])} m"
                     + (f" ({len(s['diverged'])} frozen agents left out)." if s.get("diverged") else "."))
    return lines
