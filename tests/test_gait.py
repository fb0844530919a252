"""The follower gait (design/gait.py, design/NOTES.md N22): consistency of V_hd and dV_hd/dt, the
hooks in FollowerErrorSystem, and a closed-loop walk of one follower on the true plant."""
import math
from pathlib import Path

import numpy as np
import pytest

from hybrid_team_control.design import pipeline
from hybrid_team_control.control.error_system import FollowerErrorSystem
from hybrid_team_control.control.gait import Gait, GaitParams
from hybrid_team_control.control.reference import FormationPlan
from hybrid_team_control.models.biped import Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.runtime.controller import AgentController

FOLLOWER_DESIGN = Path(__file__).parent / "data" / "design_follower_small.yaml"


@pytest.fixture(scope="module")
def model():
    return Biped(load_biped())


def rk4(f, X, U, h, n):
    for _ in range(n):
        k1 = f(X, U)
        k2 = f(X + h / 2 * k1, U)
        k3 = f(X + h / 2 * k2, U)
        k4 = f(X + h * k3, U)
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return X


def consistent_reference(t):
    """A smooth planar reference with exact derivatives (X_r of (28) moving consistently)."""
    x = np.array([0.15 * t + 0.02 * math.sin(t), 0.03 * math.sin(0.7 * t), 0.15 * math.sin(0.5 * t)])
    dx = np.array([0.15 + 0.02 * math.cos(t), 0.021 * math.cos(0.7 * t), 0.075 * math.cos(0.5 * t)])
    ddx = np.array([-0.02 * math.sin(t), -0.0147 * math.sin(0.7 * t), -0.0375 * math.sin(0.5 * t)])
    return np.concatenate([x, dx, ddx])


def test_vhd_derivative_matches_finite_differences_along_the_motion(model):
    """dV_hd/dt returned with V_hd is the derivative of V_hd along the actual motion: central
    differences of V_hd(t, X(t)) over the plant's flow (ZOH torque, consistent reference), sampled
    over two gait cycles (double support, lift-off, swing, touchdown of both legs)."""
    es = FollowerErrorSystem(model, gait=Gait(model))
    X = np.r_[es.q_star, consistent_reference(0.0)[:3], np.zeros(12)]
    dt, delta = 0.01, 1e-4
    worst, n_checked = 0.0, 0
    for k in range(170):
        t = k * dt
        e = es.error_state(X, consistent_reference(t))
        Vhd, _ = es.desired_hybrid_velocity(e, t)
        U = es.torque(e, -20.0 * (X[15:27] - Vhd), t)          # keep the motion near the gait
        if k % 2 == 0:                                          # check mid-interval, same torque
            tm = t + dt / 2
            Xm = rk4(model.dynamics, X, U, dt / 10, 5)
            Xp, Xn = rk4(model.dynamics, Xm, U, delta, 1), rk4(model.dynamics, Xm, U, -delta, 1)
            Vp = es.desired_hybrid_velocity(es.error_state(Xp, consistent_reference(tm + delta)), tm + delta)[0]
            Vn = es.desired_hybrid_velocity(es.error_state(Xn, consistent_reference(tm - delta)), tm - delta)[0]
            analytic = es.desired_hybrid_velocity(es.error_state(Xm, consistent_reference(tm)), tm)[1]
            fd = (Vp - Vn) / (2 * delta)
            err = np.abs(fd - analytic).max() / max(1.0, np.abs(analytic).max())
            worst = max(worst, err)
            n_checked += 1
        X = rk4(model.dynamics, X, U, dt / 5, 5)
    assert n_checked == 85
    assert worst < 1e-4, worst      # measured 2e-5: the O(delta^2) truncation of the difference
    # the motion did go through the gait: the body advanced and the feet took turns in the air
    assert X[12] > 0.2


