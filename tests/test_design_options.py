"""Design options of N21: task joints as scheduling parameters (`lmi_exclude`) and the gain bound
(`max_gain`), run end to end through the pipeline on small designs."""
import numpy as np
import pytest
import yaml

from hybrid_team_control.design import pipeline as P
from hybrid_team_control.control.error_system import FollowerErrorSystem
from hybrid_team_control.design.lpv import numerical_jacobian

TASK = list(range(9, 17))


def _cfg(tmp_path, agents, **top):
    base = yaml.safe_load(open("design/paper.yaml"))
    cfg = {"version": 1, "reference_rate": 10.0, "rho": 6.5, "solver": "CVXOPT", "margin": 1e-3,
           "model_error": "zero", "lemma_rows": "matched", "coupling": base["coupling"],
           "agents": {}}
    for kind, extra in agents.items():
        a = {k: base["agents"][kind][k] for k in ("model", "coupled_agents", "weights")}
        a.update(extra)
        cfg["agents"][kind] = a
    cfg.update(top)
    p = tmp_path / "d.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def test_follower_task_joints_are_uncontrollable_integrators():
    """The reason for lmi_exclude (N21a): rank of [g, Ag, ...] is 24 of 36 at the operating point,
    and with the task joints removed the non-reference part is controllable."""
    es = FollowerErrorSystem()
    e = np.zeros(36)
    e[3] = 0.1
    A, g = numerical_jacobian(es.f, e), es.input_matrix()

    def rank(A, g):
        C = np.hstack([np.linalg.matrix_power(A, k) @ g for k in range(6)])
        s = np.linalg.svd(C, compute_uv=False)
        return int((s > 1e-8 * s[0]).sum())
    assert rank(A, g) == 24
    keep = [i for i in range(9, 36) if i not in TASK]          # without X_r (autonomous) and q~_task
    assert rank(A[np.ix_(keep, keep)], g[keep]) == len(keep) == 19


@pytest.mark.slow              # in the full suite, not in --quick
def test_follower_design_with_excluded_task_joints_and_gain_bound(tmp_path):
    path = _cfg(tmp_path, {"follower": {
        "scheduling": [{"name": "knee L", "index": 15, "range": [-0.1, 0.1], "points": 2},
                       {"name": "v_leg x L", "index": 24, "range": [-0.1, 0.1], "points": 2}],
        "lmi_exclude": TASK, "max_gain": 100.0}})
    summary = P.run_design(path, tmp_path / "gains", kinds=("hinf",), progress=lambda m: None)
    f = tmp_path / "gains" / "follower_hinf.npz"
    a = P.load_artifact(f)
    assert a["K"].shape[2] == 36 and a["W"].shape == (28, 28)
    assert not np.any(a["K"][:, :, TASK])                      # parameters get no feedback
    assert np.array_equal(a["lmi_states"], [i for i in range(36) if i not in TASK])
    w_min = float(a["w_min"])
    assert w_min == pytest.approx(1.0 / (1e-4 * 100.0))
    assert np.linalg.eigvalsh(a["W"]).min() >= w_min * (1 - 1e-6)
    assert max(np.linalg.norm(K, 2) for K in a["K"]) <= 100.0 * (1 + 1e-6)
    v = P.verify_artifact(f)
    assert v["ok"] and max(v["max_eig"]) < 0
    # the closed loop of every vertex is Hurwitz with the fast pole inside the 100 Hz ZOH limit
    for k in range(a["K"].shape[0]):
        ev = np.linalg.eigvals(a["vertices_A"][k] + a["g"] @ a["K"][k][:, a["lmi_states"]])
        assert ev.real.max() < 0 and ev.real.min() > -2.0 / 0.01
    assert summary["follower_hinf"]["vertices"] == 4
    # a tampered gain (nonzero on an excluded column) is caught by verify-gains
    bad = dict(a)
    bad["K"] = a["K"].copy()
    bad["K"][0, 0, 9] = 1.0
    P.write_artifact(tmp_path / "bad.npz", bad)
    assert not P.verify_artifact(tmp_path / "bad.npz")["ok"]


@pytest.mark.parametrize("key,value,match", [
    ("lmi_exclude", [3], "lmi_exclude"), ("lmi_exclude", [9, 9], "lmi_exclude"),
    ("lmi_exclude", "9..16", "lmi_exclude"), ("max_gain", -1, "max_gain"), ("max_gain", True, "max_gain")])
def test_bad_options_are_refused(tmp_path, key, value, match):
    path = _cfg(tmp_path, {"follower": {
        "scheduling": [{"name": "knee L", "index": 15, "range": [-0.1, 0.1], "points": 2}], key: value}})
    with pytest.raises(ValueError, match=match):
        P.load_design(path)
