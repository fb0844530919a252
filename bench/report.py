"""Loading and reporting a recorded run: the rosbags decoder vs the transport codec, side by side.

    .venv/bin/python bench/report.py BAG.mcap [--out DIR] [--repeat 3] [--iter] [--no-cli]

On the same bag, in one run:
  * `load_run(decoder="rosbags")` (the reference path: rosbags AnyReader + dicts, as loading was
    before the codec), the same with the cyclic GC off (most of its time is the GC's full passes
    over the millions of message dicts it keeps), and `load_run(decoder="codec")` (raw MCAP
    records + the CDR codec, column-wise where the messages share a layout; GC paused inside):
    seconds, messages/s, ratio; the RunData compared field by field;
  * the metrics of both runs compared (must be equal);
  * `write_report` (metrics + figures + report.md) on the loaded run, and load + write_report for
    each decoder;
  * `hybrid-team report BAG --out DIR` end to end in a new process (imports included), unless
    --no-cli;
  * with --iter: `iter_messages` (the replay path, message dicts) with both decoders.
The codec timings are the best of --repeat runs (the rosbags ones run once: they are slow).
The machine's load average is printed: other jobs make every number larger.
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hybrid_team_sim.recording.bag import bag_info, iter_messages, load_run
from hybrid_team_sim.report import report as _report
from hybrid_team_sim.report.metrics import compute_metrics
from timing import best_of


def _differences(a, b, path="run", out=None) -> list:
    """Paths where two RunData (or parts) differ: values, dtypes, shapes or key order."""
    out = [] if out is None else out
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _differences(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}", out)
    elif isinstance(a, dict):
        if not isinstance(b, dict) or list(a) != list(b):
            out.append(f"{path}: keys")
        else:
            for k in a:
                _differences(a[k], b[k], f"{path}[{k!r}]", out)
    elif isinstance(a, np.ndarray):
        if not isinstance(b, np.ndarray) or a.dtype != b.dtype or a.shape != b.shape or \
                a.tobytes() != b.tobytes():
            out.append(path)
    elif type(a) is not type(b) or a != b:
        out.append(path)
    return out



def _hybrid_team() -> list:
    exe = Path(sys.executable).parent / "hybrid-team"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "hybrid_team_sim.cli"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag")
    ap.add_argument("--out", default=None, help="report directory [a temporary one, removed]")
    ap.add_argument("--repeat", type=int, default=3, help="best of N for the codec timings [3]")
    ap.add_argument("--iter", action="store_true", help="also time iter_messages with both decoders")
    ap.add_argument("--no-cli", action="store_true", help="skip the end-to-end `hybrid-team report` run")
    args = ap.parse_args(argv)

    bag = Path(args.bag)
    info = bag_info(bag)
    n = info.message_count
    tmp = None
    out = Path(args.out) if args.out else Path(tmp := tempfile.mkdtemp(prefix="bench_report_"))
    la = os.getloadavg()
    dur = (info.end_ns - info.start_ns) / 1e9 if n else 0.0
    print(f"bag {bag}: {n} messages, {len(info.topics)} topics, {dur:.1f} s recorded, "
          f"{bag.stat().st_size / 2**20:.1f} MiB{' (truncated)' if info.truncated else ''}")
    print(f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores\n")

    t_fast, run_fast = best_of(lambda: load_run(bag, decoder="codec"), args.repeat)
    t_ref, run_ref = best_of(lambda: load_run(bag, decoder="rosbags"))
    gc.disable()                      # the reference decoder without the cyclic GC's full passes
    try:
        t_ref_nogc, _ = best_of(lambda: load_run(bag, decoder="rosbags"))
    finally:
        gc.enable()
    print(f"{'load_run':<34}{'seconds':>10}{'messages/s':>14}")
    print(f"{'  decoder=rosbags (reference)':<34}{t_ref:>10.3f}{n / t_ref:>14,.0f}")
    print(f"{'  decoder=rosbags, GC off':<34}{t_ref_nogc:>10.3f}{n / t_ref_nogc:>14,.0f}")
    print(f"{'  decoder=codec (default)':<34}{t_fast:>10.3f}{n / t_fast:>14,.0f}")
    print(f"  ratio rosbags / codec: {t_ref / t_fast:.1f}x (GC off in both: {t_ref_nogc / t_fast:.1f}x)")
    diff = _differences(run_ref, run_fast)
    print(f"  RunData identical field by field: {'yes' if not diff else 'NO: ' + ', '.join(diff[:10])}")

    gains = _report.load_gains("design/gains", _report.guess_label(run_fast) or "hinf") or None
    m_ref = json.dumps(compute_metrics(run_ref, gains), sort_keys=False)
    m_fast = json.dumps(compute_metrics(run_fast, gains), sort_keys=False)
    print(f"  metrics identical (JSON text): {'yes' if m_ref == m_fast else 'NO'}\n")
    del run_ref

    label = _report.guess_label(run_fast) or "hinf"
    quiet = {"progress": None, "config": {"json_next_to_bag": False}}
    t_rep, _ = best_of(lambda: _report.write_report({label: run_fast}, out / "inproc",
                                                   {label: gains}, **quiet), args.repeat)
    print(f"{'write_report (metrics, figures, md)':<34}{t_rep:>10.3f}")
    print(f"{'load + write_report, rosbags':<34}{t_ref + t_rep:>10.3f}")
    print(f"{'load + write_report, codec':<34}{t_fast + t_rep:>10.3f}"
          f"   ratio {(t_ref + t_rep) / (t_fast + t_rep):.1f}x")

    if not args.no_cli:
        cmd = _hybrid_team() + ["report", str(bag), "--out", str(out / "cli"), "--no-bag-json"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        t_cli = time.perf_counter() - t0
        status = "ok" if proc.returncode == 0 else f"exit {proc.returncode}: {proc.stderr.strip()[-300:]}"
        print(f"{'hybrid-team report (new process)':<34}{t_cli:>10.3f}   {status}")

    if args.iter:
        t_ir, cnt_r = best_of(lambda: sum(1 for _ in iter_messages(bag, decoder="rosbags")))
        t_if, cnt_f = best_of(lambda: sum(1 for _ in iter_messages(bag, decoder="codec")), args.repeat)
        print(f"\n{'iter_messages (dicts, replay)':<34}{'seconds':>10}{'messages/s':>14}")
        print(f"{'  decoder=rosbags':<34}{t_ir:>10.3f}{cnt_r / t_ir:>14,.0f}")
        print(f"{'  decoder=codec':<34}{t_if:>10.3f}{cnt_f / t_if:>14,.0f}   ratio {t_ir / t_if:.1f}x")

    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
