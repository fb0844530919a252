"""Reference models (27)/(28), ideal trajectories (29)/(30), offsets and obstacle detours (Section IV)."""
import copy
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hybrid_team_control.control.reference import (
    FormationPlan, LeaderTrajectory, OffsetSchedule, ReferenceModel, follower_layout_offset,
    leader_layout_offset, plan_detour, trailer_planar_from_leader)
from hybrid_team_control.models.params import load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer

RNG = np.random.default_rng(20261214)
D = load_tractor_trailer().d
H = 1e-4      # central-difference step [s]

WAYPOINTS = {"type": "waypoints", "points": [[0, 0], [1.5, 0.4], [3, -0.3], [4.5, 0.5], [6, 0]],
             "speed": 0.15, "ramp_time": 4.0, "duration": 60.0}
SINE = {"type": "sine", "length": 10.0, "amplitude": 0.4, "wavelength": 3.0, "speed": 0.2,
        "ramp_time": 3.0, "duration": 40.0, "origin": [1.0, -2.0], "heading": 0.7}


def formation_cfg():
    return {
        "leader_path": copy.deepcopy(WAYPOINTS),
        "offset_transition_time": 4.0,
        "detour_margin": 0.1,
        "obstacles": [],
        "teams": [
            {"followers": [{"offset": [-0.5, 0.5]}, {"offset": [[0, [-0.5, -0.5]], [20, [-1.0, 0.0]]]}]},
            {"leader_offset": [[0, [0, 1.5]], [10, [-0.2, 2.0]]],
             "followers": [{"offset": {"keyframes": [[0, [-0.6, 0.3]], [15, [-0.3, 0.6]]], "frame": "leader"}}]},
            {"leader_offset": [0.0, -1.5], "followers": []},
        ],
    }


@pytest.fixture(scope="module")
def waypoint_traj():
    return LeaderTrajectory.from_config(WAYPOINTS, D)


@pytest.fixture(scope="module")
def sine_traj():
    return LeaderTrajectory.from_config(SINE, D)


@pytest.fixture(scope="module")
def plan():
    return FormationPlan.from_config(formation_cfg(), D)


def cdiff(fun, t, h=H):
    return (fun(t + h) - fun(t - h)) / (2 * h)


def sample_times(traj, n=60):
    """Random times, including the ramps and the ends (where the speed is small)."""
    te, Tr = traj.t_end, traj.ramp_time
    return np.concatenate([RNG.uniform(2 * H, te - 2 * H, n), RNG.uniform(2 * H, Tr, 10),
                           RNG.uniform(te - Tr, te - 2 * H, 10), [0.3, te - 0.3]])


# --------------------------------------------------------------------------- (27)/(28)
def test_reference_model_converges_as_exp_minus_10t():
    """Remark 1: A_r = -B_r = -10 I, constant r: X_r(t) = r + (X_r(0) - r) e^{-10 t}."""
    rm = ReferenceModel()
    assert np.array_equal(rm.A_r, -10 * np.eye(9)) and np.array_equal(rm.B_r, 10 * np.eye(9))
    X0, r = RNG.normal(size=9), RNG.normal(size=9)
    X, dt = X0.copy(), 0.01
    for k in range(1, 101):
        X = rm.step(X, r, dt)
        assert np.allclose(X, r + (X0 - r) * math.exp(-10 * k * dt), rtol=0, atol=1e-12)
    assert np.allclose(rm.steady_state(r), r, atol=1e-14)
    assert np.allclose(rm.derivative(X0, r), -10 * (X0 - r), atol=1e-13)


