"""Input checks shared by the models: every failure is a ValueError that names the field."""
from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np


def as_vector(name: str, value: Any, size: int) -> np.ndarray:
    """Return `value` as a finite float64 vector of length `size`, else raise ValueError naming `name`."""
    if (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,)
            and math.isfinite(value @ value)):
        return value                       # fast path for the control loop
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric vector ({exc})") from None
    if arr.ndim != 1 or arr.shape[0] != size:
        raise ValueError(f"{name}: expected a vector of length {size}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"{name}: non-finite entries (NaN/Inf) at indices {bad}")
    return arr


def shaped_vector(name: str, value: Any, size: int) -> np.ndarray:
    """The type/shape half of `as_vector`: a float64 vector of length `size` (ValueError naming
    `name` otherwise), its finiteness left to the caller (a compiled step that reports non-finite
    results, after which `as_vector` names the offending input)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,):
        return value
    return as_vector(name, value, size)


def require_keys(mapping: Mapping[str, Any], keys: Iterable[str], where: str) -> None:
    """Raise ValueError naming the first missing or unknown key of `mapping`."""
    if not isinstance(mapping, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(mapping).__name__}")
    keys = list(keys)
    missing = [k for k in keys if k not in mapping]
    if missing:
        raise ValueError(f"{where}: missing key '{missing[0]}'" + (f" (and {missing[1:]})" if len(missing) > 1 else ""))
    unknown = sorted(set(mapping) - set(keys))
    if unknown:
        raise ValueError(f"{where}: unknown key '{unknown[0]}'" + (f" (and {unknown[1:]})" if len(unknown) > 1 else ""))


def positive_scalar(name: str, value: Any, allow_zero: bool = False) -> float:
    """A finite float > 0 (or >= 0), else ValueError naming `name`."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")
    return x
