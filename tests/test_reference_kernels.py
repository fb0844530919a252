"""The compiled reference side of a control step (design/reference_kernels.py) against the
reference layer it replaces in the loop: trailer_planar_from_leader (30), ReferenceModel.step
(exact ZOH of (27)/(28)) and ReferenceModel.steady_state (Remark 1)."""
import numpy as np
import pytest

from hybrid_team_control.control import reference_kernels as rk
from hybrid_team_control.control.reference import ReferenceModel, trailer_planar_from_leader

D = 0.7      # hitch length


def _sample(rng):
    r = rng.normal(size=9)
    r[2:4] = rng.uniform(-8.0, 8.0, 2)        # headings several turns away
    return r


@pytest.mark.parametrize("follower", [False, True])
@pytest.mark.parametrize("model", [ReferenceModel(rate=10.0),
                                   ReferenceModel(A_r=-np.diag(np.arange(1.0, 10.0)), B_r=np.diag(np.arange(2.0, 11.0)))])
def test_reference_step_matches_the_reference_layer(follower, model):
    rng = np.random.default_rng(7)
    S = model.steady_state_gain
    X_r, r_prev = None, None
    for k in range(200):
        r01, off = _sample(rng), rng.normal(size=9)
        want_r = (trailer_planar_from_leader(r01, D) if follower else r01) + off
        restart = X_r is None or k % 50 == 0
        dt = 0.01 * (1 + k % 3)
        if restart:
            want_X = model.steady_state(want_r)
            Ad = Bd = S
            Xp = rp = np.zeros(9)
        else:
            want_X = model.step(X_r, r_prev, dt)
            (Ad, Bd), Xp, rp = model.zoh(dt), X_r, r_prev
        r, X = np.empty(9), np.empty(9)
        rk.reference_step(r01, off, follower, D, restart, Ad, Bd, S, Xp, rp, X, r)
        np.testing.assert_allclose(r, want_r, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(X, want_X, rtol=1e-12, atol=1e-12)
        X_r, r_prev = X, r


def test_trailer_planar_matches_the_vectorised_layer():
    rng = np.random.default_rng(3)
    R = np.array([_sample(rng) for _ in range(64)])
    want = trailer_planar_from_leader(R, D)
    got = np.empty_like(R)
    for i, r0 in enumerate(R):
        rk.trailer_planar(r0, D, got[i])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_steady_state_gain_is_the_fixed_point():
    m = ReferenceModel(A_r=-np.diag(np.arange(1.0, 10.0)), B_r=np.diag(np.arange(2.0, 11.0)))
    r = np.random.default_rng(1).normal(size=9)
    X = m.steady_state_gain @ r
    np.testing.assert_allclose(m.derivative(X, r), 0.0, atol=1e-12)       # dX_r/dt = 0 at rest
    np.testing.assert_allclose(m.step(X, r, 0.01), X, rtol=1e-12, atol=1e-12)
