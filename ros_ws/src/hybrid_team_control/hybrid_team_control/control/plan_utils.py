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

