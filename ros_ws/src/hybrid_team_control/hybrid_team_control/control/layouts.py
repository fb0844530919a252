"""The leader (27) and follower (28) reference layouts in R^9, offsets in them ((29)/(30)) and the
follower-layout motion of a leader's trailer point (J_t, (7)); see reference.py for the layouts."""
from __future__ import annotations

import math

import numpy as np

from ..models.validation import positive_scalar
from .plan_utils import _J

N_R = 9
LEADER_LAYOUT = ("x1", "y1", "phi1", "phi0", "v0", "dphi0", "dphi1", "dv0", "ddphi0")
FOLLOWER_LAYOUT = ("x", "y", "phi", "dx", "dy", "dphi", "ddx", "ddy", "ddphi")


def leader_layout_offset(d) -> np.ndarray:
    """(29): a planar offset d (2,) or (N, 2) in the leader layout, [dx, dy, 0, ..., 0]."""
    d = np.asarray(d, dtype=np.float64)
    out = np.zeros(d.shape[:-1] + (N_R,))
    out[..., 0:2] = d
    return out


def follower_layout_offset(d, dd, ddd) -> np.ndarray:
    """(30): offset and its derivatives in the follower layout, [dx, dy, 0, ddx, ddy, 0, d2dx, d2dy, 0]."""
    d = np.asarray(d, dtype=np.float64)
    out = np.zeros(d.shape[:-1] + (N_R,))
    out[..., 0:2], out[..., 3:5], out[..., 6:8] = d, dd, ddd
    return out


def trailer_planar_from_leader(r0, hitch_length: float) -> np.ndarray:
    """Follower-layout motion of the trailer point P1 (heading phi_1) from a leader-layout r_0 (27).

    dP1 = v0 cos(delta) e1 (J_t, (7)), ddP1 = (dv0 cos - v0 sin ddelta) e1 + v0 cos dphi1 n1,
    ddphi1 = (dv0 sin delta + v0 cos delta ddelta) / d, delta = phi0 - phi1.
    """
    d = positive_scalar("hitch_length", hitch_length)
    r = np.asarray(r0, dtype=np.float64)
    scalar = r.ndim == 1
    if scalar and r.shape == (N_R,) and math.isfinite(r @ r):      # one sample: the control loop
        x1, y1, f1, f0, v, w0, w1, a, _ = r.tolist()
        c, s, ddl = math.cos(f0 - f1), math.sin(f0 - f1), w0 - w1
        ex, ey = math.cos(f1), math.sin(f1)
        at, an = a * c - v * s * ddl, v * c * w1          # along e1 and along n1 = (-ey, ex)
        return np.array([x1, y1, f1, v * c * ex, v * c * ey, w1, at * ex - an * ey, at * ey + an * ex,
                         (a * s + v * c * ddl) / d])
    r = np.atleast_2d(r)
    if r.shape[1] != N_R or not np.all(np.isfinite(r)):
        raise ValueError(f"r0: expected finite leader-layout rows of length {N_R}, got shape {np.shape(r0)}")
    x1, y1, f1, f0, v, w0, w1, a, _ = r.T
    dl = f0 - f1
    c, s = np.cos(dl), np.sin(dl)
    e1 = np.column_stack([np.cos(f1), np.sin(f1)])
    n1 = e1 @ _J.T
    ddl = w0 - w1
    out = np.empty_like(r)
    out[:, 0], out[:, 1], out[:, 2] = x1, y1, f1
    out[:, 3:5] = (v * c)[:, None] * e1
    out[:, 5] = w1
    out[:, 6:8] = (a * c - v * s * ddl)[:, None] * e1 + (v * c * w1)[:, None] * n1
    out[:, 8] = (a * s + v * c * ddl) / d
    return out[0] if scalar else out