def test_step_matches_ode_solution():
    n, m = 9, 4
    M, S = RNG.normal(size=(n, n)), RNG.normal(size=(n, n))
    A = -(M @ M.T / n + 0.5 * np.eye(n)) + (S - S.T)                 # Hurwitz, non-normal
    B = RNG.normal(size=(n, m))
    rm = ReferenceModel(A, B)
    X0, r, dt = RNG.normal(size=n), RNG.normal(size=m), 0.37
    ref = solve_ivp(lambda t, x: rm.derivative(x, r), (0, dt), X0, rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.allclose(rm.step(X0, r, dt), ref, rtol=0, atol=1e-9)
    assert np.array_equal(rm.step(X0, r, dt), rm.step(X0, r, dt))         # cached ZOH
    assert np.allclose(rm.steady_state(r), -np.linalg.solve(A, B @ r))
    assert np.allclose(ReferenceModel(rate=4.0).step(X0[:9], np.ones(9), 0.1),
                       1 + (X0[:9] - 1) * math.exp(-0.4), atol=1e-13)


@pytest.mark.parametrize("A, B, match", [
    (np.diag([-1.0] * 8 + [0.0]), None, "A_r"),                     # marginally stable
    (np.diag([-1.0] * 8 + [0.5]), None, "A_r"),
    (np.array([[0.0, 1.0], [-1.0, 0.0]]), None, "A_r"),              # pure oscillator (n mismatch too)
    (-np.eye(8), None, "A_r"),                                        # wrong size
    (np.where(np.eye(9) > 0, np.nan, 0.0), None, "A_r"),
    (-np.eye(9), np.ones((8, 9)), "B_r"),
])
def test_reference_model_refuses_bad_matrices(A, B, match):
    with pytest.raises(ValueError, match=match):
        ReferenceModel(A, B)


def test_reference_model_refuses_bad_inputs():
    rm = ReferenceModel()
    for call in (lambda: rm.step(np.zeros(9), np.zeros(9), 0.0), lambda: rm.step(np.zeros(8), np.zeros(9), 0.1),
                 lambda: rm.derivative(np.zeros(9), [np.nan] * 9), lambda: ReferenceModel(rate=-1)):
        with pytest.raises(ValueError):
            call()


# --------------------------------------------------------------------------- r_{0,1}(t)
@pytest.mark.parametrize("name", ["waypoint_traj", "sine_traj"])
def test_tractor_motion_is_consistent(name, request):
    """P0: position' = velocity, heading = atan2(velocity), speed = |velocity|, rates, accelerations."""
    traj = request.getfixturevalue(name)
    t = sample_times(traj)
    tp, r0 = traj.tractor_planar(t), traj.leader_input(t)
    fd = cdiff(traj.tractor_planar, t)
    assert np.abs(fd[:, 0:2] - tp[:, 3:5]).max() < 1e-8           # dP0/dt
    assert np.abs(fd[:, 2] - tp[:, 5]).max() < 1e-7               # dphi0/dt
    assert np.abs(fd[:, 3:5] - tp[:, 6:8]).max() < 1e-7           # ddP0
    assert np.abs(fd[:, 5] - tp[:, 8]).max() < 1e-6               # ddphi0
    speed = np.linalg.norm(tp[:, 3:5], axis=1)
    assert np.abs(speed - r0[:, 4]).max() < 1e-12                 # v0 = |dP0|
    moving = speed > 1e-3
    assert moving.sum() > 50
    heading = np.arctan2(tp[moving, 4], tp[moving, 3])
    assert np.abs(np.angle(np.exp(1j * (heading - r0[moving, 3])))).max() < 1e-10
    assert np.array_equal(tp[:, 2], r0[:, 3]) and np.array_equal(tp[:, 5], r0[:, 5])
    fdl = cdiff(traj.leader_input, t)
    assert np.abs(fdl[:, 4] - r0[:, 7]).max() < 1e-8             # dv0/dt
    assert np.abs(fdl[:, 5] - r0[:, 8]).max() < 1e-6             # d(dphi0)/dt
    assert np.abs(fdl[:, 2] - r0[:, 6]).max() < 1e-7             # dphi1/dt


@pytest.mark.parametrize("name", ["waypoint_traj", "sine_traj"])
def test_trailer_kinematics_follow_J_t(name, request):
    """d/dt [x1, y1, phi1, phi0] = J_t(X_t) [v0, dphi0] (6)/(7), and the trailer point's planar motion."""
    traj = request.getfixturevalue(name)
    model = TractorTrailer(load_tractor_trailer())
    t = sample_times(traj)
    r0 = traj.leader_input(t)
    fd = cdiff(traj.leader_input, t)
    for k in range(t.size):
        Xdot = model.jacobian(r0[k, :4]) @ r0[k, 4:6]
        assert np.abs(fd[k, :4] - Xdot).max() < 1e-6, t[k]
        assert np.allclose(model.tractor_position(r0[k, :4]), traj.tractor_planar(t[k])[:2], atol=1e-12)
    tr = traj.trailer_planar(t)
    fdt = cdiff(traj.trailer_planar, t)
    assert np.abs(fdt[:, 0:3] - tr[:, 3:6]).max() < 1e-7
    assert np.abs(fdt[:, 3:6] - tr[:, 6:9]).max() < 1e-6
    assert np.allclose(tr, trailer_planar_from_leader(r0, D), atol=1e-13)
    moving = np.linalg.norm(tr[:, 3:5], axis=1) > 1e-3
    heading = np.arctan2(tr[moving, 4], tr[moving, 3])               # trailer moves along phi1
    assert np.abs(np.angle(np.exp(1j * (heading - tr[moving, 2])))).max() < 1e-9


def test_trailer_heading_matches_independent_integration(waypoint_traj):
    """phi1 interpolated off-grid equals a fresh integration of dphi1/dt = v0 sin(phi0 - phi1)/d."""
    traj = waypoint_traj
    f = lambda t, y: [traj.leader_input(t)[4] * math.sin(traj.leader_input(t)[3] - y[0]) / D]
    tq = np.sort(RNG.uniform(0, traj.t_end, 25))
    sol = solve_ivp(f, (0, traj.t_end), [traj.leader_input(0.0)[3]], method="DOP853", rtol=1e-11,
                    atol=1e-13, t_eval=tq, max_step=1.0)
    assert np.abs(sol.y[0] - traj.leader_input(tq)[:, 2]).max() < 1e-8


def test_start_stop_and_hold(waypoint_traj):
    traj = waypoint_traj
    r = traj.leader_input(0.0)
    assert r[4] == 0 and r[7] == 0 and r[2] == r[3]                  # at rest, trailer aligned
    assert np.allclose(traj.tractor_planar(0.0)[:2], WAYPOINTS["points"][0], atol=1e-12)
    assert np.allclose(traj.tractor_planar(traj.t_end)[:2], WAYPOINTS["points"][-1], atol=1e-7)
    assert traj.t_end < WAYPOINTS["duration"]                         # path end reached first
    assert abs(traj.leader_input(traj.t_end / 2)[4] - WAYPOINTS["speed"]) < 1e-12
    for late in (traj.t_end + 1e-3, traj.t_end + 100):
        assert np.allclose(traj.leader_input(late), traj.leader_input(traj.t_end), atol=0)
        assert not np.any(traj.trailer_planar(late)[3:])
    assert np.array_equal(traj.leader_input(-5.0), traj.leader_input(0.0))
    assert np.all(traj.leader_input(np.linspace(0, traj.t_end, 500))[:, 4] >= 0)


def test_duration_cuts_the_path(sine_traj):
    """The sine path (10 m along x) is longer than 0.2 m/s * 40 s allows: stop at `duration`."""
    assert sine_traj.t_end == pytest.approx(SINE["duration"])
    assert sine_traj.path_length > SINE["speed"] * (SINE["duration"] - SINE["ramp_time"]) + 1.0
    s = solve_ivp(lambda t, y: [sine_traj.leader_input(t)[4]], (0, sine_traj.t_end), [0.0], rtol=1e-11,
                  atol=1e-12, max_step=0.5).y[0, -1]
    assert s == pytest.approx(SINE["speed"] * (SINE["duration"] - SINE["ramp_time"]), abs=1e-7)


# --------------------------------------------------------------------------- d(t)
def test_offset_schedule_is_c2_and_hits_keyframes():
    T = 3.0
    sched = OffsetSchedule([(0.0, [0, 0]), (5.0, [1.0, -2.0]), (7.0, [3.0, 0.5])], transition_time=T)
    d, dd, ddd = sched.evaluate(np.array([-10.0, 4.9, 20.0]))
    assert np.array_equal(d[0], [0, 0]) and np.array_equal(d[1], [0, 0]) and np.allclose(d[2], [3.0, 0.5])
    assert not np.any(dd[[0, 2]]) and not np.any(ddd[[0, 2]])
    assert not np.allclose(sched.evaluate(5.0 + T)[0], [1.0, -2.0])   # overlapping transitions superpose
    single = OffsetSchedule([(0.0, [0, 0]), (5.0, [1.0, -2.0])], transition_time=T)
    assert np.allclose(single.evaluate(5.0 + T)[0], [1.0, -2.0], atol=1e-15)
    eps = 1e-9
    for tk in (5.0, 5.0 + T, 7.0, 7.0 + T):                          # continuity across each knot
        lo, hi = sched.evaluate(tk - eps), sched.evaluate(tk + eps)
        for a, b, tol in zip(lo, hi, (1e-8, 1e-7, 1e-6)):
            assert np.abs(a - b).max() < tol
    t = RNG.uniform(4.0, 11.0, 200)
    d, dd, ddd = sched.evaluate(t)
    assert np.abs(cdiff(lambda s: sched.evaluate(s)[0], t) - dd).max() < 1e-7
    assert np.abs(cdiff(lambda s: sched.evaluate(s)[1], t) - ddd).max() < 1e-6
    assert np.abs(ddd).max() > 0.1                                   # the test has something to see


def test_leader_frame_offset_derivatives():
    sched = OffsetSchedule([(0.0, [1.0, 0.5]), (2.0, [-0.5, 1.0])], transition_time=2.5, frame="leader")
    phi = lambda t: (0.3 * np.sin(0.7 * t) + 0.2 * t, 0.21 * np.cos(0.7 * t) + 0.2, -0.147 * np.sin(0.7 * t))
    w = lambda t: sched.world(t, *phi(t))
    t = RNG.uniform(0.0, 6.0, 100)
    o, do, ddo = w(t)
    c, s = np.cos(phi(t)[0]), np.sin(phi(t)[0])
    d = sched.evaluate(t)[0]
    assert np.allclose(o, np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]]))
    assert np.abs(cdiff(lambda x: w(x)[0], t) - do).max() < 1e-7
    assert np.abs(cdiff(lambda x: w(x)[1], t) - ddo).max() < 1e-6
    with pytest.raises(ValueError, match="phi"):
        sched.world(1.0)


