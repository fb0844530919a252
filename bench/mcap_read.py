"""Reading a recording's raw messages: the project's record reader vs the `mcap` library's own
readers, side by side on one file (issue 14 item 4: keep only what the library cannot do at the
needed speed).

    .venv/bin/python bench/mcap_read.py BAG.mcap [--repeat 3]

Each path yields, per channel, the log times and the serialized message bytes (no decoding):
  * ours, complete file: `mcap_records._read_raw(p, complete=True)` (the summary's chunk index,
    chunks decompressed and walked in one pass per chunk);
  * ours, record scan: `_read_raw(p, complete=False)` (what a truncated file gets: every record
    read in file order, chunks CRC-checked, a torn tail dropped);
  * `mcap.reader.make_reader(f).iter_messages()` (SeekingReader: the library's index-driven read);
  * `mcap.reader.NonSeekingReader(f).iter_messages()` (the library's streaming read);
and, on a copy of the file cut at 60 % (a recorder killed mid-run), whether each reader returns
the messages before the cut or raises. Prints seconds (best of --repeat), messages/s and the ratios
to ours, and checks that every path found the same messages.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from timing import best_of


def _ours(p: Path, complete: bool) -> dict:
    from hybrid_team_sim.recording.mcap_records import _read_raw
    raw, _ = _read_raw(p, complete)
    return {cid: (list(raw.times[cid]), raw.datas[cid]) for cid in raw.times}


def _library(p: Path, seeking: bool) -> dict:
    from mcap.reader import NonSeekingReader, make_reader
    out: dict = {}
    with open(p, "rb") as f:
        reader = make_reader(f) if seeking else NonSeekingReader(f, validate_crcs=True)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            times, datas = out.setdefault(channel.id, ([], []))
            times.append(message.log_time)
            datas.append(bytes(message.data))
    return out


def _same(a: dict, b: dict) -> bool:
    """The same messages per channel, as multisets of (log time, bytes) (file vs index order)."""
    if set(a) != set(b):
        return False
    return all(sorted(zip(a[c][0], a[c][1])) == sorted(zip(b[c][0], b[c][1])) for c in a)



PATHS = {
    "ours, complete (chunk index)": lambda p: _ours(p, True),
    "ours, record scan": lambda p: _ours(p, False),
    "mcap make_reader (seeking)": lambda p: _library(p, True),
    "mcap NonSeekingReader": lambda p: _library(p, False),
}


def _truncated_copy(p: Path, fraction: float) -> Path:
    cut = Path(tempfile.mkdtemp(prefix="bench-mcap-")) / "cut.mcap"
    shutil.copyfile(p, cut)
    with open(cut, "r+b") as f:
        f.truncate(int(os.path.getsize(p) * fraction))
    return cut


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    p = Path(a.bag)
    print(f"{p}: {p.stat().st_size / 1e6:.1f} MB; load average {os.getloadavg()[0]:.1f}")
    results = {}
    for name, fn in PATHS.items():
        dt, got = best_of(lambda fn=fn: fn(p), a.repeat)
        n = sum(len(v[0]) for v in got.values())
        results[name] = (dt, got)
        print(f"  {name:32s} {dt:7.3f} s  {n / dt / 1e3:8.0f} k messages/s  ({n} messages)")
    ref_dt, ref = results["ours, complete (chunk index)"]
    for name, (dt, got) in results.items():
        print(f"  ratio {name} / ours complete: {dt / ref_dt:5.2f}   same messages: {_same(got, ref)}")
    cut = _truncated_copy(p, 0.6)
    print(f"\ncut at 60 % ({cut.stat().st_size / 1e6:.1f} MB), as a recorder killed mid-run leaves it:")
    for name, fn in PATHS.items():
        if name == "ours, complete (chunk index)":
            continue
        try:
            got = fn(cut)
            print(f"  {name:32s} {sum(len(v[0]) for v in got.values())} messages")
        except Exception as exc:          # noqa: BLE001 - what the library does with a torn file is the point
            print(f"  {name:32s} raised {type(exc).__name__}: {str(exc)[:80]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
