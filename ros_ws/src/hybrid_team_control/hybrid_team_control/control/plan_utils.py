"""Shared helpers of the reference and formation-plan modules (reference.py, Section IV): config
checks whose ValueErrors name the key path, the quintic smoothstep of the speed ramps and offset
transitions, scalar-or-rows time arguments and planar rotations."""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

_J = np.array([[0.0, -1.0], [1.0, 0.0]])       # rotation by +90 deg


def _check_keys(m: Any, required: Sequence[str], optional: Sequence[str], where: str) -> None:
    """ValueError naming the first missing or unknown key of mapping m."""
    if not isinstance(m, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(m).__name__}")
    for k in required:
        if k not in m:
            raise ValueError(f"{where}.{k}: missing key")
    allowed = set(required) | set(optional)
    unknown = sorted(str(k) for k in m if k not in allowed)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key (allowed: {sorted(allowed)})")


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return x


def _list(where: str, value: Any) -> list:
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{where}: expected a list, got {type(value).__name__}")
    return list(value)


def _matrix(name: str, value: Any, shape: tuple) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric matrix ({exc})") from None
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite entries (NaN/Inf)")
    return a


def smoothstep(tau):
    """Quintic smoothstep S(tau) on [0, 1] (clamped) with S', S'': C2, S'(0)=S'(1)=S''(0)=S''(1)=0."""
    x = np.clip(tau, 0.0, 1.0)
    return (x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2,
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x))


PLATEAU_RAMP = 0.3            # fraction of a C4 transition spent speeding up (and slowing down)


def plateau_step(tau, a: float = PLATEAU_RAMP):
    """C4 transition S(tau) on [0, 1] (clamped) and its derivatives 1..4 (NOTES N54): the rate
    S' rises along a septic smoothstep over [0, a], stays at 1/(1 - a) and falls symmetrically
    over [1 - a, 1]. S' is C3, so S is C4, every derivative 1..4 zero at both ends. Peak rate
    1/(1 - a) = 1.43 for a = 0.3 (the quintic smoothstep's is 1.875)."""
    x = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    c = 1.0 / (1.0 - a)

    def rise(y):                 # the rising ramp in its own time y = s / a, y in [0, 1]
        y2, y3 = y * y, y * y * y
        return (a * c * y ** 5 * (7.0 - 14.0 * y + 10.0 * y2 - 2.5 * y3),
                c * y ** 4 * (35.0 - 84.0 * y + 70.0 * y2 - 20.0 * y3),
                c / a * 140.0 * y3 * (1.0 - y) ** 3,
                c / a ** 2 * 420.0 * y2 * (1.0 - y) ** 2 * (1.0 - 2.0 * y),
                c / a ** 3 * 840.0 * y * (1.0 - y) * (1.0 - 5.0 * y + 5.0 * y2))
    lo, hi = x < a, x > 1.0 - a
    out = [(x - 0.5 * a) * c, np.full_like(x, c), np.zeros_like(x), np.zeros_like(x), np.zeros_like(x)]
    if np.any(lo):
        r = rise(x[lo] / a)
        for k in range(5):
            out[k][lo] = r[k]
    if np.any(hi):
        r = rise((1.0 - x[hi]) / a)
        out[0][hi] = 1.0 - r[0]
        for k in range(1, 5):
            out[k][hi] = -r[k] if k % 2 == 0 else r[k]
    inside = (x > 0.0) & (x < 1.0)
    return (out[0],) + tuple(np.where(inside, o, 0.0) for o in out[1:])


def _scalar_or_rows(t):
    t = np.asarray(t, dtype=np.float64)
    if t.ndim > 1:
        raise ValueError(f"t: expected a scalar or a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t: non-finite time")
    return t.ndim == 0, np.atleast_1d(t)


def _out(scalar: bool, a: np.ndarray) -> np.ndarray:
    return a[0] if scalar else a


def _rot_apply(phi, v):
    """R(phi) v row-wise (phi (N,), v (N, 2))."""
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])

