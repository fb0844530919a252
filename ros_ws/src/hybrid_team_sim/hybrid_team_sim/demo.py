"""`hybrid-team demo` — the main job: the paper's scenario (Section VI) as the distributed node set
over DDS with the precomputed gains, recorded to MCAP, then metrics, figures and report.md.

By default both controllers run with the same seed (H-infinity, then H2, Remark 5), one after the
other; `--controller` picks one, `--duration` shortens the run, `--scenario` takes another file.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario

from .launcher import exit_codes

# the shipped paper scenario, relative to share/hybrid_team_control (installed) or to the package's
# source folder (running from the checkout); hybrid_team_control.resources finds it
DEFAULT_SCENARIO = Path("scenarios") / "paper.yaml"


def default_scenario() -> Path:
    """The installed (ament index / install prefix) or, from the checkout, the source paper scenario."""
    from hybrid_team_control import resources
    try:
        return resources.find_data(DEFAULT_SCENARIO)
    except FileNotFoundError as exc:
        raise ScenarioError(f"the shipped paper scenario was not found: {exc}") from None


def run_demo(out_dir, controller: str = "both", duration: float | None = None, scenario=None,
             domain_id: int | None = None, log=print, backend: str | None = None) -> dict:
    from .launcher import launch
    from .report.report import main as report_main

    scen = Path(scenario) if scenario else default_scenario()
    load_scenario(scen)                        # refuse a bad file (or missing gains) before anything runs
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    kinds = ["hinf", "h2"] if controller == "both" else [controller]
    bags, results = [], {}
    for kind in kinds:
        bag = out / f"{kind}.mcap"
        if bag.exists():
            bag.unlink()
        log(f"[demo] {kind}: launching the node set of {scen.name} (duration "
            f"{duration if duration else 'from the scenario'} s) ...")
        t0 = time.perf_counter()
        res = launch(scen, record=str(bag), gain_kind=kind, duration=duration, out_dir=out,
                     domain_id=domain_id, log=log, backend=backend)
        s = res["summary"] or {}
        results[kind] = {"bag": str(bag), "wall_s": time.perf_counter() - t0, "summary": s, "died": res["died"],
                         "backend": res.get("backend")}
        if not s.get("completed"):
            raise RuntimeError(f"{kind} run did not complete: {res['died'] or 'simulator stopped'}")
        bags.append(str(bag))
    log("[demo] computing metrics and figures from the recorded MCAP ...")
    sc = load_scenario(scen, check_gain_files=False).with_overrides(duration=duration)
    extra = []
    steps = sc.config.disturbance.steps
    if steps:                                  # the H-inf vs H2 comparison window: the first step load
        t0, t1 = steps[0].start, steps[0].end
        end = min(sc.duration, t1 + (t1 - t0))
        if end > t0:                           # (a load after a shortened run's end: no window)
            extra = ["--step-window", str(t0), str(end)]
    rc = report_main([*bags, "--out", str(out), "--labels", *kinds, "--gains-dir", str(sc.gains_dir),
                      *extra])
    if rc != 0:
        raise RuntimeError(f"report failed (exit {rc})")
    (out / "demo.json").write_text(json.dumps(results, indent=1))
    log(f"[demo] done: {out / 'report.md'}, {out / 'metrics.json'}, " + ", ".join(bags))
    return results


@exit_codes("hybrid-team demo")
def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="hybrid-team demo", description=__doc__.splitlines()[0])
    ap.add_argument("--controller", choices=("hinf", "h2", "both"), default="both")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's 170 s)")
    ap.add_argument("--scenario", default=None, help="scenario YAML (default: the shipped paper scenario)")
    ap.add_argument("--out", default="out/demo", help="output directory [out/demo]")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--backend", choices=("rclpy", "dds"), default=None,
                    help="transport of every node (default: rclpy where it imports, else dds)")
    a = ap.parse_args(argv)
    run_demo(a.out, a.controller, a.duration, a.scenario, a.domain_id, backend=a.backend)
    return 0
