"""LMI synthesis benchmark: straightforward cvxpy+SCS (76)/(78) vs the reduced, structured design.

    .venv/bin/python bench/design_lmi.py            # paper sizes, L = 160 (several minutes)
    .venv/bin/python bench/design_lmi.py --quick    # L = 40, CI scale
    .venv/bin/python bench/design_lmi.py --only leader --problems hinf

Synthetic vertex sets of the paper's sizes (``hybrid_team_control.design.lmi.example_vertex_set``:
error e = [reference-model states, position errors, velocity errors], g = [0; I], vertex-dependent
couplings, feasible at rho = 6.5):

    leader   n = 15, m = 2,  nv = 15, nx = 12,  L = 160
    follower n = 36, m = 12, nv = 36, nx = 135, L = 160

Methods, side by side, on the same data:

    full-SCS          (76)/(78) as written: W and one Y_k per vertex, cp.bmat, all L vertices,
                      cvxpy + SCS, one shot (no escalation) -- the straightforward implementation
    reduced-KKT       W only (Y_k = -Rt^-1 g^T), all L vertices, CVXOPT conelp + structured KKT
    reduced-KKT-cp    the same with cutting planes (few vertices, add the most violated, repeat)
    reduced-SCS       (--with-scs-reduced) reduced via cvxpy + SCS, with the certify/escalate ladder
    reduced-CLARABEL  (--methods only) reduced via cvxpy + Clarabel, one shot: dense KKT block per cone
    reduced-CVXOPT    (--methods only) reduced via cvxpy + stock CVXOPT, one shot (same iterates as
                      reduced-KKT, generic KKT solver); try a small --L (e.g. 2 or 10) for the follower

Every case runs in its own subprocess, so the memory figure is that case's peak RSS
(``ru_maxrss``; ``rss0`` is the RSS after imports).  Certificates are numpy ``eigvalsh`` of the full
blocks at the returned W, Y over all L vertices.  The machine is noisy (2 shared cores): read ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

SYSTEMS = {
    "leader": dict(n=15, m=2, nv=15, nx=12),
    "follower": dict(n=36, m=12, nv=36, nx=135),
}
METHODS = {
    "full-SCS": dict(formulation="full", solver="SCS", cutting_planes=False, escalate=False,
                     fallback=False, solver_opts={}),      # cvxpy + SCS defaults, one shot
    "reduced-KKT": dict(formulation="reduced", solver="CVXOPT_KKT", cutting_planes=False),
    "reduced-KKT-cp": dict(formulation="reduced", solver="CVXOPT_KKT", cutting_planes=True),
    "reduced-SCS": dict(formulation="reduced", solver="SCS", cutting_planes=False),
    "reduced-CLARABEL": dict(formulation="reduced", solver="CLARABEL", cutting_planes=False,
                             escalate=False, fallback=False),
    "reduced-CVXOPT": dict(formulation="reduced", solver="CVXOPT", cutting_planes=False,
                           escalate=False, fallback=False),
}
RHO = 6.5
MARGIN = 1e-3


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_case(system: str, problem: str, method: str, L: int) -> dict:
    """One case, in this process; returns a JSON-able dict."""
    import numpy as np

    from hybrid_team_control.design import lmi

    rss0 = _rss_mb()
    sz = SYSTEMS[system]
    d = lmi.example_vertex_set(L=L, seed=0, **sz)
    n, m = sz["n"], sz["m"]
    nr = n - 2 * m
    e0 = np.r_[np.zeros(nr), 0.5 * np.ones(m), 0.1 * np.ones(m)]
    kw = dict(METHODS[method])
    out = dict(system=system, problem=problem, method=method, L=L, rss0_mb=rss0)
    log = []
    t0 = time.perf_counter()
    try:
        if problem == "hinf":
            r = lmi.synthesize_hinf(d["A"], d["D"], d["Am"], d["g"], d["Qt"], d["R"], d["dF"],
                                    d["deps"], RHO, margin=MARGIN, progress=log.append, **kw)
        else:
            r = lmi.synthesize_h2(d["A"], d["g"], d["Qt"], d["R"], d["dF"], d["deps"], e0,
                                  margin=MARGIN, progress=log.append, **kw)
        c = r.certificate
        out.update(ok=True, status=r.status, solver=r.solver, formulation=r.formulation,
                   max_block_eig=c.max_block_eig, min_eig_W=c.min_eig_W,
                   cond_W=float(np.linalg.cond(r.W)), lambda_solver=r.lambda_,
                   lambda_cert=c.lambda_, vertices_used=len(r.vertices_used), rounds=r.rounds,
                   compile_s=r.compile_time_s, solve_s=r.solve_time_s, notes=r.notes,
                   attempts=[{k: a.get(k) for k in ("solver", "formulation", "internal_margin",
                                                     "status", "cert_max_eig_working")}
                             for a in r.attempts])
    except lmi.InfeasibleDesign as e:
        att = e.attempts or []
        out.update(ok=False, error=str(e), max_block_eig=e.max_eig,
                   compile_s=sum(a.get("compile_s") or 0 for a in att),
                   solve_s=sum(a.get("solve_s") or 0 for a in att),
                   attempts=[{k: a.get(k) for k in ("solver", "formulation", "internal_margin",
                                                     "status", "cert_max_eig_working")}
                             for a in att])
    out["wall_s"] = time.perf_counter() - t0
    out["peak_rss_mb"] = _rss_mb()
    out["log_tail"] = log[-3:]
    return out


def _fmt(x, f="{:.3g}"):
    return "-" if x is None else f.format(x)


def _parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="L = 40 instead of 160")
    ap.add_argument("--L", type=int, default=None, help="number of vertices (overrides --quick)")
    ap.add_argument("--only", choices=sorted(SYSTEMS), action="append", help="systems to run")
    ap.add_argument("--problems", choices=["hinf", "h2"], action="append")
    ap.add_argument("--methods", choices=sorted(METHODS), action="append")
    ap.add_argument("--with-scs-reduced", action="store_true",
                    help="also run the reduced problem with SCS (+ certify/escalate ladder)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="per case, seconds")
    ap.add_argument("--json", help="write all results to this file")
    ap.add_argument("--case", help=argparse.SUPPRESS)   # internal: system:problem:method:L
    return ap.parse_args(argv)


def _run_in_subprocess(system: str, problem: str, method: str, L: int, timeout: float,
                       env: dict) -> dict:
    """One case in its own interpreter (its own peak RSS); a crash or timeout is a failed case."""
    t0 = time.perf_counter()
    cmd = [sys.executable, os.path.abspath(__file__), "--case",
           f"{system}:{problem}:{method}:{L}"]
    try:
        cp = subprocess.run(cmd, capture_output=True, text=True,
                            timeout=timeout, env=env)
        line = next((ln for ln in cp.stdout.splitlines()
                     if ln.startswith("RESULT ")), None)
        if line is None:
            res = dict(system=system, problem=problem, method=method, L=L, ok=False,
                       error=f"crashed (rc {cp.returncode}): "
                             f"{cp.stderr.strip().splitlines()[-1:]}")
        else:
            res = json.loads(line[len("RESULT "):])
    except subprocess.TimeoutExpired:
        res = dict(system=system, problem=problem, method=method, L=L, ok=False,
                   error=f"timeout after {timeout:.0f}s")
    res["process_s"] = time.perf_counter() - t0
    return res


def _print_case(system: str, problem: str, method: str, res: dict, width: int = 15) -> None:
    cert = "CERTIFIED" if res.get("ok") else "FAILED"
    print(f"{system:8s} {problem:4s} {method:{width}s} wall {_fmt(res.get('wall_s'), '{:8.2f}')}s"
          f"  compile {_fmt(res.get('compile_s'), '{:7.2f}')}s"
          f"  solve {_fmt(res.get('solve_s'), '{:8.2f}')}s"
          f"  peak {_fmt(res.get('peak_rss_mb'), '{:6.0f}')} MB"
          f" (rss0 {_fmt(res.get('rss0_mb'), '{:.0f}')})"
          f"  max eig {_fmt(res.get('max_block_eig'), '{:+.2e}')}"
          f"  min eig W {_fmt(res.get('min_eig_W'), '{:.2e}')}"
          + (f"  V(e0) {_fmt(res.get('lambda_cert'), '{:.6g}')}" if problem == "h2"
             else "")
          + f"  vertices {res.get('vertices_used', '-')}"
          f"  {cert}", flush=True)
    if not res.get("ok"):
        print(f"         -> {res.get('error')}", flush=True)
    for note in res.get("notes") or []:
        print(f"         note: {note}", flush=True)


def _print_speedups(results: list, systems, problems, timeout: float, width: int = 15) -> None:
    """Every method against full-SCS: wall-time and memory ratios, certified margins."""
    print("\n# speed-up (wall, full-SCS / method) and certificate margin (-max block eigenvalue)")
    for system in systems:
        for problem in problems:
            base = next((r for r in results if r["system"] == system and r["problem"] == problem
                         and r["method"] == "full-SCS"), None)
            for r in results:
                if r["system"] != system or r["problem"] != problem or r["method"] == "full-SCS":
                    continue
                ratio = (base["wall_s"] / r["wall_s"]) if (base and base.get("wall_s") and
                                                          r.get("wall_s")) else None
                lower = ""
                if ratio is None and base and "timeout" in str(base.get("error")) and \
                        r.get("wall_s"):
                    ratio, lower = timeout / r["wall_s"], ">"     # lower bound
                mem = (base["peak_rss_mb"] / r["peak_rss_mb"]) if (
                    base and base.get("peak_rss_mb") and r.get("peak_rss_mb")) else None
                print(f"{system:8s} {problem:4s} {r['method']:{width}s} speed-up "
                      f"{lower}{_fmt(ratio, '{:.1f}')}x"
                      f"  memory ratio {_fmt(mem, '{:5.1f}')}x"
                      f"  margin {_fmt(None if r.get('max_block_eig') is None else -r['max_block_eig'], '{:.2e}')}"
                      f" vs full-SCS {_fmt(None if not base or base.get('max_block_eig') is None else -base['max_block_eig'], '{:.2e}')}"
                      + ("" if not base or base.get("ok") else
                         f"  (full-SCS failed: {str(base.get('error'))[:60]})"))


def main(argv=None) -> int:
    args = _parse_args(argv)
    if args.case:
        system, problem, method, L = args.case.split(":")
        print("RESULT " + json.dumps(run_case(system, problem, method, int(L))), flush=True)
        return 0

    L = args.L or (40 if args.quick else 160)
    systems = args.only or ["leader", "follower"]
    problems = args.problems or ["hinf", "h2"]
    methods = args.methods or (["full-SCS", "reduced-KKT", "reduced-KKT-cp"] +
                               (["reduced-SCS"] if args.with_scs_reduced else []))
    width = max(15, *map(len, methods))     # the method column
    env = dict(os.environ)
    results = []
    print(f"# LMI synthesis benchmark: L={L}, rho={RHO}, margin={MARGIN}; one subprocess per "
          f"case; {os.cpu_count()} cpus, load {os.getloadavg()[0]:.2f}", flush=True)
    for system in systems:
        for problem in problems:
            for method in methods:
                res = _run_in_subprocess(system, problem, method, L, args.timeout, env)
                results.append(res)
                _print_case(system, problem, method, res, width)

    _print_speedups(results, systems, problems, args.timeout, width)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
