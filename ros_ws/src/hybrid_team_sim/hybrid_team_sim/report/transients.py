"""Per-quantity statistics of an error or torque signal over time windows (Section VI): the
transient (settling) time, steady-state RMS/peak/mean, control effort and the step-load window's
peak deviation (Figs. 6-13)."""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from .numerics import _in_windows, _interp, _norm, _sqnorm, _t, clip_series, energy, integral, kept_intervals


def transient_time(t, err, band: float = 0.1, exclude: Iterable = ()) -> float | None:
    """Transient (settling) time: the first time after which ‖err‖ stays within `band` until the end
    of the record (Section VI, "transient responses ... around 0s-40s").

    The crossing is located by linear interpolation between the last out-of-band sample and the
    next one; samples inside the `exclude` windows (e.g. the step load) are not tested.  Returns
    t[0] if the error is always within the band, None if the last tested sample is outside it
    (never settles) or there is no sample.
    """
    t = _t(t)
    e = _norm(err)
    if t.size == 0:
        return None
    tested = ~_in_windows(t, exclude)
    out = np.flatnonzero(tested & (e > band))
    if out.size == 0:
        return float(t[0])
    k = int(out[-1])
    last_tested = int(np.flatnonzero(tested)[-1])
    if k == last_tested:
        return None
    if tested[k + 1] and e[k] != e[k + 1]:
        frac = (e[k] - band) / (e[k] - e[k + 1])
        return float(t[k] + min(max(frac, 0.0), 1.0) * (t[k + 1] - t[k]))
    return float(t[k + 1])


def window_stats(t, x, t0=None, t1=None, exclude: Iterable = ()) -> dict:
    """Time-weighted RMS, peak and mean of ‖x‖ over [t0, t1] minus the `exclude` windows.

    rms = sqrt(∫‖x‖²dt / T) with T the kept duration (trapezoidal, nonuniform-safe; the plain sample
    RMS for a single sample), peak = max ‖x‖ over the kept samples.  None values when no sample is
    kept.  Used for the steady-state errors after the transient (Figs. 6-8).
    """
    t = _t(t)
    out = {"rms": None, "peak": None, "mean": None, "duration_s": 0.0, "n_samples": 0}
    if t.size == 0:
        return out
    lo = t[0] if t0 is None else max(float(t0), t[0])
    hi = t[-1] if t1 is None else min(float(t1), t[-1])
    if hi < lo:
        return out
    sq = _sqnorm(x)
    nrm = np.sqrt(sq)
    pieces = kept_intervals(lo, hi, exclude)
    mask = np.zeros(t.shape, dtype=bool)
    for a, b in pieces:
        mask |= (t >= a) & (t <= b)
    n = int(mask.sum())
    if n == 0:
        return out
    dur = float(sum(b - a for a, b in pieces))
    if dur > 0:
        rms = math.sqrt(max(sum(integral(t, sq, a, b) for a, b in pieces), 0.0) / dur)
        mean = sum(integral(t, nrm, a, b) for a, b in pieces) / dur
    else:
        rms, mean = float(np.sqrt(np.mean(sq[mask]))), float(np.mean(nrm[mask]))
    return {"rms": rms, "peak": float(nrm[mask].max()), "mean": float(mean), "duration_s": dur, "n_samples": n}


def control_effort(t, U, t0=None, t1=None) -> dict:
    """Control effort: energy ∫‖U‖²dt, its RMS sqrt(∫‖U‖²dt / T), the RMS of each channel and the
    peak |U_i| over [t0, t1] (torques of (46)/(47); Fig. 10)."""
    U = np.asarray(U, dtype=float)
    t = _t(t)
    if t.size == 0 or U.size == 0:
        return {"energy": None, "rms": None, "rms_per_channel": None, "peak_abs": None, "duration_s": 0.0}
    U2 = U[:, None] if U.ndim == 1 else U
    tt, uu = clip_series(t, U2, t0, t1)
    if tt.size == 0:
        return {"energy": None, "rms": None, "rms_per_channel": None, "peak_abs": None, "duration_s": 0.0}
    dur = float(tt[-1] - tt[0])
    en = energy(tt, uu)
    if dur > 0:
        per = [math.sqrt(max(integral(tt, uu[:, k] ** 2), 0.0) / dur) for k in range(uu.shape[1])]
        rms = math.sqrt(en / dur)
    else:
        per = [float(abs(v)) for v in uu[0]]
        rms = float(np.linalg.norm(uu[0]))
    return {"energy": en, "rms": rms, "rms_per_channel": per, "peak_abs": float(np.abs(uu).max()),
            "duration_s": dur}


def step_peak_deviation(t, err, window=(60.0, 70.0), baseline_span: float = 0.5) -> dict:
    """Peak deviation of an error signal inside the step-load window (Figs. 11-13: 60-65 s load,
    compared between the H-infinity and H2 schemes).

    baseline = the mean of err over [t0 - baseline_span, t0) (its value just before the window; the
    value interpolated at t0 if no sample falls there); peak_deviation = max over the samples in
    [t0, t1] of ‖err(t) - baseline‖.  The window is clipped to the run; None when it holds no sample.
    """
    t = _t(t)
    e = np.asarray(err, dtype=float)
    w0, w1 = float(window[0]), float(window[1])
    res = {"window_s": [w0, w1], "baseline": None, "peak_deviation": None, "time_of_peak_s": None,
           "n_samples": 0, "clipped": False, "reason": None}
    if t.size == 0:
        res["reason"] = "no samples"
        return res
    if w0 > t[-1] or w1 < t[0]:
        res["reason"] = f"window {w0:g}-{w1:g} s outside the run ({t[0]:g}-{t[-1]:g} s)"
        return res
    c0, c1 = max(w0, t[0]), min(w1, t[-1])
    res["window_s"], res["clipped"] = [c0, c1], bool(c0 != w0 or c1 != w1)
    before = (t >= c0 - baseline_span) & (t < c0)
    if before.any():
        base = e[before].mean(axis=0)
    else:
        base = _interp(c0, t, e)
    inside = (t >= c0) & (t <= c1)
    if not inside.any():
        res["reason"] = "no sample inside the window"
        return res
    dev = _norm(e[inside] - base)
    k = int(np.argmax(dev))
    res.update(baseline=np.asarray(base).tolist(), peak_deviation=float(dev[k]),
               time_of_peak_s=float(t[inside][k]), n_samples=int(inside.sum()))
    return res