# --------------------------------------------------------------------------- (29)/(30)
def test_formation_sums(plan):
    t = np.concatenate([RNG.uniform(0, plan.leader.t_end, 30), [0.0, 12.0, plan.leader.t_end + 5]])
    base, tp = plan.leader_input(1, t), plan.trailer_planar(t)
    assert np.array_equal(base, plan.leader.leader_input(t))
    d02 = OffsetSchedule([(0, [0, 1.5]), (10, [-0.2, 2.0])], transition_time=4.0, profile="c4")
    t = np.concatenate([t, RNG.uniform(10.0, 14.0, 10)])               # inside d_{0,2}'s change too
    base, tp = plan.leader_input(1, t), plan.trailer_planar(t)
    still = ~d02.changing(t)
    assert still.sum() >= 30 and (~still).sum() >= 10
    # (29) exactly where d_{0,2} is still; the positions are P1 + d_{0,2} everywhere (N54)
    assert np.allclose(plan.leader_input(2, t)[still] - base[still], leader_layout_offset(d02.evaluate(t)[0])[still],
                       rtol=0, atol=1e-12)
    assert np.allclose(plan.leader_input(2, t)[:, :2] - base[:, :2], d02.evaluate(t)[0], atol=1e-12)
    assert np.allclose(plan.leader_input(3, t) - base, leader_layout_offset(np.tile([0, -1.5], (t.size, 1))))
    d21 = OffsetSchedule([(0, [-0.5, -0.5]), (20, [-1.0, 0.0])], transition_time=4.0)
    assert np.allclose(plan.follower_input(1, 2, t) - tp, follower_layout_offset(*d21.evaluate(t)), atol=1e-12)
    # team 2, follower 1: d_{0,2} (with its rates) + a leader-frame d_{1,2}
    d12 = OffsetSchedule([(0, [-0.6, 0.3]), (15, [-0.3, 0.6])], transition_time=4.0, frame="leader")
    want = tp + follower_layout_offset(*d02.evaluate(t)) + follower_layout_offset(
        *d12.world(t, tp[:, 2], tp[:, 5], tp[:, 8]))
    # everywhere, also while d_{0,2} moves: followers keep team 1's frame (N54)
    assert np.allclose(plan.follower_input(2, 1, t), want, atol=1e-12)
    # the follower's reference is itself consistent (position' = velocity, velocity' = acceleration)
    ts = RNG.uniform(1.0, plan.leader.t_end - 1.0, 40)
    r, fd = plan.follower_input(2, 1, ts), cdiff(lambda x: plan.follower_input(2, 1, x), ts)
    assert np.abs(fd[:, 0:3] - r[:, 3:6]).max() < 1e-7 and np.abs(fd[:, 3:6] - r[:, 6:9]).max() < 1e-6
    # broadcast offsets reproduce every input
    for tk in (3.0, 11.5, 33.3):
        off = plan.offsets(tk)
        assert sorted(off) == sorted(plan.agent_ids()) and len(off) == 3 + 3
        for i in (1, 2, 3):
            assert np.allclose(plan.leader_input(i, tk), plan.leader_input(1, tk) + off[f"team{i}/leader"])
            for j in range(1, plan.n_followers(i) + 1):
                assert np.allclose(plan.follower_input(i, j, tk), plan.trailer_planar(tk) + off[f"team{i}/follower{j}"])
    assert not np.any(plan.offsets(5.0)["team1/leader"])
    for bad in ((0, 1), (4, 1), (3, 1), (1, 3)):
        with pytest.raises(ValueError):
            plan.follower_input(*bad, 1.0)


