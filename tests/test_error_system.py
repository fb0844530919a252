"""Augmented error systems (31)-(52): the general form reproduces the raw agent dynamics."""
import math

import numpy as np
import pytest

from hybrid_team_control.control.error_system import FollowerErrorSystem, LeaderErrorSystem, wrap_angle
from hybrid_team_control.models.biped import S5, Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer

RNG = np.random.default_rng(11)


@pytest.fixture(scope="module")
def leader():
    return LeaderErrorSystem(TractorTrailer(load_tractor_trailer()), n_other=2)


@pytest.fixture(scope="module")
def follower():
    return FollowerErrorSystem(Biped(load_biped()), n_other=2)


def leader_sample():
    X_r = np.r_[RNG.uniform(-3, 3, 2), RNG.uniform(-math.pi, math.pi), 0.0, RNG.uniform(0, 0.3),
                RNG.uniform(-0.3, 0.3, 2), RNG.uniform(-0.1, 0.1, 2)]
    X_r[3] = X_r[2] + RNG.uniform(-0.4, 0.4)
    X0 = np.r_[X_r[:4] + RNG.uniform(-0.3, 0.3, 4), X_r[4:6] + RNG.uniform(-0.2, 0.2, 2)]
    return X0, X_r


def follower_sample(model):
    X_r = np.r_[RNG.uniform(-3, 3, 2), RNG.uniform(-math.pi, math.pi), RNG.uniform(-0.1, 0.1, 3),
                RNG.uniform(-0.05, 0.05, 3)]
    q = model.params.standing_posture + RNG.uniform(-0.15, 0.15, 12)
    Xj = np.r_[q, X_r[:3] + RNG.uniform(-0.2, 0.2, 3), RNG.uniform(-0.1, 0.1, 12)]
    return Xj, X_r


def general_form(es, e, u, r, v, X_other, coupling_gain=0.01):
    vt = np.r_[r, v + es.consistency_residual(e, r)]
    return (es.f(e) + es.input_matrix() @ u + es.disturbance_matrix(e) @ vt
            + es.coupling_matrix(e, coupling_gain) @ X_other)


def check_against_raw_dynamics(es, X, X_r, n_u, u_scale, v_scale, x_scale, tol):
    """(45)/(52) with u, r, v and couplings == the exact error derivative == the central difference of
    error_state along the raw agent dynamics (25)/(26) and the reference model (27)/(28)."""
    n_x = X.size
    e = es.error_state(X, X_r)
    u, r, v = RNG.normal(size=n_u) * u_scale, RNG.normal(size=9), RNG.normal(size=n_x) * v_scale
    X_other = RNG.normal(size=2 * n_x) * x_scale
    coupling = 0.01 * np.diag(X) @ (X_other[:n_x] + X_other[n_x:])
    exact = es.exact_derivative(e, u, r, v=v, coupling=coupling)
    assert np.abs(general_form(es, e, u, r, v, X_other) - exact).max() < tol
    Xdot = es.model.dynamics(X, es.torque(e, u)) + v + coupling
    Xr_dot = es.A_r @ X_r + es.B_r @ r
    h = 1e-6
    fd = (es.error_state(X + h * Xdot, X_r + h * Xr_dot) - es.error_state(X - h * Xdot, X_r - h * Xr_dot)) / (2 * h)
    assert np.abs(fd - exact).max() < 1e-6


def test_leader_state_maps_round_trip(leader):
    for _ in range(20):
        X0, X_r = leader_sample()
        e = leader.error_state(X0, X_r)
        assert np.allclose(leader.plant_state(e)[:2], X0[:2]) and np.allclose(leader.plant_state(e)[4:], X0[4:])
        assert np.allclose(wrap_angle(leader.plant_state(e)[2:4] - X0[2:4]), 0)
        # (34): body-frame position error has the norm of the inertial one
        assert math.isclose(np.linalg.norm(e[9:11]), np.linalg.norm(X0[:2] - X_r[:2]), rel_tol=1e-12)


def test_leader_general_form_equals_raw_dynamics(leader):
    """(45)/(52) with u, r, v and couplings == d/dt of the error computed from (25) and (27)."""
    for _ in range(20):
        X0, X_r = leader_sample()
        check_against_raw_dynamics(leader, X0, X_r, 2, 1.0, 0.1, 1.0, 1e-12)


def test_leader_control_split_gives_constant_input_matrix(leader):
    """(48)-(49): with U = ID_t(Vdot_td) + Bbar^{-1} Mbar u the velocity error obeys dV~/dt = ... + u."""
    X0, X_r = leader_sample()
    e = leader.error_state(X0, X_r)
    r = RNG.normal(size=9)
    d0 = leader.exact_derivative(e, np.zeros(2), r)
    for k in range(2):
        du = np.zeros(2)
        du[k] = 1.0
        assert np.allclose(leader.exact_derivative(e, du, r) - d0, leader.input_matrix() @ du, atol=1e-12)


