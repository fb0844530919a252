"""A genuine TP model (issue 15 item 2): fast batched Jacobians, per-axis linearity, HOSVD that
discards, convex weights over the whole region, per-axis options validated
(design/tp_sampling.py, design/tp_model.py, design/design_config.py)."""
from __future__ import annotations

import numpy as np
import pytest

from hybrid_team_control.design import tp_model, tp_sampling
from hybrid_team_control.design.design_config import ScheduledCoordinate, load_design
from hybrid_team_control.design.lpv import SchedulingBox, numerical_jacobian
from hybrid_team_control.design.pipeline import build_agent

PAPER = "design/paper.yaml"


@pytest.fixture(scope="module")
def agents():
    cfg = load_design(PAPER)
    return {k: build_agent(k, cfg) for k in ("leader", "follower")}


@pytest.mark.parametrize("kind", ["leader", "follower"])
def test_batched_jacobian_equals_numerical_jacobian(agents, kind):
    ag = agents[kind]
    rng = np.random.default_rng(3)
    reg = ag.region
    E = np.array([reg.embed(rng.uniform(reg.lower, reg.upper)) for _ in range(25)])
    J = tp_sampling.batch_jacobian(ag.error_system, E)
    ref = np.array([numerical_jacobian(ag.error_system.f, e) for e in E])
    assert J.shape == ref.shape
    assert np.abs(J - ref).max() <= 1e-7 * max(1.0, np.abs(ref).max())


def test_fallback_for_other_error_systems():
    class Quad:
        n = 2

        def f(self, e):
            return np.array([e[0] * e[1], np.sin(e[0])])
    E = np.array([[0.3, -0.2], [1.0, 2.0]])
    J = tp_sampling.batch_jacobian(Quad(), E)
    assert np.allclose(J[1], [[2.0, 1.0], [np.cos(1.0), 0.0]], atol=1e-8)


def _box(lower, upper, points):
    n = len(lower)
    return SchedulingBox([f"p{i}" for i in range(n)], np.arange(n), np.array(lower, float),
                         np.array(upper, float), np.array(points), np.zeros(n))


def test_linearity_detection_on_a_synthetic_function():
    # A(p) = [[p0, p0 p1], [sin(3 p2), 1]]: p0, p1 multilinear (affine per axis), p2 nonlinear, p3 absent
    def jac(E):
        return np.array([[[e[0], e[0] * e[1]], [np.sin(3 * e[2]), 1.0]] for e in E])
    box = _box([-1, -1, -1, -1], [1, 1, 1, 1], [2, 2, 7, 2])
    rep = tp_sampling.axis_linearity(jac, box, rng=0)
    kinds = [tp_sampling.classify_axis(r, tp_sampling.LINEARITY_TOL) for r in rep]
    assert kinds == ["affine", "affine", "nonlinear", "constant"]
    grids = tp_sampling.axis_grids(box, kinds, [2, 2, 7, 2])
    assert [g.size for g in grids] == [2, 2, 7, 1]


def test_hosvd_discards_on_a_nonlinear_axis_within_the_stated_bound():
    # a smooth nonlinear axis on 11 points: singular values decay, sv_tol 1e-3 keeps fewer
    grids = [np.linspace(-1, 1, 11), np.linspace(0, 1, 2)]
    P = np.array(np.meshgrid(*grids, indexing="ij"))
    data = np.stack([np.stack([np.exp(P[0]) * (1 + P[1]), np.cos(2 * P[0])], -1),
                     np.stack([np.ones_like(P[0]), P[1] * np.sin(P[0])], -1)], -2)
    tp, sv = tp_model.tp_from_tensor(data, [-1, 0], [1, 1], grids, hull="cno", sv_tol=1e-3,
                                     keep_constant=True)
    assert tp.kept_ranks[0] < 11 and tp.kept_ranks[0] < sv[0].size
    assert tp.discarded[0] <= 1e-3 * sv[0].max() and tp.discarded[0] > 0
    V = tp.vertices.reshape(tuple(tp.ranks) + data.shape[2:])
    err = np.linalg.norm(tp_model.approx_tensor(V, tp.weights) - data)
    bound = tp_model.truncation_bound(sv, tp.kept_ranks)
    assert err <= bound * (1 + 1e-9) + 1e-12
    assert tp.ranks == tp.kept_ranks          # the constant is in the basis: no extra weight