# --------------------------------------------------------------------------- obstacles
def test_plan_detour_on_a_straight_path():
    path = lambda t: np.column_stack([0.1 * t, 0 * t, 0 * t, 0.1 + 0 * t, 0 * t, 0 * t, 0 * t, 0 * t, 0 * t])
    t = np.linspace(0, 100, 2001)
    obs = [{"center": [5.0, 0.05], "radius": 0.5}, {"center": [8.0, -0.3], "radius": 0.2}]
    det = plan_detour(path, obs, 0.1, t, ramp_time=6.0, vectorized=True)
    tf = np.linspace(0, 100, 20001)
    q = path(tf)[:, :2] + det.evaluate(tf)[0]
    for o in obs:
        assert np.linalg.norm(q - o["center"], axis=1).min() >= o["radius"] + 0.1 - 1e-6
    lo, hi = min(s for s, _ in det.support()), max(e for _, e in det.support())
    far = tf[(tf < lo) | (tf > hi)]
    assert far.size > 5000 and not np.any(det.evaluate(far)[0]) and not np.any(det.evaluate(far)[2])
    o, do, ddo = det.evaluate(tf[1:-1])
    assert np.abs(cdiff(lambda x: det.evaluate(x)[0], tf[1:-1]) - do).max() < 1e-7
    assert np.abs(cdiff(lambda x: det.evaluate(x)[1], tf[1:-1]) - ddo).max() < 2e-5   # C2, not C3: O(h) at knots
    assert det.evaluate(50.0)[0][1] < 0                        # pushed away from the first centre (above)
    assert plan_detour(path, [], 0.1, t).is_zero


