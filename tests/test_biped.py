"""12-joint biped (follower) model, Section II.B: (14)-(22), (24), (26)."""
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from hybrid_team_control.models import biped as biped_module
from hybrid_team_control.models.biped import S5, Biped
from hybrid_team_control.models.params import DATA, load_biped

RNG = np.random.default_rng(7)
# Operating region of Assumption II.B.1 around the standing posture (paper joint order):
# yaw, roll, pitch, knee, ankle pitch, ankle roll offsets [rad].
HALF_WIDTH = np.repeat([0.3, 0.2, 0.3, 0.35, 0.4, 0.3], 2)


@pytest.fixture(scope="module")
def nominal():
    return Biped(load_biped())


@pytest.fixture(scope="module")
def true_plant():
    return Biped(load_biped(true_plant=True))


def random_q(model, n):
    return model.params.standing_posture + RNG.uniform(-1, 1, size=(n, 12)) * HALF_WIDTH


def random_state(model, n):
    q = random_q(model, n)
    XR = RNG.uniform([-2, -2, -math.pi], [2, 2, math.pi], size=(n, 3))
    Vh = RNG.uniform(-0.3, 0.3, size=(n, 12))
    return np.hstack([q, XR, Vh])


def central_difference(fun, x, h=1e-6):
    return np.column_stack([(fun(x + h * e) - fun(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def test_mass_matrix_symmetric_positive_definite(nominal, true_plant):
    for model in (nominal, true_plant):
        for q in random_q(model, 100):
            M = model.mass_matrix(q)
            assert np.array_equal(M, M.T)
            assert np.linalg.eigvalsh(M).min() > 1e-4


def test_rnea_equals_mass_matrix_times_acceleration_plus_bias(nominal, true_plant):
    """M_R qdd + H_R = RNEA(q, qd, qdd) to 1e-9 (14)."""
    for model in (nominal, true_plant):
        for q in random_q(model, 50):
            qd, qdd = RNG.normal(size=12), RNG.normal(size=12)
            assert np.abs(model.mass_matrix(q) @ qdd + model.bias(q, qd) - model.rnea(q, qd, qdd)).max() < 1e-9


def test_forward_dynamics_inverts_rnea(true_plant):
    for q in random_q(true_plant, 20):
        qd, tau = RNG.normal(size=12), RNG.normal(size=12)
        qdd = true_plant.forward_dynamics(q, qd, tau)
        assert np.abs(true_plant.rnea(q, qd, qdd) - tau).max() < 1e-9


def test_gravity_torque_matches_potential_energy_gradient(nominal):
    """H_R(q, 0) = dU/dq with U = -sum m_i g . c_i (independent check of the Pinocchio model)."""
    model, data = nominal.model, nominal.data

    def potential(q):
        pin.centerOfMass(model, data, nominal.to_pin(q))
        return -data.mass[0] * nominal.params.gravity @ data.com[0]
    for q in random_q(nominal, 5):
        assert np.abs(central_difference(potential, q) - nominal.bias(q, np.zeros(12))).max() < 1e-7


def test_task_jacobian_matches_ankle_kinematics(nominal):
    """(15): V_leg = J_b S_1 qdot is the ankle velocity (finite differences of the ankle positions and
    of the shank yaw), and does not depend on the four redundant joints."""
    for q in random_q(nominal, 10):
        qd = RNG.normal(size=12)
        h = 1e-6
        V = nominal.task_jacobian(q) @ qd[:8]
        dp = (nominal.ankle_positions(q + h * qd) - nominal.ankle_positions(q - h * qd)) / (2 * h)
        assert np.abs(dp - V.reshape(2, 4)[:, :3]).max() < 1e-8
        q2 = q.copy()
        q2[8:] += 0.3
        assert np.abs(nominal.task_jacobian(q2) - nominal.task_jacobian(q)).max() < 1e-14
        Jb = nominal.task_jacobian(q)
        assert np.all(Jb[:4, [1, 3, 5, 7]] == 0) and np.all(Jb[4:, [0, 2, 4, 6]] == 0)


def test_compiled_kinematics_match_pinocchio(true_plant):
    """biped_kernels (the run-time path) against Pinocchio's frame kinematics, at random postures
    well away from the standing one: J_b, ankle points, foot yaw, classical ankle accelerations."""
    m = true_plant
    rng = np.random.default_rng(7)
    P = biped_module.PAPER_OF_PIN
    for _ in range(20):
        q = m.params.standing_posture + 0.4 * rng.standard_normal(12)
        qd, qdd = rng.standard_normal(12), rng.standard_normal(12)
        Jb, ank, yaw = m.task_kinematics(q)
        J_pin = m._kinematics(q[P])
        rot = [m.data.oMf[f].rotation for f in m.ankle_frames]
        assert np.abs(Jb - J_pin).max() < 1e-13
        assert np.abs(ank - m._ankles()).max() < 1e-13
        assert np.abs(yaw - [math.atan2(R[1, 0], R[0, 0]) for R in rot]).max() < 1e-13
        acc = m.ankle_acceleration(q, qd, qdd)
        assert np.abs(acc - m._bias_accel(q[P], qd[P], qdd[P])).max() < 1e-12


def _rel_err(a, ref):
    return np.abs(a - ref).max() / max(1.0, np.abs(ref).max())


@pytest.mark.parametrize("which", ["nominal", "true_plant"])
def test_compiled_dynamics_match_pinocchio(which, request):
    """biped_kernels' per-leg CRBA / RNEA bias / Cholesky forward dynamics (the simulator's path)
    against pin.crba, pin.nonLinearEffects and pin.aba (paper order), friction as in (14)."""
    m = request.getfixturevalue(which)
    kern = biped_module.kern
    rng = np.random.default_rng(11)
    P = biped_module.PAPER_OF_PIN
    M, h, qdd = np.empty((12, 12)), np.empty(12), np.empty(12)
    for _ in range(25):
        q = m.params.standing_posture + 0.4 * rng.standard_normal(12)
        qd, tau = 2.0 * rng.standard_normal(12), 5.0 * rng.standard_normal(12)
        kern.joint_space_dynamics(q, qd, m.leg_dynamics, M, h)
        M_pin = pin.crba(m.model, m.data, q[P])
        M_pin = m.matrix_to_paper(np.triu(M_pin) + np.triu(M_pin, 1).T)
        assert _rel_err(M, M_pin) < 1e-10 and np.array_equal(M, M.T)
        assert _rel_err(h, m.to_paper(pin.nonLinearEffects(m.model, m.data, q[P], qd[P]))) < 1e-10
        kern.forward_dynamics(q, qd, tau - m.friction * qd, m.leg_dynamics, qdd)
        assert _rel_err(qdd, m.forward_dynamics(q, qd, tau)) < 1e-10


def test_dynamics_constants_refuse_an_unsupported_model(nominal):
    model = pin.Model(nominal.model)
    model.jointPlacements[3] = pin.SE3(pin.utils.rotate("z", 0.1), model.jointPlacements[3].translation)
    with pytest.raises(ValueError, match="left_hip_pitch"):
        biped_module.kern.dynamics_constants(model)


def _reference_flow(m, x, U):
    """Biped._flow as it was before the compiled dynamics: kernel kinematics, pin.aba."""
    P, Q = biped_module.PAPER_OF_PIN, biped_module.PIN_OF_PAPER
    kern = biped_module.kern
    q, Vh = x[0:12], x[15:27]
    out = np.empty(27)
    O, A, ank = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6)
    qdot = out[0:12]
    kern.flow_kinematics(q, Vh, m.leg_geometry, m.params.stance_switch_width, float(x[14]),
                         qdot, out[12:15], O, A, ank)
    vp = qdot[P]
    qdd = pin.aba(m.model, m.data, q[P], vp, U[P] - m.friction * vp)[Q]
    kern.ankle_acceleration(O, A, ank, qdot, qdd, out[15:23])
    out[23:27] = qdd[8:]
    return out


def _reference_rk4(m, x, U, w, h, n):
    """PlantSimulator.advance's RK4 loop over the reference flow."""
    with np.errstate(over="raise", invalid="raise"):
        for _ in range(n):
            k1 = _reference_flow(m, x, U) + w
            k2 = _reference_flow(m, x + 0.5 * h * k1, U) + w
            k3 = _reference_flow(m, x + 0.5 * h * k2, U) + w
            k4 = _reference_flow(m, x + h * k3, U) + w
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


@pytest.mark.parametrize("which", ["nominal", "true_plant"])
def test_fused_rk4_step_matches_python_rk4_over_pinocchio(which, request):
    """Biped.rk4_step (one compiled call per control period) = the RK4 loop over Biped.dynamics
    with pin.aba that the simulator ran before, to 1e-10; Biped.dynamics itself likewise."""
    m = request.getfixturevalue(which)
    rng = np.random.default_rng(5)
    for i, x in enumerate(random_state(m, 24)):
        U = m.inverse_dynamics(np.zeros(12), x[15:], x[:12]) + rng.standard_normal(12)
        w = 0.1 * rng.standard_normal(27)
        assert _rel_err(m.dynamics(x, U), _reference_flow(m, x, U)) < 1e-10
        h, n = (0.005, 2) if i % 2 else (0.0025, 4)
        ref = _reference_rk4(m, x, U, w, h, n)
        assert _rel_err(m.rk4_step(x, U, w, h, n), ref) < 1e-10
        assert not np.array_equal(ref, x)


def test_fused_rk4_step_reports_failures(nominal):
    x = random_state(nominal, 1)[0]
    with pytest.raises(ValueError, match="U: non-finite"):
        nominal.rk4_step(x, np.full(12, np.nan), np.zeros(27), 0.005, 2)
    with pytest.raises(ValueError, match="w: non-finite"):
        nominal.rk4_step(x, np.zeros(12), np.r_[np.zeros(26), np.inf], 0.005, 2)
    with pytest.raises(ValueError, match="U"):
        nominal.rk4_step(x, np.zeros(11), np.zeros(27), 0.005, 2)
    singular = np.r_[np.zeros(15), np.ones(12)]          # straight knees: J_b singular
    with pytest.raises(np.linalg.LinAlgError, match="II.B.1"):
        nominal.rk4_step(singular, np.zeros(12), np.zeros(27), 0.005, 2)
    with pytest.raises((FloatingPointError, np.linalg.LinAlgError)):
        for _ in range(50):                               # absurd torques: the state diverges
            x = nominal.rk4_step(x, np.full(12, 1e9), np.zeros(27), 0.005, 2)


def test_task_jacobian_well_conditioned_over_operating_region(nominal):
    """Assumption II.B.1: J_b square and well conditioned over the operating region."""
    conds = [np.linalg.cond(nominal.task_jacobian(q)) for q in random_q(nominal, 2000)]
    assert max(conds) < 200.0
    # ... and it is the knee that matters: a straight knee is singular
    q = nominal.params.standing_posture.copy()
    q[[4, 5, 6, 7]] = 0.0
    assert np.linalg.cond(nominal.task_jacobian(q)) > 1e12


def test_extended_jacobian_and_its_time_derivative(nominal):
    """(17)/(18): qdot = J_E V_h, and dJ_E/dt V_h = [-J_b^{-1} dJ_b J_b^{-1} V_leg; 0] equals the
    finite-difference derivative of J_E along the motion."""
    for x in random_state(nominal, 10):
        q, Vh = x[:12], x[15:]
        JE = nominal.extended_inverse_jacobian(q)
        qd = nominal.joint_velocity(q, Vh)
        assert np.allclose(JE @ Vh, qd)
        assert np.allclose(nominal.hybrid_velocity(q, qd), Vh)
        h = 1e-6
        fd = (nominal.extended_inverse_jacobian(q + h * qd) - nominal.extended_inverse_jacobian(q - h * qd)) / (2 * h)
        Jb_inv = JE[:8, :8]
        analytic = -Jb_inv @ nominal.jacobian_dot_times(q, qd)
        assert np.abs(fd[:8, :8] @ Vh[:8] - analytic).max() < 1e-7
        assert np.abs(fd[8:]).max() == 0.0


def test_locomotion_map_right_inverse(nominal):
    for x in random_state(nominal, 20):
        G = nominal.locomotion_map(x[14], x[:12])
        Gd = nominal.locomotion_right_inverse(x[14], x[:12])
        assert G.shape == (3, 8) and Gd.shape == (8, 3)
        assert np.abs(G @ Gd - np.eye(3)).max() < 1e-12


def test_stance_ankle_does_not_slip():
    """(16): with the left foot lower (stance), integrating dX_R = G V_leg together with the joint motion
    keeps the left ankle's world position fixed: G is exact no-slip kinematics."""
    import dataclasses
    nominal = Biped(dataclasses.replace(load_biped(), stance_switch_width=1e-5))   # sharp stance switch
    q0 = nominal.params.standing_posture.copy()
    q0[7] += 0.6                                           # right knee more bent: right foot lifted
    x0 = np.r_[q0, 0.3, -0.1, 0.4]
    qdot_of_t = lambda t: 0.1 * np.sin(t + np.arange(12))

    def rhs(t, x):
        q = x[:12]
        qd = qdot_of_t(t)
        Vleg = nominal.task_jacobian(q) @ qd[:8]
        return np.r_[qd, nominal.locomotion_map(x[14], q) @ Vleg]
    sol = solve_ivp(rhs, (0, 1.0), x0, rtol=1e-11, atol=1e-12)
    assert sol.success

    def left_ankle_world(x):
        p = nominal.ankle_positions(x[:12])[0]
        c, s = math.cos(x[14]), math.sin(x[14])
        return np.array([x[12] + c * p[0] - s * p[1], x[13] + s * p[0] + c * p[1]])
    wl, wr, _ = nominal.stance_weights(nominal.ankle_positions(q0).ravel())
    assert wl > 1 - 1e-9
    drift = np.abs(left_ankle_world(sol.y[:, -1]) - left_ankle_world(x0)).max()
    assert drift < 1e-6
    # the body itself did move
    assert np.linalg.norm(sol.y[12:14, -1] - x0[12:14]) > 1e-3


@pytest.mark.parametrize("which", ["nominal", "true_plant"])
def test_pinocchio_jacobian_of_fj_matches_central_differences(which, request):
    model = request.getfixturevalue(which)
    for x in random_state(model, 8):
        fd = central_difference(model.f, x)
        A = model.jacobian_f(x)
        assert np.abs(A - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())


def test_gj_is_the_input_jacobian(nominal):
    for x in random_state(nominal, 5):
        fd = central_difference(lambda u: nominal.dynamics(x, u), np.zeros(12))
        assert np.allclose(fd, nominal.g(x), atol=1e-7)
        assert np.allclose(nominal.f(x) + nominal.g(x) @ np.ones(12), nominal.dynamics(x, np.ones(12)))


def test_computed_torque_reproduces_desired_acceleration(nominal):
    """(22): with the nominal plant, tau = ID_R(dV_hd, V_h, q) gives dV_h/dt = dV_hd to 1e-8."""
    for x in random_state(nominal, 50):
        a_d = RNG.normal(size=12)
        tau = nominal.inverse_dynamics(a_d, x[15:], x[:12])
        assert np.abs(nominal.dynamics(x, tau)[15:] - a_d).max() < 1e-8


def test_redundant_joints_keep_the_foot_parallel_to_the_torso(nominal):
    """(39) with S5 of design/NOTES.md: qtilde_red = 0  <=>  sole rotation is a pure yaw."""
    for q in random_q(nominal, 20):
        qt = S5 @ q
        qt[8:] = 0.0
        q_upright = np.linalg.solve(S5, qt)
        for R in nominal.sole_rotations(q_upright):
            assert abs(R[2, 2] - 1.0) < 1e-12
    q = nominal.params.standing_posture.copy()
    q[10] += 0.1
    assert nominal.sole_rotations(q)[0][2, 2] < 1 - 1e-4


def test_urdf_export_is_committed_and_equivalent(nominal):
    shipped = Path(str(DATA / "biped.urdf"))
    assert shipped.read_text() == nominal.urdf(), "biped.urdf is stale: run `hybrid-team export-urdf`"
    model = pin.buildModelFromUrdf(str(shipped))
    data = model.createData()
    assert model.nq == 12 and [model.names[i] for i in range(1, 13)] == [model_name for model_name in nominal.model.names[1:]]
    for q in random_q(nominal, 10):
        qp = nominal.to_pin(q)
        M = pin.crba(model, data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.allclose(nominal.matrix_to_paper(M), nominal.mass_matrix(q), atol=1e-9)
        qd = RNG.normal(size=12)
        g = pin.nonLinearEffects(model, data, qp, nominal.to_pin(qd))
        assert np.allclose(nominal.to_paper(g), nominal.bias(q, qd), atol=1e-9)


def test_table2_mass_total(nominal):
    legs = sum(nominal.model.inertias[i].mass for i in range(1, 13))
    assert math.isclose(legs, 2 * (0.243 + 1.405 + 3.095 + 2.401 + 1.045 + 0.233), rel_tol=1e-12)


def test_true_plant_mismatch(nominal, true_plant):
    ratio = true_plant.params.masses / nominal.params.masses
    assert np.allclose(np.abs(ratio - 1.0), 0.10)
    assert true_plant.friction > 0 and nominal.friction == 0
    q = nominal.params.standing_posture
    assert not np.allclose(nominal.mass_matrix(q), true_plant.mass_matrix(q))


def test_singular_posture_is_reported(nominal):
    q = np.zeros(12)          # neutral posture of Fig. 2: straight knees, J_b singular
    assert np.linalg.cond(nominal.task_jacobian(q)) > 1e12
    with pytest.raises(np.linalg.LinAlgError, match="II.B.1"):
        nominal.joint_velocity(q, np.ones(12))
    with pytest.raises(np.linalg.LinAlgError, match="II.B.1"):
        nominal.inverse_dynamics(np.zeros(12), np.ones(12), q)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad", [np.zeros(26), np.r_[np.zeros(26), np.nan], np.full(27, np.inf), None])
def test_bad_state(nominal, bad):
    with pytest.raises(ValueError, match="X_j"):
        nominal.f(bad)


def test_bad_torque(nominal):
    x = random_state(nominal, 1)[0]
    with pytest.raises(ValueError, match="U"):
        nominal.dynamics(x, np.zeros(11))
    with pytest.raises(ValueError, match="Vdot_hd"):
        nominal.inverse_dynamics(np.full(12, np.nan), x[15:], x[:12])


def test_parameter_file_errors(tmp_path):
    text = (DATA / "biped.yaml").read_text()
    broken = tmp_path / "b.yaml"
    broken.write_text(text.replace("  L4: 0.11", "  L44: 0.11"))
    with pytest.raises(ValueError, match="missing key 'L4'"):
        load_biped(broken)
    broken.write_text(text.replace("masses: [6.869, ", "masses: ["))
    with pytest.raises(ValueError, match="masses: expected a vector of length 13"):
        load_biped(broken)
    broken.write_text(text.replace("gravity:", "gravityy:"))
    with pytest.raises(ValueError, match="missing key 'gravity'"):
        load_biped(broken)
    broken.write_text(text.replace("[2, 10, 9, 0, 0, 0]", "[2, 10, -9, 0, 0, 0]", 1))
    with pytest.raises(ValueError, match=r"inertias\[1\]: not positive definite"):
        load_biped(broken)


# ---------------------------------------------------------------------- mechanical stops (N53)
def _energy(m, x):
    """Kinetic + gravitational energy of the legs and the stops' spring energy at X_j = x."""
    q = x[:12]
    qd = m.joint_velocity(q, x[15:])
    pin.centerOfMass(m.model, m.data, m.to_pin(q))
    lo, hi, k = m.stops[0], m.stops[1], m.stops[2]
    p = np.maximum(lo - q, 0.0) + np.maximum(q - hi, 0.0)
    return 0.5 * qd @ m.mass_matrix(q) @ qd - m.data.mass[0] * m.params.gravity @ m.data.com[0] + 0.5 * k @ p ** 2


def _swing_into_the_knee_stop(m, h=0.0005, T=0.4):
    """Zero torque, no friction; both knees flexing fast (8 rad/s) towards their upper stop."""
    q = m.params.standing_posture.copy()
    q[6:8] = m.params.joint_upper[6:8] - 0.2
    qd = np.zeros(12)
    qd[6:8] = 8.0
    x = np.r_[q, np.zeros(3), m.hybrid_velocity(q, qd)]
    xs = [x]
    for _ in range(int(round(T / h))):
        x = m.rk4_step(x, np.zeros(12), np.zeros(27), h, 1)
        xs.append(x)
    return np.array(xs)


def _with_stops(frequency, damping_ratio, friction=0.0):
    import dataclasses
    p = dataclasses.replace(load_biped(), stop_frequency=frequency, stop_damping_ratio=damping_ratio,
                            joint_viscous_friction=friction)
    return Biped(p)


def test_stops_act_only_beyond_the_limits_and_only_push_back(nominal):
    lo, hi = nominal.params.joint_lower, nominal.params.joint_upper
    for x in random_state(nominal, 50):                       # the operating region: no stop torque
        assert np.array_equal(nominal.stop_torques(x[:12], RNG.normal(size=12)), np.zeros(12))
    q = nominal.params.standing_posture.copy()
    q[6], q[7] = hi[6] + 0.1, lo[7] - 0.1                     # left knee over, right knee under
    t = nominal.stop_torques(q, np.zeros(12))
    k = nominal.stops[2]
    assert np.allclose(t[6:8], [-0.1 * k[6], 0.1 * k[7]]) and not np.any(t[:6]) and not np.any(t[8:])
    qd = np.zeros(12)
    qd[6] = -100.0                                            # leaving fast: damping would pull; clipped
    assert nominal.stop_torques(q, qd)[6] == 0.0
    # stiffness / damping are the configured frequency and damping ratio on M_ii at the posture
    Mii = np.diag(nominal.mass_matrix(nominal.params.standing_posture))
    w, z = nominal.params.stop_frequency, nominal.params.stop_damping_ratio
    assert np.allclose(nominal.stops[2], Mii * w * w) and np.allclose(nominal.stops[3], 2 * z * w * Mii)


def test_compiled_flow_with_active_stops_matches_pinocchio(true_plant):
    """Beyond the limits the flow is (26) with U + stop torques, the reference flow over pin.aba."""
    m = true_plant
    lo, hi = m.params.joint_lower, m.params.joint_upper
    for x in random_state(m, 10):
        x = x.copy()
        x[[2, 6, 7, 9]] = [hi[2] + 0.05, hi[6] + 0.2, lo[7] - 0.1, lo[9] - 0.3]
        U = RNG.standard_normal(12)
        qd = m.joint_velocity(x[:12], x[15:])
        ref = _reference_flow(m, x, U + m.stop_torques(x[:12], qd))
        assert not np.array_equal(m.stop_torques(x[:12], qd), np.zeros(12))
        assert _rel_err(m.dynamics(x, U), ref) < 1e-10


def test_an_undamped_stop_conserves_energy_a_damped_one_dissipates_it():
    """Energy balance: without friction and stop damping, legs + gravity + stop springs conserve
    their energy through the impact (RK4, 0.5 ms); with the committed damping ratio the energy
    falls while the knee is in the stop, and the knee does not go through it."""
    m = _with_stops(80.0, 0.0)
    xs = _swing_into_the_knee_stop(m)
    E = np.array([_energy(m, x) for x in xs])
    pen = xs[:, 6] - m.params.joint_upper[6]
    assert pen.max() > 0.02                                   # it did hit the stop
    assert np.abs(E - E[0]).max() < 1e-4 * abs(E[0]) + 1e-5, (np.abs(E - E[0]).max(), E[0])
    d = _with_stops(80.0, 1.0)
    xs = _swing_into_the_knee_stop(d)
    E = np.array([_energy(d, x) for x in xs])
    inside = xs[:-1, 6] > d.params.joint_upper[6]
    assert inside.any() and np.all(np.diff(E)[inside] < 1e-9)
    q0, qd0 = xs[0, :12], d.joint_velocity(xs[0, :12], xs[0, 15:])
    assert E[0] - E[-1] > 0.5 * (0.5 * qd0 @ d.mass_matrix(q0) @ qd0)     # most of the impact energy
    assert xs[:, 6].max() < d.params.joint_upper[6] + 0.3


def test_a_held_swing_torque_meets_the_stops_instead_of_a_singular_leg(true_plant):
    """What a lost controller's held torque does (N39, N53): a constant 25 N m on one knee and
    -25 N m on the other, 1 s at the simulator's 5 ms RK4: both knees stop near their limits, J_b
    stays regular (no straight or folded knee) and the state finite."""
    m = true_plant
    x = np.r_[m.params.standing_posture, np.zeros(15)]
    U = m.inverse_dynamics(np.zeros(12), x[15:], x[:12])
    U[6], U[7] = U[6] + 25.0, U[7] - 25.0
    lo, hi = m.params.joint_lower, m.params.joint_upper
    for _ in range(100):
        x = m.rk4_step(x, U, np.zeros(27), 0.005, 2)
        assert lo[7] - 0.25 < x[7] and x[6] < hi[6] + 0.25
        assert np.linalg.svd(m.task_jacobian(x[:12]), compute_uv=False).min() > 5e-3
    assert x[6] > hi[6] and x[7] < lo[7]                      # resting against the stops


def test_stop_parameters_are_checked(tmp_path):
    text = (DATA / "biped.yaml").read_text()
    broken = tmp_path / "b.yaml"
    broken.write_text(text.replace("  damping_ratio: 1.0", "  damping: 1.0"))
    with pytest.raises(ValueError, match="joint_stops: missing key 'damping_ratio'"):
        load_biped(broken)
    assert "  lower: [-0.8, -0.8, -0.7, -0.7, -1.3, -1.3, 0.3, 0.3," in text
    broken.write_text(text.replace("  lower: [-0.8, -0.8, -0.7, -0.7, -1.3, -1.3, 0.3, 0.3,",
                                   "  lower: [-0.8, -0.8, -0.7, -0.7, -1.3, -1.3, 1.3, 0.3,"))
    with pytest.raises(ValueError, match="joint 7's standing posture 1 is not strictly between lower 1.3"):
        load_biped(broken)
    broken.write_text(text.replace("  frequency: 80.0", "  frequency: -80.0"))
    with pytest.raises(ValueError, match="joint_stops.frequency"):
        load_biped(broken)
