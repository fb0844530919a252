"""Planar curves C(u) the tractor of team 1's leader travels (the path of r_{0,1}, Section IV):
a quintic spline through waypoints or a sine."""
from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import make_interp_spline

from ..models.validation import as_vector, positive_scalar
from .plan_utils import _number


class PlanarCurve:
    """A C3+ planar curve C(u), u in [0, u_end], with C' != 0."""
    u_end: float

    def derivatives(self, u: np.ndarray):
        """(C, C', C'', C''') at u (N,), each (N, 2)."""
        raise NotImplementedError

    def tangent(self, u: np.ndarray) -> np.ndarray:
        """C'(u), (N, 2)."""
        return self.derivatives(u)[1]

    def arc_length(self, n_intervals: int = 4000) -> float:
        """Composite 8-point Gauss-Legendre quadrature of |C'|."""
        x, w = np.polynomial.legendre.leggauss(8)
        edges = np.linspace(0.0, self.u_end, n_intervals + 1)
        h = np.diff(edges)
        u = (edges[:-1, None] + 0.5 * h[:, None] * (x[None, :] + 1.0)).ravel()
        g = np.linalg.norm(self.derivatives(u)[1], axis=1).reshape(n_intervals, 8)
        return float(np.sum(0.5 * h[:, None] * w[None, :] * g))

    def _check_regular(self, where: str) -> None:
        u = np.linspace(0.0, self.u_end, 20001)
        g = np.linalg.norm(self.derivatives(u)[1], axis=1)
        mean = self.arc_length(400) / self.u_end
        if g.min() < 0.05 * mean:
            raise ValueError(f"{where}: the curve has a cusp or near-stop near u = "
                             f"{u[np.argmin(g)]:.3g} (|C'| = {g.min():.3g}); spread the points")


class SplineCurve(PlanarCurve):
    """Quintic interpolating spline through waypoints in chord length, C'' = C''' = 0 at both ends (C4)."""

    def __init__(self, points, where: str = "points"):
        P = np.asarray(points, dtype=np.float64) if _is_numeric_table(points) else None
        if P is None or P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2:
            raise ValueError(f"{where}: expected a list of at least 2 [x, y] points")
        if not np.all(np.isfinite(P)):
            raise ValueError(f"{where}: non-finite coordinates (NaN/Inf)")
        chord = np.linalg.norm(np.diff(P, axis=0), axis=1)
        if np.any(chord <= 1e-9):
            raise ValueError(f"{where}[{int(np.argmax(chord <= 1e-9)) + 1}]: repeats the previous point")
        u = np.concatenate([[0.0], np.cumsum(chord)])
        bc = [(2, [0.0, 0.0]), (3, [0.0, 0.0])]
        self.points = P
        self.u_end = float(u[-1])
        self._spl = make_interp_spline(u, P, k=5, bc_type=(bc, bc))
        self._der = [self._spl.derivative(k) for k in (1, 2, 3)]
        self._check_regular(where)

    def derivatives(self, u):
        return (self._spl(u),) + tuple(s(u) for s in self._der)

    def tangent(self, u):
        return self._der[0](u)


def _is_numeric_table(value) -> bool:
    try:
        np.asarray(value, dtype=np.float64)
        return True
    except (TypeError, ValueError):
        return False


class SineCurve(PlanarCurve):
    """C(u) = origin + R(heading) [u, A sin(2 pi u / lambda)], u in [0, length]."""

    def __init__(self, length, amplitude, wavelength, origin=(0.0, 0.0), heading=0.0, where="sine"):
        self.u_end = positive_scalar(f"{where}.length", length)
        self.amplitude = _number(f"{where}.amplitude", amplitude)
        self.k = 2.0 * math.pi / positive_scalar(f"{where}.wavelength", wavelength)
        self.origin = as_vector(f"{where}.origin", origin, 2)
        self.heading = _number(f"{where}.heading", heading)
        self._check_regular(where)

    def derivatives(self, u):
        u = np.asarray(u, dtype=np.float64)
        A, k = self.amplitude, self.k
        s, c = np.sin(k * u), np.cos(k * u)
        z, one = np.zeros_like(u), np.ones_like(u)
        local = [np.column_stack([u, A * s]), np.column_stack([one, A * k * c]),
                 np.column_stack([z, -A * k * k * s]), np.column_stack([z, -A * k ** 3 * c])]
        R = np.array([[math.cos(self.heading), -math.sin(self.heading)],
                      [math.sin(self.heading), math.cos(self.heading)]])
        out = [p @ R.T for p in local]
        out[0] = out[0] + self.origin
        return tuple(out)