def test_formation_followers_avoid_obstacles():
    cfg = formation_cfg()
    plan0 = FormationPlan.from_config(cfg, D)
    t = np.linspace(0, plan0.leader.t_end + 5, 4001)
    nominal = plan0.follower_input(1, 1, t)[:, :2]
    centre = nominal[1500] + [0.05, -0.1]
    cfg["obstacles"] = [{"center": centre.tolist(), "radius": 0.3}]
    plan = FormationPlan.from_config(cfg, D)
    for i in (1, 2):
        for j in range(1, plan.n_followers(i) + 1):
            q = plan.follower_input(i, j, t)[:, :2]
            assert np.linalg.norm(q - centre, axis=1).min() >= 0.3 + 0.1 - 1e-6, (i, j)
    det = plan.detour(1, 1)
    assert not det.is_zero
    (start, end), = [(min(s for s, _ in det.support()), max(e for _, e in det.support()))]
    far = t[(t < start) | (t > end)]
    assert far.size > 100
    assert np.array_equal(plan.follower_input(1, 1, far), plan0.follower_input(1, 1, far))
    assert np.array_equal(plan.leader_input(2, t), plan0.leader_input(2, t))     # leaders do not detour
    r, fd = plan.follower_input(1, 1, t[1:-1]), cdiff(lambda x: plan.follower_input(1, 1, x), t[1:-1])
    assert np.abs(fd[:, 0:2] - r[:, 3:5]).max() < 1e-7 and np.abs(fd[:, 3:5] - r[:, 6:8]).max() < 1e-6