def test_compiled_control_step_equals_the_composed_error_system_step(model):
    """FollowerErrorSystem.control_step (design/follower_kernels.py, the run-time path) equals
    error_state -> feedback_state -> u = K fb -> torque along a walked trajectory."""
    es = FollowerErrorSystem(model, gait=Gait(model))
    K = np.random.default_rng(3).standard_normal((12, 36))
    X = np.r_[es.q_star, consistent_reference(0.0)[:3], np.zeros(12)]
    worst = 0.0
    for k in range(60):
        t = 0.013 * k
        X_r = consistent_reference(t)
        e, fb, u, U = es.control_step(X, X_r, t, K)
        e_ref = es.error_state(X, X_r)
        fb_ref = es.feedback_state(e_ref, t)
        u_ref = K @ fb_ref
        U_ref = es.torque(e_ref, u_ref, t)
        assert np.array_equal(e, e_ref)
        worst = max(worst, np.abs(fb - fb_ref).max(), np.abs(u - u_ref).max() / np.abs(u_ref).max(),
                    np.abs(U - U_ref).max() / np.abs(U_ref).max())
        Vhd = es.desired_hybrid_velocity(e_ref, t)[0]
        X = rk4(model.dynamics, X, es.torque(e_ref, -20.0 * (X[15:27] - Vhd), t), 0.013 / 4, 4)
    assert worst < 1e-9, worst      # the composed path rebuilds q from e: rounding only


def test_body_follows_the_command_and_plan_is_continuous(model):
    gait = Gait(model)
    rng = np.random.default_rng(3)
    q_star = model.params.standing_posture
    for _ in range(20):
        q = q_star + rng.uniform(-0.1, 0.1, 12)
        phi = rng.uniform(-math.pi, math.pi)
        xd = np.r_[rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.2, 0.2)]
        t = rng.uniform(0, 10)
        Vhd = gait.hybrid_velocity(t, q, phi, xd)
        assert np.allclose(model.locomotion_map(phi, q) @ Vhd[:8], xd, atol=1e-12)   # G V_leg,d = xdot_d
    # V_hd is continuous where the plan switches pieces (touchdown at k T_s, lift-off at (k + d) T_s)
    T, d = gait.params.step_period, gait.params.double_support
    q = q_star + rng.uniform(-0.05, 0.05, 12)
    xd = np.array([0.15, 0.02, 0.05])
    for tb in (4 * T, 5 * T, (4 + d) * T, (5 + d) * T):
        assert gait.branch(tb - 1e-9) != gait.branch(tb + 1e-9)
        jump = gait.hybrid_velocity(tb - 1e-9, q, 0.3, xd) - gait.hybrid_velocity(tb + 1e-9, q, 0.3, xd)
        assert np.abs(jump).max() < 1e-6


def test_phase_footholds_and_stepping_in_place(model):
    gait = Gait(model)
    T, d = gait.params.step_period, gait.params.double_support
    assert gait.phase(0.5 * d * T)[0] is None                     # double support
    assert gait.phase((d + 0.5 * (1 - d)) * T)[:2] == (0, pytest.approx(0.5))   # left mid-swing
    assert gait.phase(T + (d + 0.5 * (1 - d)) * T)[0] == 1        # then the right leg
    # standing still: step in place, lift-off and touchdown at the standing-posture ankles
    for p in (0.0, 1.0):
        t = (d + p * (1 - d)) * T - 1e-12 * p
        plan = gait.swing_plan(t, 0.0, np.zeros(3))
        assert np.allclose(plan["position"], gait.r0[0], atol=1e-9)
    mid = gait.swing_plan((d + 0.5 * (1 - d)) * T, 0.0, np.zeros(3))
    assert mid["position"][2] == pytest.approx(gait.r0[0, 2] + gait.params.swing_height)
    # walking forward: land ahead of the hip by half the stance sweep (Raibert-like), clipped
    v = 0.15
    end = gait.swing_plan((1 - 1e-12) * T, 0.0, np.array([v, 0.0, 0.0]))
    assert end["position"][0] - gait.r0[0, 0] == pytest.approx(v * (1 + d) * T / 2, abs=1e-9)
    fast = gait.swing_plan((1 - 1e-12) * T, 0.0, np.array([5.0, 0.0, 0.0]))
    assert fast["position"][0] - gait.r0[0, 0] == pytest.approx(gait.params.max_step_length / 2, abs=1e-9)