def test_leader_consistent_reference_has_no_exogenous_error_input(leader):
    """For a reference state that moves consistently (pose rate = J_t V_d, velocity rate = accel
    components), the residual vanishes: f~_o alone is the nominal error dynamics (N14)."""
    X_r = np.r_[1.0, 2.0, 0.3, 0.5, 0.2, 0.1, 0.0, 0.01, -0.02]
    rate = leader.model.jacobian(X_r[:4]) @ X_r[4:6]
    Xr_dot = np.r_[rate, X_r[7:9], 0.0, 0.0, 0.0]
    r = np.linalg.solve(leader.B_r, Xr_dot - leader.A_r @ X_r)
    X0 = np.r_[X_r[:4] + [0.05, -0.02, 0.01, 0.02], X_r[4:6] + [0.01, 0.0]]
    e = leader.error_state(X0, X_r)
    assert np.abs(leader.consistency_residual(e, r)).max() < 1e-12
    # an inconsistent reference (pose components lagging) does leave a residual
    assert np.abs(leader.consistency_residual(e, r + 0.1)).max() > 0.5


def test_leader_error_dynamics_independent_of_absolute_position_and_heading(leader):
    """Translation/rotation invariance that N14 relies on: f~_o's error rows do not depend on x_d, y_d
    or on a common rotation of both headings."""
    X0, X_r = leader_sample()
    e = leader.error_state(X0, X_r)
    f0 = leader.f(e)[9:]
    e2 = e.copy()
    e2[:2] += [5.0, -7.0]
    e2[2:4] += 1.1
    assert np.abs(leader.f(e2)[9:] - f0).max() < 1e-12


def test_follower_error_dynamics_independent_of_absolute_position_and_heading(follower):
    """With XR~ in the reference body frame (N19) f~_o's error rows do not depend on a common
    translation and rotation of the reference and the robot."""
    Xj, X_r = follower_sample(follower.model)
    e = follower.error_state(Xj, X_r)
    f0 = follower.f(e)[9:]
    e2 = e.copy()
    e2[:2] += [4.0, -3.0]
    e2[2] += 1.3
    c, s = np.cos(1.3), np.sin(1.3)
    e2[3:5] = [[c, -s], [s, c]] @ e[3:5]          # desired velocity rotates with the reference
    assert np.abs(follower.f(e2)[9:] - f0).max() < 1e-9


def test_follower_state_maps_round_trip(follower):
    Xj, X_r = follower_sample(follower.model)
    e = follower.error_state(Xj, X_r)
    back = follower.plant_state(e)
    assert np.allclose(back[:12], Xj[:12]) and np.allclose(back[15:], Xj[15:])
    assert np.allclose(e[9:21], S5 @ (Xj[:12] - follower.model.params.standing_posture))


def test_follower_general_form_equals_raw_dynamics(follower):
    for _ in range(5):
        Xj, X_r = follower_sample(follower.model)
        check_against_raw_dynamics(follower, Xj, X_r, 12, 0.1, 0.01, 0.1, 1e-9)


def test_follower_desired_hybrid_velocity(follower):
    """(51): G V_leg,d = Xdot_d (G G^dagger = I) and the redundant joints keep d/dt q~_red = 0."""
    Xj, X_r = follower_sample(follower.model)
    e = follower.error_state(Xj, X_r)
    Vhd, Vhd_dot = follower.desired_hybrid_velocity(e)
    m = follower.model
    assert np.allclose(m.locomotion_map(Xj[14], Xj[:12]) @ Vhd[:8], X_r[3:6])
    qdot_d = m.joint_velocity(Xj[:12], Vhd)
    assert np.abs((S5 @ qdot_d)[8:]).max() < 1e-12
    # with V_h = V_hd and u = 0 under the nominal plant, the body follows Xdot_d exactly
    Xj2 = Xj.copy()
    Xj2[15:] = Vhd
    e2 = follower.error_state(Xj2, X_r)
    U = follower.torque(e2, np.zeros(12))
    Xdot = m.dynamics(Xj2, U)
    assert np.allclose(Xdot[12:15], X_r[3:6], atol=1e-12)
    assert np.abs((S5 @ Xdot[:12])[8:]).max() < 1e-10


def test_bad_inputs(leader, follower):
    with pytest.raises(ValueError, match="X_r0"):
        leader.error_state(np.zeros(6), np.zeros(8))
    with pytest.raises(ValueError, match="e_j"):
        follower.f(np.full(36, np.nan))


def test_leader_compiled_control_step_equals_the_composed_step(leader):
    """design/leader_kernels.py: e_0 (43), u = K e_0 (69) and U_0 = tau_inv + tau_fb (48)-(49) in
    one call, against error_state -> K -> torque; angles far from the reference (wrapping) too."""
    from hybrid_team_control.control.pdc import PDCLaw
    K = PDCLaw("design/gains/leader_hinf.npz").K0
    rng = np.random.default_rng(7)
    for k in range(200):
        X_r = rng.normal(0, 1, 9) * [3, 3, 3, 3, 0.3, 0.3, 0.1, 0.1, 0.1]
        X0 = np.r_[X_r[:4] + rng.normal(0, 0.3, 4), X_r[4:6] + rng.normal(0, 0.1, 2)]
        if k % 4 == 0:
            X0[2:4] += 2 * np.pi * rng.integers(-2, 3, 2)       # the same pose, other turns
        e, u, U = leader.control_step(X0, X_r, K)
        e_ref = leader.error_state(X0, X_r)
        u_ref = K @ e_ref
        U_ref = leader.torque(e_ref, u_ref)
        np.testing.assert_allclose(e, e_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(u, u_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(U, U_ref, rtol=1e-12, atol=1e-9)
    with pytest.raises(FloatingPointError):
        leader.control_step(np.r_[np.zeros(4), np.inf, 0.0], np.zeros(9), K)