@pytest.fixture(scope="module")
def follower_tp(agents):
    ag = agents["follower"]
    opts = [("auto", 5, 1e-2)] * 4 + [("auto", 2, None)] * 3
    return tp_sampling.build_tp(ag.error_system, ag.box, ag.region, ag.lmi_states, opts, hull="cno",
                                sv_tol=3e-3, rng=0)


def test_follower_tp_discards_and_reports(follower_tp):
    tp, rep = follower_tp
    joints = rep["axes"][:4]
    assert all(a["kind"] == "nonlinear" and a["points"] == 5 and a["kept"] < a["points"] for a in joints)
    assert all(0 < a["discarded_rel"] <= 1e-2 for a in joints)
    assert [a["kind"] for a in rep["axes"][4:]] == ["affine"] * 3
    assert rep["L"] == tp.n_vertices == int(np.prod(tp.ranks))
    assert rep["grid_error_rel"] <= rep["hosvd_bound_rel"] * (1 + 1e-9)


def test_weights_are_convex_on_the_whole_region(agents, follower_tp):
    tp, _ = follower_tp
    ag = agents["follower"]
    rng = np.random.default_rng(7)
    reg = ag.region
    H = np.array([tp.weights_at(ag.box.extract(reg.embed(rng.uniform(reg.lower, reg.upper))))
                  for _ in range(1000)])
    assert H.min() >= -1e-12
    assert np.allclose(H.sum(axis=1), 1.0, atol=1e-10)


def _axis(**kw):
    m = {"name": "x", "index": 3, "range": [-1.0, 1.0], "points": 2, **kw}
    return ScheduledCoordinate.parse(m, "f.yaml: agents.leader.scheduling[0]", 15)


@pytest.mark.parametrize("kw, match", [
    ({"points": 1}, r"scheduling\[0\]\.points: need an integer >= 2"),
    ({"points": 500}, r"\.points: need an integer >= 2 and <= 65"),
    ({"points": 2.5}, r"\.points"),
    ({"linearity": "cubic"}, r"\.linearity: expected auto"),
    ({"linearity": "affine", "points": 7}, r"an affine axis is sampled at its 2 end points"),
    ({"sv_tol": -1e-3}, r"\.sv_tol: expected a relative singular-value tolerance"),
    ({"sv_tol": "small"}, r"\.sv_tol"),
    ({"colour": 1}, r"expected keys name, index, range, points"),
])
def test_bad_axis_options_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        _axis(**kw)


def test_good_axis_options_parse():
    c = _axis(points=9, linearity="nonlinear", sv_tol=1e-3)
    assert (c.points, c.linearity, c.sv_tol) == (9, "nonlinear", 1e-3)
    assert (_axis().linearity, _axis().sv_tol) == ("auto", None)


def test_tp_options_on_a_region_item_are_refused(tmp_path):
    text = open(PAPER).read().replace('{name: "w~", index: 14, range: [-0.1, 0.1]}',
                                      '{name: "w~", index: 14, range: [-0.1, 0.1], sv_tol: 1.0e-3}')
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ValueError, match=r"region\[5\]: points, linearity, sv_tol are TP options"):
        load_design(p)


def test_too_large_grid_is_refused():
    box = _box([0, 0, 0, 0], [1, 1, 1, 1], [65] * 4)
    with pytest.raises(ValueError, match="exceeds"):
        tp_sampling.axis_grids(box, ["nonlinear"] * 4, [65] * 4)
