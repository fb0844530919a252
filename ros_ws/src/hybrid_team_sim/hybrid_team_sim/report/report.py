"""`hybrid-team report BAG.mcap [BAG2.mcap] --out DIR`: metrics.json, the figures, the animation
(formation.mp4 or .gif, animation.py; --no-animation) and report.md.

    write_report(runs, out_dir, gains_by_label=None, config=None) -> dict
    main(argv) -> int          (the CLI module dispatches `hybrid-team report ...` here)

metrics.json goes to out_dir (all runs, the comparison, the figure list) and, per run, as
<bag stem>.metrics.json next to the MCAP (turn off with json_next_to_bag: false / --no-bag-json).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import functools
import json
import os
import sys
from pathlib import Path
from typing import Mapping

from . import animation as _animation
from . import figures as _figures
from .coverage import coverage_line, coverage_markdown
from .formation_error import formation_markdown
from .metrics import DEFAULT_CONFIG, METHOD, compare_runs, compute_metrics, jsonable

REPORT_DEFAULTS = {
    "snapshots": [0.0, 80.0, 170.0],   # formation snapshot times of Fig. 5 (clipped to the run)
    "obstacles": None,                 # [(center, radius), ...]; None: from the scenario metadata
    "json_next_to_bag": True,          # also write <bag stem>.metrics.json beside each MCAP
    "early_s": 10.0,                   # Figs. 9-10 show the first early_s seconds
    "team": None,                      # team of Figs. 6-13 (None: team 3 or the last team)
    "figures": None,                   # name prefixes of the figures to draw (None: all)
    "animation": True,                 # formation.mp4 (ffmpeg on PATH) or .gif of the first run
    "animation_fps": None,             # None: 10 (GIF) / 20 (MP4)
    "animation_max_frames": 200,       # longer runs are subsampled in time
}


def _progress(msg: str) -> None:
    print(f"[report] {msg}", flush=True)


def split_config(config: Mapping | None) -> tuple:
    """(metrics config, report config) from one mapping; a nested "metrics" mapping is merged in.
    Unknown keys are a ValueError naming them."""
    config = dict(config or {})
    mcfg = dict(config.pop("metrics", None) or {})
    rcfg = dict(REPORT_DEFAULTS)
    for k, v in config.items():
        if k in REPORT_DEFAULTS:
            rcfg[k] = v
        elif k in DEFAULT_CONFIG:
            mcfg[k] = v
        else:
            raise ValueError(f"report config: unknown key '{k}' (report: {', '.join(REPORT_DEFAULTS)}; "
                             f"metrics: {', '.join(DEFAULT_CONFIG)})")
    return mcfg, rcfg


# ----------------------------------------------------------------------------- scenario metadata
def _scenario(run) -> dict:
    try:
        text = (getattr(run, "metadata", None) or {}).get("hybrid_team", {}).get("scenario_yaml")
        return _parse_scenario(text) if text else {}
    except Exception:  # noqa: BLE001 - metadata is optional
        return {}


@functools.lru_cache(maxsize=8)
def _parse_scenario(text: str) -> dict:
    """The scenario YAML as a dict ({} if it is not a mapping), parsed once per text (read-only:
    callers only look keys up)."""
    import yaml
    doc = yaml.safe_load(text)
    return doc if isinstance(doc, dict) else {}


def _find_key(doc, key):
    if isinstance(doc, dict):
        if key in doc:
            return doc[key]
        for v in doc.values():
            found = _find_key(v, key)
            if found is not None:
                return found
    elif isinstance(doc, list):
        for v in doc:
            found = _find_key(v, key)
            if found is not None:
                return found
    return None


def obstacles_from_run(run) -> list:
    """Circular obstacles [(center, radius)] of the scenario YAML recorded in the MCAP metadata
    (any `obstacles: [{center, radius}]` list in it); [] when absent."""
    obs = _find_key(_scenario(run), "obstacles")
    out = []
    for o in obs or []:
        try:
            out.append(((float(o["center"][0]), float(o["center"][1])), float(o["radius"])))
        except (KeyError, TypeError, IndexError, ValueError):
            continue
    return out


def guess_label(run) -> str | None:
    """"hinf" / "h2" when the recorded metadata or scenario says which gains the run used."""
    meta = (getattr(run, "metadata", None) or {}).get("hybrid_team", {}) or {}
    for key in ("controller", "design_kind", "gains_kind", "gains"):
        v = meta.get(key)
        if v is None:
            v = _find_key(_scenario(run), key)
        if isinstance(v, str) and v.lower() in ("hinf", "h2"):
            return v.lower()
    return None


# ----------------------------------------------------------------------------- gains
def find_gains_dir(path) -> Path | None:
    """`path` if it exists, else the same relative path under the data roots (the checkout when
    running from it, then the installed share/hybrid_team_control: `resources.data_roots`)."""
    p = Path(path)
    if p.is_dir():
        return p
    if not p.is_absolute():
        from hybrid_team_control import resources
        for root in resources.data_roots():
            if (root / p).is_dir():
                return root / p
    return None


def load_gains(gains_dir, label: str) -> dict:
    """{"leader": arrays, "follower": arrays} of <type>_<label>.npz in gains_dir (those present)."""
    from hybrid_team_control.artifact import artifact_name, load_artifact
    out = {}
    d = find_gains_dir(gains_dir)
    if d is None:
        return out
    for kind in ("leader", "follower"):
        p = d / artifact_name(kind, label)
        if p.exists():
            out[kind] = load_artifact(p)
    return out


# ----------------------------------------------------------------------------- markdown
def _f(x, fmt=".3g") -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, float)):
        return format(x, fmt)
    return str(x)


def _get(d, *path):
    for p in path:
        if not isinstance(d, dict):
            return None
        d = d.get(p)
    return d


def metrics_table(m: dict) -> list:
    lines = ["| agent | transient [s] | pos RMS [m] | pos peak [m] | heading RMS [rad] | vel RMS | "
             "torque RMS | step Δpos [m] | att. ratio (53) | ≤ ρ² |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for aid, a in m["agents"].items():
        if not a.get("available"):
            lines.append(f"| {aid} | {a.get('reason', 'no data')} | | | | | | | | |")
            continue
        ss = a["steady_state"]
        att = a.get("attenuation") or {}
        dv = a.get("diverged_at_s")
        lines.append("| " + " | ".join([
            aid, (f"diverged at {dv:.2f} s" if dv is not None else
                  _f(_get(a, "transient", "time_s"), ".1f") if a["transient"]["settled"] else "not settled"),
            _f(_get(ss, "position_m", "rms")), _f(_get(ss, "position_m", "peak")),
            _f(_get(ss, "heading_rad", "rms")), _f(_get(ss, "velocity", "rms")),
            _f(_get(a, "effort", "torque", "rms")),
            _f(_get(a, "step_window", "position_m", "peak_deviation")),
            _f(att.get("ratio")) if att.get("available") else "—",
            _f(att.get("below_rho_squared")) if att.get("available") else "—"]) + " |")
    s = m["summary"]
    at = s["attenuation"]
    lines += ["", f"Summary: transient max {_f(s['transient_time_max_s'], '.1f')} s (band "
              f"{m['config']['band_m']:g} m, all settled: {_f(s['all_settled'])}); steady position RMS max "
              f"{_f(s['steady_position_rms_max_m'])} m, peak max {_f(s['steady_position_peak_max_m'])} m; "
              f"step-window peak deviation max {_f(s['step_peak_deviation_max_m'])} m; attenuation ratio mean "
              f"{_f(at['mean_ratio'])} (max {_f(at['max_ratio'])}, {at['n']} agents) vs ρ² = "
              f"{_f(at['rho_squared'])}, all below: {_f(at['all_below_rho_squared'])}.",
              "Heading: leader φ̃₁ (trailer), follower φ̃; velocity: leader ṽ (tractor speed error), follower "
              "planar velocity error (m/s)."]
    if s.get("n_diverged"):
        lines += ["", f"Diverged: {s['n_diverged']} of {s['n_agents']} agents were frozen by the simulator "
                  "(plant.divergence_bound; their rows describe a fallen robot) and are left out of the summary: "
                  + ", ".join(f"{k} at {v:.2f} s" for k, v in s["diverged"].items()) + "."]
    return lines


def comparison_table(c: dict, labels=("H∞", "H2")) -> list:
    w = c.get("step_window_s")
    lines = [f"Step window {w[0]:g}-{w[1]:g} s: peak deviation from the value just before the window; "
             "ratio = H∞ / H2 (< 1: H∞ deviates less)." if w else "", "",
             "| agent | H∞ Δpos [m] | H2 Δpos [m] | ratio | H∞ Δvel | H2 Δvel | ratio |",
             "|---|---|---|---|---|---|---|"]
    for aid, r in c["agents"].items():
        p, v = r["position_m"], r["velocity"]
        dv = {k: x for k, x in (r.get("diverged_at_s") or {}).items() if x is not None}
        note = "; ".join(f"{'H∞' if k == 'hinf' else 'H2'} diverged at {x:.2f} s" for k, x in dv.items())
        lines.append(f"| {aid} | {_f(p['hinf'])} | {_f(p['h2'])} | {note or _f(p['ratio_hinf_over_h2'])} | "
                     f"{_f(v['hinf'])} | {_f(v['h2'])} | {'—' if note else _f(v['ratio_hinf_over_h2'])} |")
    s = c["summary"]
    n = s.get("n_compared", s["n_agents"])
    lines += ["", f"Max over agents: H∞ {_f(s['position_peak_max_hinf_m'])} m, H2 {_f(s['position_peak_max_h2_m'])} m "
              f"(ratio {_f(s['position_ratio_of_max'])}); mean per-agent ratio {_f(s['position_ratio_mean'])}; "
              f"H∞ smaller for {s['agents_hinf_smaller']} of {n} agents"
              + (f" ({len(s['diverged'])} agents diverged in a run, left out)." if s.get("diverged") else ".")]
    return lines


def _coupling_note(m: dict) -> str:
    srcs = {}
    for a in m["agents"].values():
        att = a.get("attenuation") or {}
        if att.get("available"):
            srcs.setdefault(att["coupling_source"], []).append(a)
    if not srcs:
        return "attenuation not computed (no gain artifacts or diagnostics)"
    return "; ".join(f"{k}: {len(v)} agents" for k, v in srcs.items())


def write_markdown(path: Path, runs: Mapping, metrics: dict, comparison, figs: dict, skipped: dict,
                   extra=()) -> Path:
    out = ["# Hybrid-team run report", "",
           f"Generated {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M:%S UTC')}.", "",
           "| label | recording | time [s] | agents | truncated |", "|---|---|---|---|---|"]
    for label, m in metrics.items():
        r = m["run"]
        out.append(f"| {label} | `{r['path']}` | {_f(r['t_start_s'], '.2f')}–{_f(r['t_end_s'], '.2f')} | "
                   f"{r['n_agents']} | {_f(r['truncated'])} |")
    for label, m in metrics.items():
        out += ["", f"## Metrics: {label}", ""] + metrics_table(m)
        out.append(f"Coupling term of (53): {_coupling_note(m)}.")
        out += ["", f"### Certificate coverage: {label}", ""] + coverage_markdown(m)
        out += ["", f"### Formation relative to the actual leaders: {label}", ""] + formation_markdown(m)
    if comparison is not None:
        out += ["", "## H∞ vs H2 in the step window", ""] + comparison_table(comparison)
    out += ["", "## Figures", ""]
    for name, f in figs.items():
        rel = os.path.relpath(f["path"], path.parent)
        out += [f"### {f['caption']}", "", f"![{f['caption']}]({rel})", ""]
    if skipped:
        out += ["## Skipped figures", ""] + [f"- `{k}`: {v}" for k, v in skipped.items()] + [""]
    out += list(extra) + ["## How the metrics were computed", ""] + [f"- **{k}**: {v}" for k, v in METHOD.items()]
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- the report
def write_report(runs: Mapping, out_dir, gains_by_label: Mapping | None = None,
                 config: Mapping | None = None, progress=_progress) -> dict:
    """Metrics, figures and report.md of runs {label: RunData} into out_dir.

    gains_by_label: {label: gains} as `compute_metrics` takes them ({"leader": arrays, "follower":
    arrays} or per agent id).  config: metrics keys (metrics.DEFAULT_CONFIG) and report keys
    (REPORT_DEFAULTS), flat or with a nested "metrics" mapping.  The H∞/H2 comparison is made when
    the labels "hinf" and "h2" are both present.

    Returns {"out_dir", "metrics_json", "report_md", "bag_json": [...], "figures": {...},
    "skipped": {...}, "metrics": {label: ...}, "comparison": ... or None, "animation": ... or None}.
    """
    if not runs:
        raise ValueError("write_report: no runs")
    progress = progress or (lambda msg: None)
    mcfg, rcfg = split_config(config)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    gains_by_label = gains_by_label or {}
    metrics = {}
    for label, run in runs.items():
        progress(f"metrics {label}: {len(run.agents)} agents from {run.path}")
        m = compute_metrics(run, gains_by_label.get(label), mcfg)
        m["label"] = label
        metrics[label] = m
        s = m["summary"]
        progress(f"  {label}: transient max {_f(s['transient_time_max_s'], '.1f')} s, steady position RMS max "
                 f"{_f(s['steady_position_rms_max_m'])} m, attenuation ratio mean "
                 f"{_f(s['attenuation']['mean_ratio'])}")
        progress(f"  {label}: {coverage_line(m)}")
    comparison = None
    if "hinf" in metrics and "h2" in metrics:
        comparison = compare_runs(metrics["hinf"], metrics["h2"])
        cs = comparison["summary"]
        progress(f"H∞ vs H2 step-window peak (max): {_f(cs['position_peak_max_hinf_m'])} m vs "
                 f"{_f(cs['position_peak_max_h2_m'])} m")
    obstacles = rcfg["obstacles"]
    if obstacles is None:
        obstacles = obstacles_from_run(next(iter(runs.values())))
    step = metrics[next(iter(metrics))]["config"]["step_window"]
    progress(f"figures -> {out_dir}")
    fig = _figures.make_figures(runs, out_dir, snapshots=rcfg["snapshots"], obstacles=obstacles,
                                step_window=step, early_s=float(rcfg["early_s"]), team=rcfg["team"],
                                progress=lambda msg: progress("  " + msg), only=rcfg["figures"])
    anim = _animation.report_animation(runs, out_dir, rcfg, obstacles, mcfg.get("hitch_length"),
                                       progress=lambda msg: progress("  " + msg))
    doc = jsonable({"generated": _dt.datetime.now(_dt.timezone.utc).isoformat(), "runs": metrics,
                    "comparison": comparison, "figures": fig["figures"], "skipped_figures": fig["skipped"],
                    "animation": anim})
    mj = out_dir / "metrics.json"
    mj.write_text(json.dumps(doc, indent=2, ensure_ascii=False), encoding="utf-8")
    progress(f"wrote {mj}")
    bag_json = []
    if rcfg["json_next_to_bag"]:
        for label, run in runs.items():
            p = Path(str(run.path))
            target = (p / "metrics.json") if p.is_dir() else (p.with_suffix(".metrics.json") if p.is_file() else None)
            if target is None:
                continue
            try:
                single = {"runs": {label: metrics[label]}, "comparison": comparison}
                target.write_text(json.dumps(jsonable(single), indent=2, ensure_ascii=False), encoding="utf-8")
                bag_json.append(str(target))
                progress(f"wrote {target}")
            except OSError as exc:
                progress(f"could not write {target}: {exc}")
    md = write_markdown(out_dir / "report.md", runs, metrics, comparison, fig["figures"], fig["skipped"],
                        _animation.foxglove_note(runs, anim, out_dir))
    progress(f"wrote {md}")
    return {"out_dir": str(out_dir), "metrics_json": str(mj), "report_md": str(md), "bag_json": bag_json,
            "figures": fig["figures"], "skipped": fig["skipped"], "metrics": metrics, "comparison": comparison,
            "animation": anim}


# ----------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hybrid-team report",
                                description="Metrics (JSON), figures (PNG) and report.md from recorded MCAPs.")
    p.add_argument("bags", nargs="+", metavar="BAG.mcap", help="one run, or two (H∞ and H2) to compare")
    p.add_argument("--out", default=None, help="output directory [<first bag's folder>/report]")
    p.add_argument("--labels", nargs="+", default=None,
                   help="one label per bag [from the recording's metadata, else hinf h2]")
    p.add_argument("--gains-dir", default="design/gains",
                   help="gain artifacts <type>_<label>.npz for the attenuation of (53) [design/gains]")
    p.add_argument("--config", default=None, help="YAML/JSON with metrics and report keys")
    p.add_argument("--band", type=float, default=None, help="transient band on the position error [m] [0.1]")
    p.add_argument("--step-window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                   help="step-load window [s] [60 70]")
    p.add_argument("--snapshots", type=float, nargs="+", default=None, help="Fig. 5 snapshot times [0 80 170]")
    p.add_argument("--figures", nargs="+", default=None, metavar="PREFIX",
                   help="draw only the figures whose names start with these (e.g. fig05 step) [all]")
    p.add_argument("--no-bag-json", action="store_true", help="do not write <bag>.metrics.json beside the MCAP")
    p.add_argument("--no-animation", action="store_true", help="do not write formation.mp4 / formation.gif")
    return p


def _labels(args, runs_in_order) -> list:
    n = len(runs_in_order)
    if args.labels:
        if len(args.labels) != n:
            raise ValueError(f"--labels: {len(args.labels)} labels for {n} bags")
        if len(set(args.labels)) != n:
            raise ValueError("--labels: labels must be distinct")
        return list(args.labels)
    guessed = [guess_label(r) for r in runs_in_order]
    if all(guessed) and len(set(guessed)) == n:
        return guessed
    default = ["hinf", "h2"] + [f"run{k}" for k in range(3, n + 1)]
    return default[:n]


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from ..recording.bag import load_run
    except ImportError as exc:
        print(f"hybrid-team report: error: the MCAP loader is not available ({exc})", file=sys.stderr)
        return 2
    try:
        config = {}
        if args.config:
            import yaml
            cfg_path = Path(args.config)
            if not cfg_path.exists():
                raise ValueError(f"{cfg_path}: config file not found")
            config = yaml.safe_load(cfg_path.read_text()) or {}
            if not isinstance(config, dict):
                raise ValueError(f"{cfg_path}: expected a mapping")
        if args.band is not None:
            config["band_m"] = args.band
        if args.step_window is not None:
            config["step_window"] = list(args.step_window)
        if args.snapshots is not None:
            config["snapshots"] = list(args.snapshots)
        if args.figures is not None:
            config["figures"] = list(args.figures)
        if args.no_bag_json:
            config["json_next_to_bag"] = False
        if args.no_animation:
            config["animation"] = False
        split_config(config)                       # unknown keys fail before any loading
        loaded = []
        for bag in args.bags:
            if not Path(bag).exists():
                raise ValueError(f"{bag}: no such file")
            _progress(f"loading {bag}")
            run = load_run(bag)
            counts = getattr(run, "message_counts", {}) or {}
            _progress(f"  {len(run.agents)} agents, {sum(counts.values())} messages"
                      + (" (truncated recording)" if getattr(run, "truncated", False) else ""))
            loaded.append(run)
        labels = _labels(args, loaded)
        runs = dict(zip(labels, loaded))
        gains = {}
        for label in labels:
            g = load_gains(args.gains_dir, label)
            if g:
                _progress(f"gains {label}: {', '.join(sorted(g))} from {find_gains_dir(args.gains_dir)}")
            else:
                _progress(f"gains {label}: none found in {args.gains_dir} (attenuation of (53) not computed)")
            gains[label] = g or None
        out = Path(args.out) if args.out else Path(args.bags[0]).resolve().parent / "report"
        res = write_report(runs, out, gains, config)
    except ValueError as exc:
        print(f"hybrid-team report: error: {exc}", file=sys.stderr)
        return 2
    _progress(f"done: {res['report_md']} ({len(res['figures'])} figures, {len(res['skipped'])} skipped)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
