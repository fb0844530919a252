"""Time-varying formation offsets d_{0,i}(t), d_{j,i}(t) of (29)/(30) from keyframes."""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..models.validation import as_vector, positive_scalar
from .plan_utils import _J, _check_keys, _list, _number, _out, _rot_apply, _scalar_or_rows, plateau_step, smoothstep

PROFILES = ("quintic", "c4")


class OffsetSchedule:
    """Time-varying formation offset d(t) (29)/(30) from keyframes [(t_k, [dx, dy]), ...].

    d = d_0 before t_1; at each t_k (k >= 1) a transition of length transition_time moves d from
    d_{k-1} to d_k (overlapping transitions superpose): a quintic smoothstep (d is C2) or, for
    profile 'c4', plateau_step (d is C4: the leaders' offsets, whose consistent reference needs
    four derivatives, N54).  frame 'world' (the paper's additive offsets) or 'leader' (rotated by
    the leader's trailer heading phi_1).
    """

    def __init__(self, keyframes, transition_time=5.0, frame: str = "world", where: str = "keyframes",
                 profile: str = "quintic"):
        self.transition_time = positive_scalar("transition_time", transition_time)
        if frame not in ("world", "leader"):
            raise ValueError(f"frame: expected 'world' or 'leader', got {frame!r}")
        if profile not in PROFILES:
            raise ValueError(f"profile: expected one of {PROFILES}, got {profile!r}")
        self.frame, self.profile = frame, profile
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
    def from_config(cls, spec, transition_time=5.0, where: str = "offset", profile: str = "quintic") -> "OffsetSchedule":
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
        return cls(kf, transition_time, frame, where=kw, profile=profile)

    @property
    def is_zero(self) -> bool:
        return not np.any(self.values)

    def changing(self, t) -> np.ndarray:
        """Where d(t) moves in its own frame: inside a transition window (t_k, t_k + T), k >= 1."""
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if not self._jumps.size:
            return np.zeros(tt.shape, bool)
        a = self.times[None, 1:]
        return np.any((tt[:, None] > a) & (tt[:, None] < a + self.transition_time), axis=1)

    def evaluate(self, t):
        """(d, dd/dt, d2d/dt2) in the schedule's own frame; each (2,) or (N, 2)."""
        scalar, tt = _scalar_or_rows(t)
        T = self.transition_time
        n = tt.size
        d = np.repeat(self.values[:1], n, axis=0)
        dd, ddd = np.zeros((n, 2)), np.zeros((n, 2))
        if self._jumps.size:
            tau = (tt[:, None] - self.times[None, 1:]) / T
            S, S1, S2 = smoothstep(tau) if self.profile == "quintic" else plateau_step(tau)[:3]
            d = d + S @ self._jumps
            dd = (S1 @ self._jumps) / T
            ddd = (S2 @ self._jumps) / T ** 2
        return _out(scalar, d), _out(scalar, dd), _out(scalar, ddd)

    def derivatives(self, t) -> list:
        """[d, d', d'', d''', d''''] in the schedule's own frame, rows (N, 2) (for profile 'c4' all
        continuous; the quintic's d''' jumps at a transition's ends)."""
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        T = self.transition_time
        out = [np.repeat(self.values[:1], tt.size, axis=0)] + [np.zeros((tt.size, 2)) for _ in range(4)]
        if self._jumps.size:
            tau = (tt[:, None] - self.times[None, 1:]) / T
            if self.profile == "c4":
                S = plateau_step(tau)
            else:
                x = np.clip(tau, 0.0, 1.0)
                inside = (tau > 0.0) & (tau < 1.0)
                S = smoothstep(tau) + (np.where(inside, 60.0 - 360.0 * x + 360.0 * x * x, 0.0),
                                       np.where(inside, -360.0 + 720.0 * x, 0.0))
            out[0] = out[0] + S[0] @ self._jumps
            for k in range(1, 5):
                out[k] = (S[k] @ self._jumps) / T ** k
        return out

    def world_derivatives(self, t, phi_derivatives=None) -> list:
        """[o, o', o'', o''', o''''] in the world frame; frame 'leader' needs the heading's
        [phi, phi', phi'', phi''', phi''''] (rows): o = R(phi) d, by Leibniz with
        R^(k) = (a_k J + b_k J^2 + c_k J^3 + e_k J^4) R (Faa di Bruno)."""
        d = self.derivatives(t)
        if self.frame == "world":
            return d
        if phi_derivatives is None:
            raise ValueError("phi: a leader-frame offset needs the leader heading and its derivatives")
        f, f1, f2, f3, f4 = (np.broadcast_to(np.atleast_1d(np.asarray(x, float)), (d[0].shape[0],))
                             for x in phi_derivatives)
        # coefficients of J^1..J^4 in R^(k) R^T, k = 0..4
        co = [(0, 0, 0, 0), (f1, 0, 0, 0), (f2, f1 ** 2, 0, 0), (f3, 3 * f1 * f2, f1 ** 3, 0),
              (f4, 4 * f1 * f3 + 3 * f2 ** 2, 6 * f1 ** 2 * f2, f1 ** 4)]

        def rot_k(k, v):              # R^(k) v = (sum_m coef_m J^m) R v, J^2 = -I, J^3 = -J, J^4 = I
            Rv = _rot_apply(f, v)
            a, b, c, e = co[k]
            if k == 0:
                return Rv
            JRv = Rv @ _J.T
            return (np.asarray(a)[..., None] - np.asarray(c)[..., None]) * JRv + \
                (np.asarray(e)[..., None] - np.asarray(b)[..., None]) * Rv
        binom = [[1], [1, 1], [1, 2, 1], [1, 3, 3, 1], [1, 4, 6, 4, 1]]
        return [sum(binom[k][j] * rot_k(j, d[k - j]) for j in range(k + 1)) for k in range(5)]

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