# --------------------------------------------------------------------------- bad configs
def _set(path, value):
    cfg = formation_cfg()
    node = cfg
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return cfg


@pytest.mark.parametrize("path, value, match", [
    (("bogus",), 1, r"formation\.bogus"),
    (("teams",), KeyError, r"formation\.teams"),
    (("leader_path", "speed"), KeyError, r"leader_path\.speed"),
    (("leader_path", "speed"), float("nan"), r"leader_path\.speed"),
    (("leader_path", "colour"), "red", r"leader_path\.colour"),
    (("leader_path", "type"), "spiral", r"leader_path\.type"),
    (("leader_path", "points"), [[0, 0], [1, float("nan")], [2, 0]], r"leader_path\.points"),
    (("leader_path", "points"), [[0, 0, 0], [1, 1, 1]], r"leader_path\.points"),
    (("leader_path", "points"), [[0, 0], [0, 0], [1, 1]], r"leader_path\.points\[1\]"),
    (("leader_path", "duration"), 5.0, r"leader_path\.duration"),
    (("teams", 1, "leader_offset"), [1.0, 2.0, 3.0], r"teams\[1\]\.leader_offset"),
    (("teams", 1, "leader_offset"), [[0, [0, 1]], [0, [1, 1]]], r"teams\[1\]\.leader_offset\[1\]\[0\]"),
    (("teams", 1, "leader_offset"), [[5, [0, 1]], [2, [1, 1]]], r"teams\[1\]\.leader_offset\[1\]\[0\]"),
    (("teams", 1, "leader_offset"), KeyError, r"teams\[1\]\.leader_offset"),
    (("teams", 0, "leader_offset"), [0.5, 0.0], r"teams\[0\]\.leader_offset"),
    (("teams", 0, "followers", 1, "offset"), KeyError, r"teams\[0\]\.followers\[1\]\.offset"),
    (("teams", 0, "followers", 1, "extra"), 1, r"teams\[0\]\.followers\[1\]\.extra"),
    (("teams", 0, "followers", 0, "offset"), [float("nan"), 0], r"teams\[0\]\.followers\[0\]\.offset"),
    (("teams", 1, "followers", 0, "offset", "frame"), "tractor", r"followers\[0\]\.offset\.frame"),
    (("teams", 1, "followers", 0, "offset", "keyframes"), [[0, [1]]], r"offset\.keyframes\[0\]\[1\]"),
    (("obstacles",), [{"center": [1, 2], "radius": -1}], r"obstacles\[0\]\.radius"),
    (("obstacles",), [{"center": [1, 2]}], r"obstacles\[0\]\.radius"),
    (("obstacles",), [{"center": [1, 2, 3], "radius": 1}], r"obstacles\[0\]\.center"),
    (("offset_transition_time",), 0.0, r"offset_transition_time"),
    (("detour_margin",), float("nan"), r"detour_margin"),
    (("duration",), 50.0, r"leader_path\.duration"),               # given twice
])
def test_bad_config_names_the_key(path, value, match):
    with pytest.raises(ValueError, match=match):
        FormationPlan.from_config(_set(path, value), D)


def test_bad_sine_and_tight_paths():
    with pytest.raises(ValueError, match=r"leader_path\.wavelength"):
        LeaderTrajectory.from_config({**SINE, "wavelength": 0}, D)
    with pytest.raises(ValueError, match=r"leader_path\.origin"):
        LeaderTrajectory.from_config({**SINE, "origin": [0, 0, 0]}, D)
    with pytest.raises(ValueError, match=r"leader_path"):                    # shorter than the ramps
        LeaderTrajectory.from_config({**SINE, "length": 0.2}, D)
    with pytest.raises(ValueError, match="articulation"):                   # curvature radius << d
        LeaderTrajectory.from_config({**SINE, "amplitude": 1.0, "wavelength": 0.5}, D)


