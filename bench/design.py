"""Whole-design benchmark: the paper design (design/paper.yaml) as `hybrid-team design` runs it, and
its LMIs solved the straightforward way (cvxpy + SCS, (76)/(78) as written) on the same vertices.

    .venv/bin/python bench/design.py                        # everything; naive solves capped at 300 s each
    .venv/bin/python bench/design.py --naive-limit 60       # cap each naive solve at 60 s (reported as > 60 s)
    .venv/bin/python bench/design.py --naive-vertices 32    # naive on the first 32 vertices only (said so)
    .venv/bin/python bench/design.py --only leader --kinds hinf

Stages, per agent type (leader: tractor-trailer e in R^15; follower: biped e in R^36):

    ours     sampling + TP model transformation, approximation errors (2 x 1000 random points),
             Assumption IV.1 bounds, then the LMIs exactly as the pipeline solves them: reduced
             formulation (Y_k = -Rt^-1 g^T, W only), CVXOPT conelp with the structured KKT solver,
             cutting planes as configured; every vertex certified with numpy
    naive    the same vertex matrices, D, A_-, g, Q~, R, Delta F, Delta eps, E, rho, margin and gain
             bound (W >= w_min I), written as (76)/(78): W and one Y_k per vertex, cp.bmat blocks, all
             vertices at once, the pole-region LMIs (N49) with the same Y_k, cvxpy + SCS with its
             defaults, one shot (bench/design_lmi.py's `full-SCS`), certified with numpy like ours

Each naive solve runs in its own subprocess with a wall-clock limit (--naive-limit): a solve that
does not finish is reported as "> limit" and its speed-up as a lower bound.  With --naive-vertices k
both formulations are also solved on the same first k vertices, side by side, and the output says so.
The machine is noisy (2 shared cores): read ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from design_lmi import METHODS, _fmt, _rss_mb  # noqa: E402  (reuse, not copy)

ROOT = Path(__file__).resolve().parents[1]
LMI_KEYS = ("vertices_A", "D", "Am", "g", "Qt", "R", "delta_F", "delta_eps", "lemma_rows", "w_min",
            "e0", "rho", "margin")
OPTIONAL_KEYS = ("pole_region",)   # the pole region of N49, where the design has one


# ----------------------------------------------------------------------------- one LMI case (child)
def solve_case(path: str, kind: str, method: str, nv: int) -> dict:
    """Solve the stored LMI data of one design with `method` ("naive" or "ours"), in this process."""
    import numpy as np

    from hybrid_team_control.design import lmi

    with np.load(path, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    A = a["vertices_A"][:nv] if nv else a["vertices_A"]
    from hybrid_team_control.design.lmi_regions import PoleRegion

    region = PoleRegion.from_array(a["pole_region"]) if "pole_region" in a else None
    kw = dict(margin=float(a["margin"]), lemma_rows=a["lemma_rows"], w_min=float(a["w_min"]), progress=False,
              pole_region=region)
    if method == "naive":
        kw.update(METHODS["full-SCS"])                          # full (76), cvxpy + SCS defaults, one shot
    else:
        kw.update(solver="CVXOPT_KKT", formulation="reduced", cutting_planes=bool(a["cp"]),
                  **({"n_init": int(a["cp_n_init"]), "add_per_round": int(a["cp_add"])} if a["cp"] else {}))
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    out = dict(kind=kind, method=method, L=int(A.shape[0]), rss0_mb=rss0)
    try:
        if kind == "hinf":
            r = lmi.synthesize_hinf(A, a["D"], a["Am"], a["g"], a["Qt"], a["R"], a["delta_F"],
                                    float(a["delta_eps"]), float(a["rho"]), **kw)
        else:
            r = lmi.synthesize_h2(A, a["g"], a["Qt"], a["R"], a["delta_F"], float(a["delta_eps"]), a["e0"], **kw)
        c = r.certificate
        out.update(ok=True, max_eig=c.max_block_eig, min_eig_W=c.min_eig_W, lam=c.lambda_,
                   compile_s=r.compile_time_s, solve_s=r.solve_time_s,
                   imposed=len(r.vertices_used))
    except lmi.InfeasibleDesign as e:
        out.update(ok=False, error=str(e)[:200], max_eig=e.max_eig)
    out["wall_s"] = time.perf_counter() - t0
    out["peak_rss_mb"] = _rss_mb()
    return out


def run_child(path: str, kind: str, method: str, nv: int, limit: float) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--case", f"{path}:{kind}:{method}:{nv}"]
    t0 = time.perf_counter()
    try:
        cp = subprocess.run(cmd, capture_output=True, text=True, timeout=limit)
        line = next((ln for ln in cp.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            return dict(kind=kind, method=method, ok=False, crashed=True, wall_s=time.perf_counter() - t0,
                        error=f"crashed (rc {cp.returncode}): {cp.stderr.strip().splitlines()[-1:]}")
        return json.loads(line[len("RESULT "):])
    except subprocess.TimeoutExpired:
        return dict(kind=kind, method=method, ok=False, timeout=True, wall_s=float(limit),
                    error=f"not finished within {limit:.0f} s (--naive-limit)")


# ----------------------------------------------------------------------------- ours (the pipeline)
def run_ours(config: Path, agents, kinds) -> dict:
    """design_agent as `hybrid-team design` runs it, with the stages timed from its progress log."""
    import numpy as np

    from hybrid_team_control.design import pipeline

    cfg = pipeline.load_design(config)
    res = {}
    for agent_type in agents:
        stamps = []
        t0 = time.perf_counter()
        agent = pipeline.build_agent(agent_type, cfg)
        t_build = time.perf_counter() - t0
        arrays = pipeline.design_agent(agent, cfg, kinds,
                                       progress=lambda m: stamps.append((time.perf_counter(), m)))
        total = time.perf_counter() - t0
        t_tp_msg = next(t for t, m in stamps if "TP model with" in m)
        t_lmi0 = next(t for t, m in stamps if "solving the" in m)
        any_a = next(iter(arrays.values()))
        tp_s = float(any_a["time_tp_s"])
        r = dict(build_s=t_build, tp_s=tp_s, errors_s=(t_tp_msg - t0 - t_build) - tp_s,
                 bounds_s=t_lmi0 - t_tp_msg, total_s=total, L=int(any_a["vertices_A"].shape[0]),
                 n_lmi=int(any_a["vertices_A"].shape[1]), approx_max=float(any_a["approx_error_max"]),
                 region_max=float(any_a["region_error_max"]), arrays=arrays)
        for kind, a in arrays.items():
            r[kind] = dict(lmi_s=float(a["time_lmi_s"]), max_eig=float(np.max(a["cert_max_eig"])),
                           min_eig_W=float(a["cert_min_eig_W"]), imposed=int(len(a["vertices_imposed"])),
                           lam=float(a["lambda_h2"]))
        res[agent_type] = r
    cp = cfg.cutting_planes.solver_options()
    res["_cp"] = (cp["cutting_planes"], cp.get("n_init", 4), cp.get("add_per_round", 4))
    return res


def _parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "design" / "paper.yaml"))
    ap.add_argument("--only", choices=["leader", "follower"], action="append", help="agent types")
    ap.add_argument("--kinds", choices=["hinf", "h2"], action="append")
    ap.add_argument("--naive-limit", type=float, default=300.0,
                    help="wall-clock limit per naive solve, seconds [300]")
    ap.add_argument("--naive-vertices", type=int, default=0,
                    help="solve the naive formulation (and ours, side by side) on the first k vertices only")
    ap.add_argument("--skip-naive", action="store_true")
    ap.add_argument("--json", help="write all figures to this file")
    ap.add_argument("--case", help=argparse.SUPPRESS)            # internal: path:kind:method:nv
    return ap.parse_args(argv)


def _print_ours(ours: dict, ours_total: float, agents, kinds) -> None:
    print(f"\n## ours (the pipeline, in one process): whole design {ours_total:.1f} s "
          f"(target <= 30 s: {'met' if ours_total <= 30 else 'NOT met'})")
    for agent in agents:
        r = ours[agent]
        print(f"{agent:8s} L={r['L']:4d} LMI state n={r['n_lmi']:2d}: set-up {r['build_s']:5.2f} s, sampling+TP "
              f"{r['tp_s']:5.2f} s, approximation errors (2x1000 points) {r['errors_s']:5.2f} s, "
              f"model-error bounds {r['bounds_s']:5.2f} s  (TP error max {r['approx_max']:.2e}, "
              f"region {r['region_max']:.2e})")
        for kind in kinds:
            k = r[kind]
            print(f"{'':8s} {kind:4s} LMI {k['lmi_s']:6.2f} s  max vertex eig {k['max_eig']:+.3e}  min eig W "
                  f"{k['min_eig_W']:.3e}  vertices imposed {k['imposed']}/{r['L']}"
                  + (f"  V(e0) <= {k['lam']:.4g}" if kind == "h2" else ""))
        print(f"{'':8s} total {r['total_s']:.2f} s")


def _side_by_side(ours: dict, agents, kinds, cp, n_init, add, args) -> tuple:
    """Each design's LMIs solved the naive way (and, on a vertex subset, ours again), printed as they
    finish; returns (results, naive seconds, ours seconds, whether the naive sum is a lower bound)."""
    import numpy as np

    results = {}
    print("\n## LMI solves side by side (same vertices; wall time incl. cvxpy compile / KKT set-up)", flush=True)
    naive_sum = ours_sum = 0.0
    naive_lower = False
    with tempfile.TemporaryDirectory() as tmp:
        for agent in agents:
            for kind in kinds:
                a = ours[agent]["arrays"][kind]
                p = os.path.join(tmp, f"{agent}_{kind}.npz")
                np.savez(p, cp=np.array(cp), cp_n_init=np.array(n_init), cp_add=np.array(add),
                         **{k: a[k] for k in LMI_KEYS + OPTIONAL_KEYS if k in a})
                nv = args.naive_vertices if 0 < args.naive_vertices < ours[agent]["L"] else 0
                results[(agent, kind, "nv")] = nv
                if nv:
                    ob = run_child(p, kind, "ours", nv, 10 * args.naive_limit)
                    o_s, o_eig, o_L = ob.get("wall_s"), ob.get("max_eig"), ob.get("L")
                else:
                    o_s, o_eig, o_L = ours[agent][kind]["lmi_s"], ours[agent][kind]["max_eig"], ours[agent]["L"]
                nb = run_child(p, kind, "naive", nv, args.naive_limit)
                results[(agent, kind, "naive")] = nb
                n_s = nb.get("wall_s")
                lower = bool(nb.get("timeout"))
                ratio = (n_s / o_s) if (n_s and o_s) else None
                naive_sum += n_s or 0.0
                ours_sum += o_s or 0.0
                naive_lower |= lower or not nb.get("ok", False)
                status = "certified" if nb.get("ok") else ("TIMEOUT" if lower else f"FAILED: {str(nb.get('error'))[:70]}")
                sub = f" (first {nv} of {ours[agent]['L']} vertices, both)" if nv else ""
                print(f"{agent:8s} {kind:4s} L={o_L}{sub}: "
                      f"ours {_fmt(o_s, '{:7.2f}')} s (max eig {_fmt(o_eig, '{:+.2e}')})  naive "
                      f"{'>' if lower else ' '}{_fmt(n_s, '{:7.2f}')} s (max eig {_fmt(nb.get('max_eig'), '{:+.2e}')}, "
                      f"peak {_fmt(nb.get('peak_rss_mb'), '{:.0f}')} MB, {status})  speed-up "
                      f"{'>' if lower else ''}{_fmt(ratio, '{:.1f}')}x", flush=True)
    return results, naive_sum, ours_sum, naive_lower


def main(argv=None) -> int:
    args = _parse_args(argv)
    if args.case:
        path, kind, method, nv = args.case.rsplit(":", 3)
        print("RESULT " + json.dumps(solve_case(path, kind, method, int(nv)), default=float), flush=True)
        return 0

    agents = args.only or ["leader", "follower"]
    kinds = tuple(args.kinds or ("hinf", "h2"))
    print(f"# design benchmark: {args.config}; {os.cpu_count()} cpus, load {os.getloadavg()[0]:.2f}", flush=True)
    t0 = time.perf_counter()
    ours = run_ours(Path(args.config), agents, kinds)
    ours_total = time.perf_counter() - t0
    cp, n_init, add = ours.pop("_cp")
    _print_ours(ours, ours_total, agents, kinds)
    if args.skip_naive:
        return 0

    results, naive_sum, ours_sum, naive_lower = _side_by_side(ours, agents, kinds, cp, n_init, add, args)
    pre = sum(ours[a]["total_s"] - sum(ours[a][k]["lmi_s"] for k in kinds) for a in agents)
    if not any(results[(a, k, "nv")] for a in agents for k in kinds):
        whole_naive = pre + naive_sum
        lb = ">" if naive_lower else ""
        print(f"\nwhole design: ours {ours_total:.1f} s, with the naive LMIs {lb}{whole_naive:.1f} s "
              f"(same sampling/TP/bounds {pre:.1f} s): speed-up {lb}{whole_naive / ours_total:.1f}x "
              f"(target >= 3x); LMIs alone {lb}{naive_sum / max(ours_sum, 1e-9):.1f}x")
    else:
        print("\n(some naive solves ran on a vertex subset: no whole-design ratio)")
    if args.json:
        out = {"ours_total_s": ours_total,
               "ours": {a: {k: v for k, v in ours[a].items() if k != "arrays"} for a in agents},
               "lmi": [{**results[(a, k, "naive")], "agent": a, "kind": k} for a in agents for k in kinds]}
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
