"""The bounded catch-up of a controller that joins a running formation (control/rejoin.py, N41):
Δ(t) and its derivatives checked numerically, the peak speed within the policy, the reference
model started at the measured pose; on the in-memory bus, team 1's controllers respawned after a
4 s outage bring their agents back without diverging."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from hybrid_team_control.control.rejoin import CatchUp, RejoinPolicy

sys.path.insert(0, str(Path(__file__).parent))


def _follower_X(x, y, phi):
    X = np.zeros(27)
    X[12:15] = x, y, phi
    return X


@pytest.mark.parametrize("follower", [True, False])
def test_the_catch_up_is_smooth_bounded_and_ends(follower):
    pol = RejoinPolicy(speed=0.1, yaw_rate=0.3, min_time=1.0)
    r = np.zeros(9)
    r[3] = 0.4                                    # the leader's tractor heading (leader layout)
    if follower:
        X = _follower_X(-1.2, 0.5, 0.6)
    else:
        X = np.array([-1.2, 0.5, 0.6, 0.5, 0.0, 0.0])
    cu = CatchUp(follower, X, r, 3.0, pol)
    d0 = math.hypot(-1.2, 0.5)
    assert cu.T == pytest.approx(15 * d0 / (8 * 0.1))            # the position, not the heading, limits T
    np.testing.assert_allclose(cu.offset(3.0, r)[:2], [-1.2, 0.5])    # starts at the measured pose
    assert not cu.offset(3.0 + cu.T, r).any() and cu.done(3.0 + cu.T)
    ts = np.linspace(3.0, 3.0 + cu.T, 4001)
    D = np.array([cu.offset(t, r) for t in ts])
    h = ts[1] - ts[0]
    speed = np.hypot(*np.gradient(D[:, :2], h, axis=0).T)
    assert speed.max() <= 0.1 * (1 + 1e-6) and speed.max() > 0.099       # the peak is the policy's
    if follower:                                 # Δ̇, Δ̈ are the derivatives of Δ (finite differences)
        np.testing.assert_allclose(np.gradient(D[:, 0:3], h, axis=0)[5:-5], D[5:-5, 3:6], atol=1e-6)
        np.testing.assert_allclose(np.gradient(D[:, 3:6], h, axis=0)[5:-5], D[5:-5, 6:9], atol=1e-5)
    else:                                        # v0 and dv0 get the speed along the heading
        along = -1.2 * np.cos(0.4 + D[:, 3]) + 0.5 * np.sin(0.4 + D[:, 3])
        dsig = np.gradient(D[:, 0] / -1.2, h)
        np.testing.assert_allclose(D[5:-5, 4], (along * dsig)[5:-5], atol=1e-6)
        assert np.all(D[:, [5, 6, 8]] == 0)
    assert np.all(np.abs(D[:, :2]) <= np.abs([-1.2, 0.5]) + 1e-12)          # no overshoot


def test_heading_limits_the_time_and_angles_are_wrapped():
    pol = RejoinPolicy(speed=1.0, yaw_rate=0.2, min_time=0.5)
    r = np.zeros(9)
    r[2] = math.pi - 0.1
    cu = CatchUp(True, _follower_X(0.01, 0.0, -math.pi + 0.1), r, 0.0, pol)
    assert cu.delta0[2] == pytest.approx(0.2)                # across ±pi: 0.2 rad, not 2pi - 0.2
    assert cu.T == pytest.approx(15 * 0.2 / (8 * 0.2))
    assert CatchUp(True, _follower_X(0.0, 0.0, 0.0), np.zeros(9), 0.0, pol).T == 0.5   # min_time


@pytest.mark.parametrize("bad", [{"speed": 0}, {"yaw_rate": -1}, {"min_time": float("nan")}, {"after_gap": "x"}])
def test_a_bad_policy_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        RejoinPolicy(**bad)


@pytest.mark.slow          # 25 s of stepping: in the full suite, not in `./run test --quick`
def test_respawned_controllers_bring_their_agents_back_after_a_long_outage(tmp_path):
    """Team 1's controller process dies at step 50 and is respawned at step 450 (4 s of simulated
    time; the formation has moved on ~0.6 m, the agents are held, then on the safe input). The new
    controllers start their reference models at the measured poses and catch up: no divergence,
    torques within twice the no-fault peak, each follower within 5 cm of its (catching-up)
    reference throughout, and the leader's and followers' distance to the formation shrinking."""
    from hybrid_team_control.runtime.controller_host import ControllerHost
    from test_lockstep_protocol import NodeSet, _scenario
    sc = _scenario(tmp_path, processes={"topics": "per_team", "agents_per_process": 3}, duration=30.0)
    ns = NodeSet(sc, 900)
    ns.run(50)
    team1 = sorted(ns.hosts[0].ctrl)
    ns.hosts[0].node.die()
    ns.run(400)
    node = ns.bus.node("respawned")
    h = ControllerHost(node, sc, team1, sc.gain_kind, 1.0)
    node.loop.append(lambda h=h: (h.retry() if h.pending else None, h.flush_diagnostics() if h.diag_queue else None))
    ns.hosts[0] = h
    peak, track, gap0, gap = {a: 0.0 for a in team1}, {a: 0.0 for a in team1}, {}, {}
    for k in range(450, 900):
        ns.run(1)
        for a in team1:
            c = h.ctrl[a]
            pose = ns.sim.X[a][12:14] if c.role == "follower" else ns.sim.X[a][:2]
            peak[a] = max(peak[a], float(np.abs(ns.sim.U[a]).max()))
            track[a] = max(track[a], float(np.hypot(*(pose - c.X_r[:2]))))
            gap[a] = float(np.hypot(*c.catch_up.offset(ns.sim.t, c.r_last)[:2])) if c.catch_up else 0.0
            gap0.setdefault(a, c.catch_up.distance if c.catch_up else 0.0)
    assert not ns.sim.failed
    assert all(c.rejoins == 1 for c in h.ctrl.values())
    assert all(gap0[a] > 0.3 and gap[a] < gap0[a] - 0.1 for a in team1), (gap0, gap)
    assert all(track[a] < 0.05 for a in team1 if "follower" in a), track
    base = NodeSet(sc, 900)
    base.run(450)
    base_peak = {a: 0.0 for a in team1}
    for _ in range(450, 900):
        base.run(1)
        for a in team1:
            base_peak[a] = max(base_peak[a], float(np.abs(base.sim.U[a]).max()))
    assert all(peak[a] <= 2 * base_peak[a] + 1.0 for a in team1), (peak, base_peak)