# ---------------------------------------------------------------------- consistent leader reference (N54)
def _tractor_trailer_residuals(r, t):
    """How far a leader-layout reference (27) is from a tractor-trailer motion (J_t, (7)):
    dP1 = v0 cos(delta) e1, dphi1 = v0 sin(delta)/d, and each rate the derivative of its column."""
    dt = t[1] - t[0]
    fd = (r[4:] - r[:-4]) / (4 * dt)                 # central differences, step 2 dt
    rr = r[2:-2]
    dl = rr[:, 3] - rr[:, 2]
    e1 = np.column_stack([np.cos(rr[:, 2]), np.sin(rr[:, 2])])
    return {"dP1": np.abs(fd[:, 0:2] - (rr[:, 4] * np.cos(dl))[:, None] * e1).max(),
            "dphi1": np.abs(rr[:, 6] - rr[:, 4] * np.sin(dl) / D).max(),
            "rates": max(np.abs(fd[:, a] - rr[:, b]).max() / max(1.0, np.abs(rr[:, b]).max())
                         for a, b in ((2, 6), (3, 5), (4, 7), (5, 8)))}     # relative to the largest rate


def test_the_leader_reference_is_a_tractor_trailer_motion_while_its_offset_changes(plan):
    t = np.arange(9.0, 15.0, 1e-3)                   # d_{0,2} moves over [10, 14]
    r, base = plan.leader_input(2, t), plan.leader_input(1, t)
    res = _tractor_trailer_residuals(r, t)
    assert res["dP1"] < 1e-6 and res["dphi1"] < 1e-12 and res["rates"] < 1e-2, res
    # ... which the position-only (29) is not: same positions, team 1's headings and speed
    old = base + leader_layout_offset(r[:, :2] - base[:, :2])
    assert _tractor_trailer_residuals(old, t)["dP1"] > 0.05
    assert np.abs(r[:, 2] - base[:, 2]).max() > 0.1 and np.abs(r[:, 4] - base[:, 4]).max() > 0.01
    # continuous into and out of the change (C4 profile: nothing jumps at 10 s or 14 s)
    for edge in (10.0, 14.0):
        a, b = plan.leader_input(2, edge - 1e-9), plan.leader_input(2, edge + 1e-9)
        assert np.abs(a - b).max() < 1e-6, (edge, a - b)


def test_a_leader_frame_leader_offset_gets_a_consistent_reference_while_team_1_turns():
    cfg = formation_cfg()
    cfg["teams"][2]["leader_offset"] = {"keyframes": [0.0, -0.8], "frame": "leader"}
    p = FormationPlan.from_config(cfg, D)
    t = np.arange(6.0, 30.0, 1e-3)
    r = p.leader_input(3, t)
    res = _tractor_trailer_residuals(r, t)
    assert res["dP1"] < 1e-6 and res["dphi1"] < 1e-12 and res["rates"] < 1e-4, res
    assert np.abs(r[:, 4] - p.leader_input(1, t)[:, 4]).max() > 1e-3   # the inner/outer team is slower/faster


def test_the_c4_transition_profile():
    from hybrid_team_control.control.plan_utils import plateau_step
    x = np.linspace(0.001, 0.999, 4001)
    S = plateau_step(x)
    h = 1e-6
    Sp, Sm = plateau_step(x + h), plateau_step(x - h)
    for k in range(4):
        assert np.abs((Sp[k] - Sm[k]) / (2 * h) - S[k + 1]).max() < 1e-5 * max(1.0, np.abs(S[k + 1]).max()), k
    ends = plateau_step(np.array([-1.0, 0.0, 1.0, 2.0]))
    assert np.array_equal(ends[0], [0.0, 0.0, 1.0, 1.0]) and all(not np.any(e) for e in ends[1:])
    assert S[1].max() == pytest.approx(1.0 / 0.7) and S[0][2000] == pytest.approx(0.5)


def test_a_leader_offset_change_that_would_reverse_the_reference_is_refused():
    cfg = formation_cfg()
    cfg["teams"][1]["leader_offset"] = [[0, [0, 1.5]], [10, [-1.0, 1.5]]]     # 1 m back in 4 s at 0.15 m/s
    with pytest.raises(ValueError, match=r"formation\.teams\[1\]\.leader_offset: .*team 2's reference point .* "
                                         r"\(reversing or stopping"):
        FormationPlan.from_config(cfg, D)
    cfg["offset_transition_time"] = 20.0                                          # slowly: accepted
    FormationPlan.from_config(cfg, D)