def test_error_system_hooks_default_to_the_previous_behaviour(model):
    plain = FollowerErrorSystem(model)
    walking = FollowerErrorSystem(model, gait=Gait(model))
    X = np.r_[model.params.standing_posture + 0.02, 0.1, -0.2, 0.3, np.full(12, 0.01)]
    X_r = np.r_[0.0, 0.0, 0.25, 0.1, 0.02, 0.05, 0.01, 0.0, 0.0]
    e = plain.error_state(X, X_r)
    u = np.full(12, 0.1)
    for a, b in zip(plain.desired_hybrid_velocity(e, t=1.3), plain.desired_hybrid_velocity(e)):
        assert np.array_equal(a, b)
    assert np.array_equal(plain.torque(e, u, t=1.3), plain.torque(e, u))
    assert np.array_equal(plain.feedback_state(e, 1.3), e)
    assert np.array_equal(walking.torque(e, u), plain.torque(e, u))          # no t: no gait
    Vhd, Vhd_dot = walking.desired_hybrid_velocity(e, 1.3)
    fb = walking.feedback_state(e, 1.3)
    assert np.array_equal(fb[:24], e[:24]) and np.allclose(fb[24:], X[15:27] - Vhd)
    assert np.allclose(walking.torque(e, u, 1.3), model.inverse_dynamics(Vhd_dot + u, X[15:27], X[:12]))


def test_the_body_is_walked_at_the_position_corrected_command(model):
    """V_hd walks the body at xdot_d - k_x (X_R - X_d) (heading error wrapped, N29): the gait's
    V_hd at that command; with k_x = 0 at xdot_d itself (the gait of N22)."""
    rng = np.random.default_rng(5)
    q = model.params.standing_posture + rng.uniform(-0.05, 0.05, 12)
    Vh = rng.uniform(-0.05, 0.05, 12)
    X_r = consistent_reference(2.0)
    pose = X_r[:3] + np.array([0.08, -0.05, 0.04 + 2 * math.pi])      # a heading several turns off
    for kx in (0.0, 0.5, 2.0):
        gait = Gait(model, position_gain=kx)
        Vhd, _ = gait.desired_hybrid_velocity(2.0, q, pose, Vh, X_r)
        command = X_r[3:6] - kx * np.array([0.08, -0.05, 0.04])
        assert np.allclose(Vhd, gait.hybrid_velocity(2.0, q, pose[2], command), atol=1e-12)
        assert np.allclose(model.locomotion_map(pose[2], q) @ Vhd[:8], command, atol=1e-12)
    with pytest.raises(ValueError, match="position_gain"):
        GaitParams(position_gain=-1.0)


def test_gait_params_are_validated():
    with pytest.raises(ValueError, match="step_period"):
        GaitParams(step_period=0.0)
    with pytest.raises(ValueError, match="double_support"):
        GaitParams(double_support=1.0)
    with pytest.raises(ValueError, match="gait.stride: unknown key"):
        GaitParams.from_mapping({"stride": 0.1})
    assert GaitParams.from_mapping({"swing_height": 0.015}).swing_height == 0.015


# ------------------------------------------------------------------------------ closed loop
@pytest.fixture(scope="module")
def follower_gains(tmp_path_factory):
    out = tmp_path_factory.mktemp("follower_gains")
    pipeline.run_design(FOLLOWER_DESIGN, out, kinds=("hinf",), progress=lambda msg: None)
    return out / "follower_hinf.npz"


