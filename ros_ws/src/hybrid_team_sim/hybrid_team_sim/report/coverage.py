"""Certificate coverage (issue 15 item 1): how often a recorded error state lies inside the region the
stored certificate covers.

The region of a gain artifact (`certified_region`) is every coordinate the vertex systems depend on:
  scheduling  p_k = ẽ[sched_indices_k] − ẽ[sched_minus_k] (minus −1: none) in [tp_lower_k, tp_upper_k]
              (the TP box, arrays of the artifact);
  region      the further coordinates the design lets vary, ẽ[index] (− ẽ[minus_index]) in [low, high]
              (`DesignContract.region`, from the design YAML stored in `config_yaml`).
A step is inside when every coordinate present in the recorded ẽ is inside its box; a box spanning a
full turn (high − low ≥ 2π − 1e-3: "any heading") is judged on the wrapped angle and always holds.
A coordinate whose index is not in the recorded ẽ is listed as missing, never guessed.

    coverage(t, E, coords, after_t)   -> per-run fractions and per-coordinate excursions (pure)
    agent_coverage(agent, gains, t0)  -> the same for one recorded agent and its artifact
    format_region(arrays)             -> the certified region as text (for `verify-gains`)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from hybrid_team_control.control.angles import wrap_angle

from .attenuation import _gains_for
from .signals import _rows, _sort

AFTER_S = 5.0                   # coverage is also reported from this long after the start
FULL_TURN = 2.0 * math.pi - 1e-3


@dataclass(frozen=True)
class BoxCoordinate:
    """One coordinate of the certified region: e[index] − e[minus_index] (minus < 0: e[index])."""
    name: str
    index: int
    lower: float
    upper: float
    minus_index: int = -1
    kind: str = "scheduling"          # "scheduling" (TP box) | "region" (further coordinates)

    @property
    def full_turn(self) -> bool:
        return self.upper - self.lower >= FULL_TURN


def certified_region(arrays: Mapping, where: str = "gain artifact") -> list:
    """The BoxCoordinates of an artifact: the scheduling box, then the region (see the module
    docstring). ValueError (ArtifactError) when the artifact does not store them."""
    from hybrid_team_control.artifact import ArtifactError, DesignContract
    need = ("sched_indices", "sched_minus", "sched_names", "tp_lower", "tp_upper")
    lacking = [k for k in need if k not in arrays]
    if lacking:
        raise ArtifactError(f"{where}: lacks {', '.join(lacking)} (no scheduling box stored)")
    idx, minus = np.atleast_1d(arrays["sched_indices"]), np.atleast_1d(arrays["sched_minus"])
    names, lo, hi = (np.atleast_1d(arrays[k]) for k in ("sched_names", "tp_lower", "tp_upper"))
    if not len(idx) == len(minus) == len(names) == len(lo) == len(hi):
        raise ArtifactError(f"{where}: sched_* and tp_lower/tp_upper differ in length")
    out = [BoxCoordinate(str(n), int(i), float(a), float(b), int(m))
           for n, i, m, a, b in zip(names, idx, minus, lo, hi)]
    minus_of = _region_minus(arrays)
    for name, i, a, b in DesignContract.of(arrays, where).region:
        out.append(BoxCoordinate(name, i, a, b, minus_of.get((name, i), -1), "region"))
    return out


def _region_minus(arrays: Mapping) -> dict:
    """{(name, index): minus_index} of the stored design YAML's region items that have one
    (`DesignContract.region` keeps name, index and range only)."""
    import yaml
    try:
        cfg = yaml.safe_load(str(arrays["config_yaml"]))
        items = cfg["agents"][str(arrays["agent_type"])].get("region") or ()
        return {(str(r["name"]), int(r["index"])): int(r["minus_index"]) for r in items if "minus_index" in r}
    except (yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError):
        return {}


def format_region(arrays: Mapping, where: str = "gain artifact") -> str:
    """The certified region of an artifact, one coordinate a line (name, index, low, high)."""
    rows = [f"  {'kind':<10} {'coordinate':<28} {'index':>9} {'low':>9} {'high':>9}"]
    for c in certified_region(arrays, where):
        ix = f"{c.index}" if c.minus_index < 0 else f"{c.index}-{c.minus_index}"
        rows.append(f"  {c.kind:<10} {c.name:<28} {ix:>9} {c.lower:>9.4g} {c.upper:>9.4g}"
                    + ("  (full turn)" if c.full_turn else ""))
    return f"certified region of {where} (e[index] in [low, high]; a-b: e[a] - e[b]):\n" + "\n".join(rows)


# ----------------------------------------------------------------------------- the pure computation
def _values(E: np.ndarray, c: BoxCoordinate) -> np.ndarray:
    x = E[:, c.index] - (E[:, c.minus_index] if c.minus_index >= 0 else 0.0)
    return wrap_angle(x) if c.full_turn else x


def _excursion(x: np.ndarray, c: BoxCoordinate) -> np.ndarray:
    """How far beyond the box each sample lies (0 inside, inf for a non-finite sample)."""
    if c.full_turn:
        return np.where(np.isfinite(x), 0.0, np.inf)
    exc = np.maximum(np.maximum(c.lower - x, x - c.upper), 0.0)
    return np.where(np.isfinite(x), exc, np.inf)


def _worst(t, x, exc, mask) -> dict | None:
    if not mask.any() or not np.any(exc[mask] > 0):
        return None
    k = np.flatnonzero(mask)[int(np.argmax(exc[mask]))]
    v = float(x[k])
    return {"value": v if math.isfinite(v) else None, "t_s": float(t[k]), "excursion": float(exc[k])}


def _coordinate(t, x, c: BoxCoordinate, after: np.ndarray) -> tuple:
    """(the coordinate's row of `coverage`, its samples outside the box)."""
    exc = _excursion(x, c)
    out = exc > 0
    allm = np.ones(t.size, bool)
    fin = x[np.isfinite(x)]
    row = {"name": c.name, "index": c.index, "minus_index": c.minus_index, "kind": c.kind,
           "lower": c.lower, "upper": c.upper, "full_turn": c.full_turn,
           "min": float(fin.min()) if fin.size else None, "max": float(fin.max()) if fin.size else None,
           "outside_fraction": float(out.mean()) if t.size else None,
           "outside_fraction_after": float(out[after].mean()) if after.any() else None,
           "worst": _worst(t, x, exc, allm), "worst_after": _worst(t, x, exc, after)}
    for w in (row["worst"], row["worst_after"]):
        if w is not None:          # which bound it crossed (non-finite: neither)
            w["bound"] = None if w["value"] is None else ("upper" if w["value"] > c.upper else "lower")
    return row, out


def coverage(t, E, coords: Sequence[BoxCoordinate], after_t: float) -> dict:
    """Fraction of the samples (rows of E, times t) inside every box of `coords`, over the whole
    record and over t ≥ after_t; per coordinate the fraction outside and the worst excursion beyond
    its bound (value, time, how far); coordinates whose indices E lacks are listed in `missing`."""
    t = np.asarray(t, dtype=float).ravel()
    E = np.asarray(E, dtype=float)
    n = E.shape[1] if E.ndim == 2 else 0
    if E.ndim != 2 or E.shape[0] != t.size or t.size == 0:
        return {"available": False, "reason": "no recorded error_state (diagnostics)"}
    after = t >= float(after_t)
    present, missing = [], []
    for c in coords:
        bad = [i for i in (c.index, c.minus_index) if i >= n]
        if bad:
            missing.append({"name": c.name, "index": c.index, "minus_index": c.minus_index, "kind": c.kind,
                            "reason": f"index {bad[0]} not in the recorded error state ({n} coordinates)"})
        else:
            present.append(c)
    inside = np.ones(t.size, bool)
    rows = []
    for c in present:
        row, out = _coordinate(t, _values(E, c), c, after)
        inside &= ~out
        rows.append(row)
    rows.sort(key=lambda r: (-(r["outside_fraction"] or 0.0), -(r["outside_fraction_after"] or 0.0)))
    judged = {c.index for c in present} | {c.minus_index for c in present if c.minus_index >= 0}
    return {"available": True, "n_steps": int(t.size), "inside_fraction": float(inside.mean()),
            "after_t_s": float(after_t), "n_steps_after": int(after.sum()),
            "inside_fraction_after": float(inside[after].mean()) if after.any() else None,
            "complete": not missing, "n_coordinates": len(present), "missing": missing,
            "not_in_region": [i for i in range(n) if i not in judged], "coordinates": rows}


# ----------------------------------------------------------------------------- a recorded run
def run_start(run) -> float:
    """The run's first simulated time: /clock, else the first diagnostics of any agent (0 if none)."""
    clock = np.asarray(getattr(run, "clock", ()), dtype=float).ravel()
    if clock.size:
        return float(clock.min())
    ts = [float(np.min(a.diag_t)) for a in run.agents.values() if np.size(a.diag_t)]
    return min(ts) if ts else 0.0


def agent_coverage(agent, gains, t_start: float = 0.0, after_s: float = AFTER_S) -> dict:
    """`coverage` of one recorded agent's ẽ (ControllerDiagnostics.error_state) against the
    certified region of its gain artifact, whole run and from t_start + after_s."""
    try:
        g = _gains_for(agent, gains)
        if g is None:
            return {"available": False, "reason": "no gain artifact for this agent (pass --gains-dir)"}
        coords = certified_region(g, f"{agent.role} gain artifact")
    except ValueError as exc:
        return {"available": False, "reason": str(exc)}
    t, E = _sort(agent.diag_t, agent.error_state)
    res = coverage(t, _rows(E), coords, float(t_start) + float(after_s))
    if res["available"]:
        res["design_kind"] = str(g["design_kind"]) if "design_kind" in g else None
    return res


def coverage_summary(agents: Mapping, target: float = 0.99) -> dict:
    """Per role: min and mean coverage (whole run, after), agents reaching `target` after, and the
    coordinates most often outside (mean over the agents of the fraction outside after). Agents the
    simulator froze (diverged_at_s) are left out, listed in `diverged`, as in the other aggregates."""
    res = {}
    for role in ("leader", "follower"):
        mine = {k: a for k, a in agents.items() if a.get("role") == role and (a.get("coverage") or {}).get("available")}
        diverged = sorted(k for k, a in mine.items() if a.get("diverged_at_s") is not None)
        cov = {k: a["coverage"] for k, a in mine.items() if k not in diverged}
        if not cov:
            if diverged:
                res[role] = {"n_agents": 0, "diverged": diverged}
            continue
        whole = [c["inside_fraction"] for c in cov.values()]
        after = [c["inside_fraction_after"] for c in cov.values() if c["inside_fraction_after"] is not None]
        coords = {}
        for c in cov.values():
            for r in c["coordinates"]:
                key = (r["kind"], r["name"], r["index"])
                d = coords.setdefault(key, {"kind": r["kind"], "name": r["name"], "index": r["index"],
                                            "lower": r["lower"], "upper": r["upper"], "outside": [], "extreme": []})
                d["outside"].append(r["outside_fraction_after"] if r["outside_fraction_after"] is not None
                                    else r["outside_fraction"])
                d["extreme"] += [x for x in (r["min"], r["max"]) if x is not None]
        worst = []
        for d in coords.values():
            out = d.pop("outside")
            ext = d.pop("extreme")
            worst.append(dict(d, mean_outside_fraction=sum(out) / len(out),
                              min=min(ext) if ext else None, max=max(ext) if ext else None))
        worst.sort(key=lambda r: -r["mean_outside_fraction"])
        res[role] = {"n_agents": len(cov), "diverged": diverged, "target_after": target,
                     "inside_fraction_min": min(whole), "inside_fraction_mean": sum(whole) / len(whole),
                     "inside_fraction_after_min": min(after) if after else None,
                     "inside_fraction_after_mean": sum(after) / len(after) if after else None,
                     "n_reaching_target_after": sum(1 for x in after if x >= target),
                     "missing": sorted({m["name"] for c in cov.values() for m in c["missing"]}),
                     "not_in_region": sorted({i for c in cov.values() for i in c["not_in_region"]}),
                     "coordinates_most_outside": [r for r in worst if r["mean_outside_fraction"] > 0][:5]}
    return res


# ----------------------------------------------------------------------------- report.md
def _pct(x) -> str:
    return "—" if x is None else f"{100.0 * x:.1f}"


def _box(r) -> str:
    return "any" if r.get("full_turn") else f"[{r['lower']:.3g}, {r['upper']:.3g}]"


def _worst_cell(c: dict, n: int = 3) -> str:
    """The n coordinates most often outside after after_t: name (index), % of those steps outside,
    the worst value against the box; when none is outside then, the run's (marked so)."""
    for key, worst, note in (("outside_fraction_after", "worst_after", ""),
                             ("outside_fraction", "worst", f" (before {c['after_t_s']:g} s only)")):
        rows = sorted((r for r in c["coordinates"] if (r[key] or 0) > 0), key=lambda r: -r[key])[:n]
        if rows:
            cells = []
            for r in rows:
                v = (r[worst] or {}).get("value")
                cells.append(f"{r['name']} ({r['index']}): {_pct(r[key])} % out, to "
                             f"{'non-finite' if v is None else format(v, '.3g')} (box {_box(r)})")
            return "; ".join(cells) + note
    return "none"


def coverage_line(m: dict) -> str:
    """One line of a run's metrics: the smallest coverage per role, over the run / after."""
    after = m.get("config", {}).get("coverage_after_s", AFTER_S)
    parts = [f"{role}s min {_pct(c['inside_fraction_min'])} % / {_pct(c['inside_fraction_after_min'])} %"
             if c["n_agents"] else f"{role}s all frozen"
             for role, c in ((m.get("summary") or {}).get("coverage") or {}).items()]
    return f"certificate coverage (run / after {after:g} s): {', '.join(parts) or 'not computed'}"


def coverage_markdown(m: dict) -> list:
    """The certificate-coverage section of one run's metrics: a table per role."""
    agents = m.get("agents", {})
    after = m.get("config", {}).get("coverage_after_s", AFTER_S)
    lines = [f"Fraction of the control steps at which ẽ (ControllerDiagnostics.error_state) lies inside "
             f"every box of the certified region of the agent's gain artifact (scheduling box tp_lower/"
             f"tp_upper on sched_indices, and the design's region), over the run and after the first "
             f"{after:g} s (target ≥ 99 %). Worst coordinates: the most often outside after {after:g} s."]
    summ = (m.get("summary") or {}).get("coverage") or {}
    for role in ("leader", "follower"):
        rows = {k: a for k, a in agents.items() if a.get("role") == role}
        if not rows:
            continue
        lines += ["", f"| {role} | coverage [%] | after {after:g} s [%] | coordinates most often outside |",
                  "|---|---|---|---|"]
        for aid, a in rows.items():
            c = a.get("coverage") or {}
            if not c.get("available"):
                lines.append(f"| {aid} | {c.get('reason', 'not computed')} | | |")
                continue
            k = len(c["missing"])
            miss = f" ({k} coordinate{'s' if k > 1 else ''} not recorded)" if k else ""
            dv = a.get("diverged_at_s")
            dv = f" (diverged at {dv:.2f} s)" if dv is not None else ""
            lines.append(f"| {aid}{dv} | {_pct(c['inside_fraction'])}{miss} | {_pct(c['inside_fraction_after'])} | "
                         f"{_worst_cell(c)} |")
        s = summ.get(role)
        if s and s.get("diverged"):
            lines += ["", f"Left out of the {role} summary (frozen by the simulator): {', '.join(s['diverged'])}."]
        if s and s["n_agents"]:
            lines += ["", f"{role}s: coverage min {_pct(s['inside_fraction_min'])} %, mean "
                      f"{_pct(s['inside_fraction_mean'])} %; after {after:g} s min "
                      f"{_pct(s['inside_fraction_after_min'])} %, mean {_pct(s['inside_fraction_after_mean'])} %; "
                      f"{s['n_reaching_target_after']} of {s['n_agents']} agents ≥ {_pct(s['target_after'])} %."]
            if s["missing"]:
                lines.append(f"Not in the recorded error state (not judged): {', '.join(s['missing'])}.")
            if s["not_in_region"]:
                lines.append(f"Coordinates of ẽ that the stored region does not bound (not judged): "
                             f"{', '.join(str(i) for i in s['not_in_region'])}.")
    return lines
