"""Compiled tractor-trailer flow (25) and the simulator's RK4 step (models/tractor_trailer_kernels.py)
against TractorTrailer.dynamics and the Python RK4 loop the plant simulator ran before."""
import math

import numpy as np
import pytest

from hybrid_team_control.models import tractor_trailer_kernels as kern
from hybrid_team_control.models.params import load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer

RNG = np.random.default_rng(20260501)


@pytest.fixture(scope="module", params=["nominal", "true_plant"])
def model(request):
    return TractorTrailer(load_tractor_trailer(true_plant=request.param == "true_plant"))


def random_inputs(n):
    """States (articulation angle within +/-1.2 rad), torques and exogenous terms."""
    X = RNG.uniform([-3, -3, -math.pi, -math.pi, -1, -1], [3, 3, math.pi, math.pi, 1, 1], size=(n, 6))
    X[:, 3] = X[:, 2] + RNG.uniform(-1.2, 1.2, size=n)
    return X, RNG.uniform(-2, 2, size=(n, 2)), 0.1 * RNG.standard_normal((n, 6))


def reference_rk4(model, x, U, w, h, n):
    """PlantSimulator.advance's former RK4 loop over TractorTrailer.dynamics."""
    f = model.dynamics
    with np.errstate(over="raise", invalid="raise"):
        for _ in range(n):
            k1 = f(x, U) + w
            k2 = f(x + 0.5 * h * k1, U) + w
            k3 = f(x + 0.5 * h * k2, U) + w
            k4 = f(x + h * k3, U) + w
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def rel_err(a, b):
    return np.abs(a - b).max() / max(1.0, np.abs(b).max())


def test_flow_is_the_models_dynamics(model):
    consts = kern.constants(model)
    out = np.empty(6)
    for x, U, _ in zip(*random_inputs(200)):
        kern.flow(x, U, consts, out)
        assert rel_err(out, model.dynamics(x, U)) < 1e-12


def test_rk4_step_is_the_python_rk4_loop(model):
    for i, (x, U, w) in enumerate(zip(*random_inputs(60))):
        h, n = [(0.01, 1), (0.005, 2), (0.0025, 4), (0.001, 10)][i % 4]
        ref = reference_rk4(model, x, U, w, h, n)
        assert rel_err(model.rk4_step(x, U, w, h, n), ref) < 1e-12
        assert not np.array_equal(ref, x)


def test_rk4_step_reports_bad_inputs_and_non_finite_states(model):
    x, U, w = (a[0] for a in random_inputs(1))
    with pytest.raises(ValueError, match="U: non-finite"):
        model.rk4_step(x, np.array([np.nan, 0.0]), w, 0.01, 1)
    with pytest.raises(ValueError, match="w: non-finite"):
        model.rk4_step(x, U, np.r_[np.zeros(5), np.inf], 0.01, 1)
    with pytest.raises(ValueError, match="X_0: non-finite"):
        model.rk4_step(np.r_[x[:5], np.nan], U, w, 0.01, 1)
    with pytest.raises(FloatingPointError, match="non-finite"):
        model.rk4_step(x, np.array([1e150, 1e150]), w, 0.01, 1)      # overflows within the step
    for name, args in (("X_0", (x[:5], U, w)), ("U", (x, np.zeros(3), w)), ("w", (x, U, np.zeros(27)))):
        with pytest.raises(ValueError, match=f"{name}: expected a vector of length"):
            model.rk4_step(*args, 0.01, 1)