@pytest.mark.slow
@pytest.mark.parametrize("position_gain, late_error_bound", [(0.0, 0.08), (0.5, 0.03)])
def test_follower_walks_a_line_and_a_turn_on_the_true_plant(follower_gains, position_gain, late_error_bound):
    """One follower, true plant (+/-10 % masses, joint friction), controller AgentController (100 Hz,
    ZOH torque), RK4 at 2 ms, 30 s: 0.15 m/s straight, then a gentle turn (trailer-point reference of
    a spline path, yaw rate up to ~0.06 rad/s), starting 0.12 m / 0.05 rad off the reference.
    Measured without the gait's position correction (N22): max |q - q*| 0.40 rad (hip pitch / knee /
    ankle pitch), <= 0.03 rad elsewhere; cond(J_b) <= 24.3; position error 0.112 m -> <= 0.049 m after
    15 s; |phi~| <= 0.01 rad after 15 s; |tau| <= 38 N m. With it (k_x = 0.5 1/s, N29): position error
    <= 0.013 m and |phi~| <= 0.005 rad after 15 s, hip yaw/roll <= 0.043 rad, the rest as without. Bounds below leave margin."""
    cfg = {"leader_path": {"type": "waypoints", "points": [[0, 0], [1, 0], [2, 0], [3, 0.2], [3.8, 0.7], [4.4, 1.4]],
                           "speed": 0.15, "ramp_time": 2.0, "duration": 60.0},
           "teams": [{"followers": [{"offset": [-0.5, 0.5]}]}]}
    plan = FormationPlan.from_config(cfg, load_tractor_trailer().d)
    ctrl = AgentController.create("team1/follower1", "follower", follower_gains, 0.01)
    assert isinstance(ctrl.es.gait, Gait) and ctrl.es.gait.params.position_gain == 0.5     # the default
    ctrl.es.gait = Gait(ctrl.es.model, position_gain=position_gain)
    plant = Biped(load_biped(true_plant=True))
    q_star = plant.params.standing_posture
    X = np.r_[q_star, plan.follower_input(1, 1, 0.0)[:3] + [0.1, -0.05, 0.05], np.zeros(12)]
    ts, pos_err, phi_err, dq, cond, tau, ankle_x = [], [], [], [], [], [], []
    for k in range(3000):
        t = k * 0.01
        assert ctrl.on_reference(t, plan.leader_input(1, t), plan.offsets(t))
        out = ctrl.step(k, t, X)
        ts.append(t)
        pos_err.append(out.position_error)
        phi_err.append(out.error_state[23])
        dq.append(X[:12] - q_star)
        cond.append(np.linalg.cond(plant.task_jacobian(X[:12])))
        tau.append(np.abs(out.torque).max())
        ankle_x.append(plant.ankle_positions(X[:12])[:, 0])
        X = rk4(plant.dynamics, X, out.torque, 0.002, 5)
    ts, pos_err, phi_err, dq = np.array(ts), np.array(pos_err), np.abs(phi_err), np.abs(dq)
    late = ts >= 15.0
    sagittal = [4, 5, 6, 7, 8, 9]                  # hip pitch, knee, ankle pitch (both legs)
    assert dq[:, sagittal].max() < 0.6
    assert dq[:, [0, 1, 2, 3, 10, 11]].max() < 0.1  # hip yaw, hip roll, ankle roll
    assert max(cond) < 40.0
    assert np.abs(ankle_x).max() < 0.08            # the feet stay under the hips
    assert pos_err[0] > 0.1 and pos_err[late].max() < late_error_bound
    assert phi_err[late].max() < 0.03
    assert max(tau) < 80.0
    # it did walk the path: the reference went > 3.5 m and turned by > 0.5 rad, the robot with it
    ref = out.reference_state
    assert ref[0] - plan.follower_input(1, 1, 0.0)[0] > 3.5 and ref[2] > 0.5
    assert np.hypot(*(X[12:14] - ref[:2])) < 0.08


def test_cached_kernels_are_dropped_when_a_kernel_they_inline_changes(tmp_path):
    """numba checks only a cached function's own file; kernel_cache.drop_stale adds the files of the
    kernels it calls (gait_kernels -> biped_kernels, follower_kernels -> both)."""
    import os
    from hybrid_team_control import kernel_cache
    mod, dep = tmp_path / "user.py", tmp_path / "dep.py"
    mod.write_text("x = 1\n")
    dep.write_text("y = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    entries = [cache / "user.f-10.py311.nbi", cache / "user.f-10.py311.1.nbc", cache / "other.g-3.py311.nbi"]
    for e in entries:
        e.write_text("")
        os.utime(e, (1000.0, 1000.0))
    os.utime(dep, (500.0, 500.0))
    assert kernel_cache.drop_stale(str(mod), str(dep)) == 0          # dependency older: kept
    os.utime(dep, (2000.0, 2000.0))
    assert kernel_cache.drop_stale(str(mod), str(dep)) == 2          # newer: this module's entries go
    assert [e.exists() for e in entries] == [False, False, True]
