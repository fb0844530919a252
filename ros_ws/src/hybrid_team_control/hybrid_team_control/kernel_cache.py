"""numba's on-disk cache checks only the source file of the cached function itself, not the files of
the compiled functions it calls (they are inlined into its machine code).  `drop_stale` extends the
check to those: a kernel module calls it at import with the kernel modules it depends on, and its
cached code is removed when one of them is newer, so it recompiles instead of running old code."""
from __future__ import annotations

from pathlib import Path


def drop_stale(module_file: str, *dependency_files: str) -> int:
    """Delete `module_file`'s numba cache entries (``__pycache__/<stem>.*.nbi|nbc``) older than any
    dependency file; returns how many were removed."""
    src = Path(module_file)
    entries = list((src.parent / "__pycache__").glob(src.stem + ".*.nb[ic]"))
    if not entries:
        return 0
    try:
        newest = max(Path(d).stat().st_mtime for d in dependency_files)
        stale = min(e.stat().st_mtime for e in entries) < newest
    except OSError:              # raced with another process refreshing the cache
        return 0
    removed = 0
    if stale:
        for e in entries:
            try:
                e.unlink()
                removed += 1
            except OSError:
                pass
    return removed
