"""Time-varying formation offsets d_{0,i}(t), d_{j,i}(t) of (29)/(30) from keyframes."""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..models.validation import as_vector, positive_scalar
from .plan_utils import _J, _check_keys, _list, _number, _out, _rot_apply, _scalar_or_rows, smoothstep


class OffsetSchedule:
    """Time-varying formation offset d(t) (29)/(30) from keyframes [(t_k, [dx, dy]), ...].

    d = d_0 before t_1; at each t_k (k >= 1) a quintic smoothstep of length transition_time moves
    d from d_{k-1} to d_k (overlapping transitions superpose), so d is C2.  frame 'world' (the
    paper's additive offsets) or 'leader' (rotated by the leader's trailer heading phi_1).
    """

    def __init__(self, keyframes, transition_time=5.0, frame: str = "world", where: str = "keyframes"):
        self.transition_time = positive_scalar("transition_time", transition_time)
        if frame not in ("world", "leader"):
            raise ValueError(f"frame: expected 'world' or 'leader', got {frame!r}")
        self.frame = frame
        kf = _list(where, keyframes)
        if not kf:
            raise ValueError(f"{where}: expected at least one keyframe")
        times, values = [], []
        for k, entry in enumerate(kf):
            w = f"{where}[{k}]"
            if not isinstance(entry, (list, tuple)) or len(entry) != 2:
                raise ValueError(f"{w}: expected [t, [dx, dy]]")
            tk = _number(f"{w}[0]", entry[0])
            if times and not tk > times[-1]:
                raise ValueError(f"{w}[0]: keyframe times must increase strictly ({tk} after {times[-1]})")
            times.append(tk)
            values.append(as_vector(f"{w}[1]", entry[1], 2))
        self.times = np.array(times)
        self.values = np.array(values)
        self._jumps = np.diff(self.values, axis=0)

    @classmethod
    def constant(cls, d=(0.0, 0.0), frame: str = "world") -> "OffsetSchedule":
        return cls([(0.0, d)], frame=frame)

    @classmethod
    def from_config(cls, spec, transition_time=5.0, where: str = "offset") -> "OffsetSchedule":
        """[dx, dy] | [[t, [dx, dy]], ...] | {keyframes: <either>, frame: world|leader, transition_time}."""
        frame, kw = "world", where
        if isinstance(spec, Mapping):
            _check_keys(spec, ["keyframes"], ["frame", "transition_time"], where)
            frame = spec.get("frame", "world")
            if frame not in ("world", "leader"):
                raise ValueError(f"{where}.frame: expected 'world' or 'leader', got {frame!r}")
            transition_time = positive_scalar(f"{where}.transition_time",
                                              spec.get("transition_time", transition_time))
            spec, kw = spec["keyframes"], f"{where}.keyframes"
        kf = _list(kw, spec)
        if len(kf) == 2 and not any(isinstance(x, (list, tuple, Mapping)) for x in kf):
            kf = [(0.0, as_vector(kw, kf, 2))]              # a constant offset
        return cls(kf, transition_time, frame, where=kw)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.values)

    def evaluate(self, t):
        """(d, dd/dt, d2d/dt2) in the schedule's own frame; each (2,) or (N, 2)."""
        scalar, tt = _scalar_or_rows(t)
        T = self.transition_time
        n = tt.size
        d = np.repeat(self.values[:1], n, axis=0)
        dd, ddd = np.zeros((n, 2)), np.zeros((n, 2))
        if self._jumps.size:
            S, S1, S2 = smoothstep((tt[:, None] - self.times[None, 1:]) / T)
            d = d + S @ self._jumps
            dd = (S1 @ self._jumps) / T
            ddd = (S2 @ self._jumps) / T ** 2
        return _out(scalar, d), _out(scalar, dd), _out(scalar, ddd)

    def world(self, t, phi=None, dphi=None, ddphi=None):
        """(d, dd, ddd) in the world frame; frame 'leader' needs the heading phi and its derivatives."""
        d, dd, ddd = self.evaluate(t)
        if self.frame == "world":
            return d, dd, ddd
        if phi is None or dphi is None or ddphi is None:
            raise ValueError("phi: a leader-frame offset needs the leader heading and its derivatives")
        scalar = np.ndim(d) == 1
        d, dd, ddd = np.atleast_2d(d), np.atleast_2d(dd), np.atleast_2d(ddd)
        f, w, a = (np.broadcast_to(np.atleast_1d(np.asarray(x, dtype=float)), (d.shape[0],))
                   for x in (phi, dphi, ddphi))
        Jd, Jdd = d @ _J.T, dd @ _J.T
        o = _rot_apply(f, d)
        do = _rot_apply(f, dd + w[:, None] * Jd)
        ddo = _rot_apply(f, ddd + 2.0 * w[:, None] * Jdd + a[:, None] * Jd - (w * w)[:, None] * d)
        return (o[0], do[0], ddo[0]) if scalar else (o, do, ddo)

