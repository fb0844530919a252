"""What the bench scripts share: the best-of-N wall time of a call."""
from __future__ import annotations

import time


def best_of(fn, repeat: int = 1) -> tuple:
    """(the shortest wall time of `repeat` calls of `fn` [s], the last call's value)."""
    best, value = None, None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        value = fn()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best, value
