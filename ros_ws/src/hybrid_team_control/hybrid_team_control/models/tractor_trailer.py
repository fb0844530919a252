"""Tractor-trailer (leader) model, Section II.A, eqs. (1)-(13), (23), (25).

Generalized coordinates X_t = [x_{t,1}, y_{t,1}, phi_{t,1}, phi_{t,0}] (1): trailer axle midpoint P1,
trailer heading, tractor heading.  Input velocities V_t = [v_{t,0}, dphi_{t,0}] (4).  The tractor
axle midpoint is P0 = P1 + d [cos phi1, sin phi1]; both axles roll without lateral slip (3).

The Euler-Lagrange model (2) is assembled from the bodies of the vehicle, each a point mass (plus
a yaw inertia) at a body-fixed offset:

    trailer COM  P1c = P1 + l_1 e1                     mass m_t1, yaw inertia I_phi1
    tractor COM  P0c = P0 + l_0 e0                     mass m_t0, yaw inertia I_phi0
    wheels       P0 +/- b n0 (left = +)                mass m_w each

with e_k = [cos phi_k, sin phi_k], n_k = [-sin phi_k, cos phi_k].  For p = P1 + R(phi1) a1 + R(phi0) a0,
dp/dX = [I2, R'(phi1) a1, R'(phi0) a0] and the velocity-product acceleration is
-R(phi1) a1 dphi1^2 - R(phi0) a0 dphi0^2, which gives M_t = sum m Jp^T Jp (+ inertias) and
H_t = sum m Jp^T (dJp Xdot) (planar: no gravity).

Reducing with J_t (6)-(11) gives a closed form that depends only on the articulation angle
delta = phi0 - phi1 (the vehicle is invariant to translation and rotation):

    Mbar = diag(m_t0 + 2 m_w + m_t1 + kappa sin^2 delta,  I_phi0 + m_t0 l_0^2 + 2 m_w b^2)
    Hbar = [kappa sin delta cos delta v ddelta - m_t0 l_0 w^2,  m_t0 l_0 v w]
    kappa = (m_t1 l_1^2 + I_phi1) / d^2 - m_t1,   ddelta = w - v sin(delta) / d

The closed form is what runs on-line; the (2)->(11) route is kept and tested against it.  The
simulator's RK4 step (`rk4_step`) runs the same flow compiled (tractor_trailer_kernels.py).
Wheel relation (5): sign convention and the half-track b are discussed in design/NOTES.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import tractor_trailer_kernels as kern
from .params import TractorTrailerParams, fingerprint, load_tractor_trailer
from .validation import as_vector, shaped_vector

N_X = 4       # X_t
N_V = 2       # V_t
N_STATE = 6   # X_0 = [X_t; V_t] (23)
N_U = 2       # wheel torques [tau_l, tau_r]


@dataclass
class _Body:
    mass: float
    yaw_inertia: float
    yaw_index: int          # which heading its yaw inertia follows (2: phi1, 3: phi0)
    a1: np.ndarray          # offset in the trailer frame
    a0: np.ndarray          # offset in the tractor frame


def _rot(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def _drot(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[-s, -c], [c, -s]])


class TractorTrailer:
    """Nominal or true tractor-trailer; all methods are pure functions of their arguments."""

    def __init__(self, params: TractorTrailerParams | None = None):
        self.params = params if params is not None else load_tractor_trailer()
        p = self.params
        self.kappa = (p.m_t1 * p.l_1 ** 2 + p.I_phi1) / p.d ** 2 - p.m_t1
        self.m_v0 = p.m_t0 + 2.0 * p.m_w + p.m_t1          # Mbar_11 at delta = 0
        self.m_w0 = p.I_phi0 + p.m_t0 * p.l_0 ** 2 + 2.0 * p.m_w * p.b ** 2   # Mbar_22
        self.Bbar = np.array([[1.0, 1.0], [-p.b, p.b]]) / p.r   # (11): J^T B, constant
        self.Bbar_inv = np.linalg.inv(self.Bbar)
        self.friction_gain = p.wheel_viscous_friction * (self.Bbar @ self.Bbar.T)   # generalized, on V
        self._bodies = [
            _Body(p.m_t1, p.I_phi1, 2, np.array([p.l_1, 0.0]), np.zeros(2)),
            _Body(p.m_t0, p.I_phi0, 3, np.array([p.d, 0.0]), np.array([p.l_0, 0.0])),
            _Body(p.m_w, 0.0, 3, np.array([p.d, 0.0]), np.array([0.0, p.b])),
            _Body(p.m_w, 0.0, 3, np.array([p.d, 0.0]), np.array([0.0, -p.b])),
        ]
        self.model_hash = fingerprint(self.params)
        self._consts = kern.constants(self)          # the model's constants for the compiled RK4 step

    # ------------------------------------------------------------------ kinematics (3)-(9)
    def constraint_matrix(self, X) -> np.ndarray:
        """A_t(X_t) of (3), 2x4: A_t Xdot = 0."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        d = self.params.d
        return np.array([[math.sin(f0), -math.cos(f0), -d * math.cos(f0 - f1), 0.0],
                         [math.sin(f1), -math.cos(f1), 0.0, 0.0]])

    def constraint_matrix_dot(self, X, Xdot) -> np.ndarray:
        """dA_t/dt along Xdot."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        _, _, w1, w0 = as_vector("Xdot_t", Xdot, N_X)
        d = self.params.d
        return np.array([[math.cos(f0) * w0, math.sin(f0) * w0, d * math.sin(f0 - f1) * (w0 - w1), 0.0],
                         [math.cos(f1) * w1, math.sin(f1) * w1, 0.0, 0.0]])

    def jacobian(self, X) -> np.ndarray:
        """J_t(X_t) of (7), 4x2: Xdot_t = J_t V_t (6)."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        c, s = math.cos(f0 - f1), math.sin(f0 - f1)
        return np.array([[math.cos(f1) * c, 0.0], [math.sin(f1) * c, 0.0],
                         [s / self.params.d, 0.0], [0.0, 1.0]])

    def jacobian_dot(self, X, V) -> np.ndarray:
        """dJ_t/dt along Xdot = J_t V (used in (9) and (11))."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        v, w = as_vector("V_t", V, N_V)
        d = self.params.d
        c, s = math.cos(f0 - f1), math.sin(f0 - f1)
        w1 = s * v / d
        dd = w - w1
        c1, s1 = math.cos(f1), math.sin(f1)
        return np.array([[-s1 * w1 * c - c1 * s * dd, 0.0],
                         [c1 * w1 * c - s1 * s * dd, 0.0],
                         [c * dd / d, 0.0], [0.0, 0.0]])

    def wheel_speeds(self, V) -> np.ndarray:
        """Wheel angular velocities [dalpha_l, dalpha_r] from V_t, inverse of (5)."""
        v, w = as_vector("V_t", V, N_V)
        b, r = self.params.b, self.params.r
        return np.array([(v - b * w) / r, (v + b * w) / r])

    def body_velocity(self, wheel_speeds) -> np.ndarray:
        """(5): V_t = [r/2 (dal + dar), r/(2b) (dar - dal)] (sign convention: design/NOTES.md)."""
        al, ar = as_vector("wheel_speeds", wheel_speeds, 2)
        b, r = self.params.b, self.params.r
        return np.array([0.5 * r * (al + ar), 0.5 * r / b * (ar - al)])

    # ------------------------------------------------------------------ Euler-Lagrange (2)
    def _point(self, body: _Body, f1: float, f0: float):
        Jp = np.zeros((2, 4))
        Jp[:, 0:2] = np.eye(2)
        Jp[:, 2] = _drot(f1) @ body.a1
        Jp[:, 3] = _drot(f0) @ body.a0
        return Jp

    def mass_matrix(self, X) -> np.ndarray:
        """M_t(X_t) of (2), 4x4 symmetric positive definite."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        M = np.zeros((4, 4))
        for body in self._bodies:
            Jp = self._point(body, f1, f0)
            M += body.mass * Jp.T @ Jp
            M[body.yaw_index, body.yaw_index] += body.yaw_inertia
        return M

    def coriolis(self, X, Xdot) -> np.ndarray:
        """H_t(X_t, Xdot_t) of (2): Coriolis and centripetal terms (planar, no gravity)."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        _, _, w1, w0 = as_vector("Xdot_t", Xdot, N_X)
        H = np.zeros(4)
        for body in self._bodies:
            Jp = self._point(body, f1, f0)
            bias = -(_rot(f1) @ body.a1) * w1 ** 2 - (_rot(f0) @ body.a0) * w0 ** 2
            H += body.mass * Jp.T @ bias
        return H

    def input_matrix(self, X) -> np.ndarray:
        """B_t(X_t) of (2), 4x2, the generalized force of the wheel torques; J_t^T B_t = Bbar."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        p = self.params
        col = np.array([math.cos(f0), math.sin(f0), p.d * math.sin(f0 - f1)])
        B = np.zeros((4, 2))
        B[:3, 0] = col
        B[:3, 1] = col
        B[3] = [-p.b, p.b]
        return B / p.r

    def reduced_via_lagrange(self, X, V):
        """(11) evaluated literally from (2): Mbar = J^T M J, Hbar = J^T (H + M dJ V), Bbar = J^T B."""
        J = self.jacobian(X)
        Xdot = J @ as_vector("V_t", V, N_V)
        M = self.mass_matrix(X)
        Mbar = J.T @ M @ J
        Hbar = J.T @ (self.coriolis(X, Xdot) + M @ self.jacobian_dot(X, V) @ V)
        return Mbar, Hbar, J.T @ self.input_matrix(X)

    # ------------------------------------------------------------------ reduced model (11)
    def reduced_mass(self, X) -> np.ndarray:
        """Mbar_t(X_t) of (11) in closed form (diagonal)."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        s = math.sin(f0 - f1)
        return np.diag([self.m_v0 + self.kappa * s * s, self.m_w0])

    def reduced_bias(self, X, V) -> np.ndarray:
        """Hbar_t(X_t, V_t) of (11) in closed form."""
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        v, w = as_vector("V_t", V, N_V)
        return self._hbar(f0 - f1, v, w)

    def _hbar(self, delta: float, v: float, w: float) -> np.ndarray:
        p = self.params
        s, c = math.sin(delta), math.cos(delta)
        dd = w - v * s / p.d
        ml = p.m_t0 * p.l_0
        return np.array([self.kappa * s * c * v * dd - ml * w * w, ml * v * w])

    def kinetic_energy(self, X0) -> float:
        x = as_vector("X_0", X0, N_STATE)
        s = math.sin(x[3] - x[2])
        return 0.5 * ((self.m_v0 + self.kappa * s * s) * x[4] ** 2 + self.m_w0 * x[5] ** 2)

    def inverse_dynamics(self, Vdot_d, V, X) -> np.ndarray:
        """ID_t of (13): tau = Bbar^{-1} (Mbar Vdot_d + Hbar) (+ friction of this parameter set)."""
        a = as_vector("Vdot_d", Vdot_d, N_V)
        V = as_vector("V_t", V, N_V)
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        delta = f0 - f1
        s = math.sin(delta)
        gen = np.array([(self.m_v0 + self.kappa * s * s) * a[0], self.m_w0 * a[1]])
        gen += self._hbar(delta, V[0], V[1]) + self.friction_gain @ V
        return self.Bbar_inv @ gen

    def acceleration(self, X, V, tau, tau_ext=None) -> np.ndarray:
        """Vdot from (11) with this parameter set's wheel friction: Mbar^{-1}(Bbar(tau+tau_ext) - Hbar - F V)."""
        V = as_vector("V_t", V, N_V)
        _, _, f1, f0 = as_vector("X_t", X, N_X)
        u = as_vector("tau", tau, N_U)
        if tau_ext is not None:
            u = u + as_vector("tau_ext", tau_ext, N_U)
        delta = f0 - f1
        s = math.sin(delta)
        rhs = self.Bbar @ u - self._hbar(delta, V[0], V[1]) - self.friction_gain @ V
        return np.array([rhs[0] / (self.m_v0 + self.kappa * s * s), rhs[1] / self.m_w0])

    # ------------------------------------------------------------------ agent form (23), (25)
    def f(self, X0) -> np.ndarray:
        """f_0(X_0) of (25): [J_t V_t; -Mbar^{-1} (Hbar + friction)]."""
        x = as_vector("X_0", X0, N_STATE)
        return self._f(x)

    def _f(self, x: np.ndarray) -> np.ndarray:
        p = self.params
        f1, f0, v, w = x[2], x[3], x[4], x[5]
        delta = f0 - f1
        s, c = math.sin(delta), math.cos(delta)
        h = self._hbar(delta, v, w)
        fr = self.friction_gain @ x[4:6]
        return np.array([math.cos(f1) * c * v, math.sin(f1) * c * v, s * v / p.d, w,
                         -(h[0] + fr[0]) / (self.m_v0 + self.kappa * s * s),
                         -(h[1] + fr[1]) / self.m_w0])

    def g(self, X0) -> np.ndarray:
        """g_0(X_0) of (25): [0; Mbar^{-1} Bbar], 6x2."""
        x = as_vector("X_0", X0, N_STATE)
        s = math.sin(x[3] - x[2])
        out = np.zeros((N_STATE, N_U))
        out[4] = self.Bbar[0] / (self.m_v0 + self.kappa * s * s)
        out[5] = self.Bbar[1] / self.m_w0
        return out

    def dynamics(self, X0, U, v=None) -> np.ndarray:
        """dX_0/dt = f_0 + g_0 U + v (25), without the coupling term (added by the simulator)."""
        x = as_vector("X_0", X0, N_STATE)
        xd = self._f(x) + self.g(x) @ as_vector("U", U, N_U)
        if v is not None:
            xd = xd + as_vector("v", v, N_STATE)
        return xd

    def rk4_step(self, X, U, w, h: float, substeps: int) -> np.ndarray:
        """The plant simulator's integration of (25) over one control period: `substeps` classical
        RK4 steps of size h of dX_0/dt = f_0 + g_0 U + w with torque U and exogenous term w held,
        in one compiled call; the same as RK4 over `dynamics`.  A non-finite input raises
        ValueError, a non-finite state FloatingPointError (PlantSimulator.advance marks the agent
        failed)."""
        X, U, w = shaped_vector("X_0", X, N_STATE), shaped_vector("U", U, N_U), shaped_vector("w", w, N_STATE)
        out = np.empty(N_STATE)
        if kern.rk4_step(X, U, w, float(h), int(substeps), self._consts, out):
            return out
        for name, value in (("X_0", X), ("U", U), ("w", w)):
            as_vector(name, value, value.shape[0])
        raise FloatingPointError("state became non-finite")

    def jacobian_f(self, X0) -> np.ndarray:
        """Analytic d f_0 / d X_0, 6x6."""
        x = as_vector("X_0", X0, N_STATE)
        p = self.params
        f1, f0, v, w = x[2], x[3], x[4], x[5]
        delta = f0 - f1
        s, c = math.sin(delta), math.cos(delta)
        c1, s1 = math.cos(f1), math.sin(f1)
        d, k, ml = p.d, self.kappa, p.m_t0 * p.l_0
        A = np.zeros((6, 6))
        # kinematic rows: J_t V
        A[0, 2] = -s1 * c * v + c1 * s * v
        A[0, 3] = -c1 * s * v
        A[0, 4] = c1 * c
        A[1, 2] = c1 * c * v + s1 * s * v
        A[1, 3] = -s1 * s * v
        A[1, 4] = s1 * c
        A[2, 2] = -c * v / d
        A[2, 3] = c * v / d
        A[2, 4] = s / d
        A[3, 5] = 1.0
        # dynamic rows: a = -(Hbar + F V) / diag(Mbar)
        dd = w - v * s / d
        m11 = self.m_v0 + k * s * s
        h1 = k * s * c * v * dd - ml * w * w
        fr = self.friction_gain
        a_v = -(h1 + fr[0, 0] * v + fr[0, 1] * w) / m11
        dh1_ddelta = k * (c * c - s * s) * v * dd - k * s * c * v * v * c / d
        da_v_ddelta = -dh1_ddelta / m11 - a_v * (2.0 * k * s * c) / m11
        A[4, 2] = -da_v_ddelta
        A[4, 3] = da_v_ddelta
        A[4, 4] = -(k * s * c * (w - 2.0 * v * s / d) + fr[0, 0]) / m11
        A[4, 5] = -(k * s * c * v - 2.0 * ml * w + fr[0, 1]) / m11
        A[5, 4] = -(ml * w + fr[1, 0]) / self.m_w0
        A[5, 5] = -(ml * v + fr[1, 1]) / self.m_w0
        return A

    def tractor_position(self, X) -> np.ndarray:
        """P0 = P1 + d e1."""
        x = as_vector("X_t", X, N_X)
        return x[:2] + self.params.d * np.array([math.cos(x[2]), math.sin(x[2])])
