"""The committed gains of the paper's configuration (design/gains/, `hybrid-team design design/paper.yaml`):
they belong to the package's nominal models, to the committed design file, and their certificates
hold when re-evaluated with numpy from the stored arrays alone (no solver, no lmi.py helpers)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.control.pdc import PDCLaw, StaleGains
from hybrid_team_control.models.biped import Biped
from hybrid_team_control.models.params import fingerprint, load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer

ROOT = Path(__file__).resolve().parents[1]
GAINS = ROOT / "design" / "gains"
DESIGN = ROOT / "design" / "paper.yaml"
ARTIFACTS = [f"{agent}_{kind}.npz" for agent in ("leader", "follower") for kind in ("hinf", "h2")]
LOADERS = {"leader": load_tractor_trailer, "follower": load_biped}


@pytest.fixture(scope="module")
def artifacts():
    out = {}
    for name in ARTIFACTS:
        with np.load(GAINS / name, allow_pickle=False) as z:
            out[name] = {k: z[k] for k in z.files}
    return out


# ----------------------------------------------------------------------------- (a) model hash
@pytest.mark.parametrize("name", ARTIFACTS)
def test_model_hash_is_the_hash_of_the_nominal_parameters(artifacts, name):
    a = artifacts[name]
    agent = str(a["agent_type"])
    recomputed = fingerprint(LOADERS[agent]())                # what pipeline.build_agent stores
    assert str(a["model_hash"]) == recomputed
    model = TractorTrailer(load_tractor_trailer()) if agent == "leader" else Biped(load_biped())
    assert model.model_hash == recomputed                     # what a controller compares against
    assert fingerprint(LOADERS[agent](true_plant=True)) != recomputed   # the true plant is another model


def test_artifacts_come_from_the_committed_design_file(artifacts):
    """Editing design/paper.yaml without re-running the design makes the committed gains stale."""
    text = DESIGN.read_text()
    cfg = yaml.safe_load(text)
    for name, a in artifacts.items():
        assert str(a["config_yaml"]) == text, f"{name}: re-run `hybrid-team design design/paper.yaml`"
        agent, kind = name[:-4].split("_")
        assert str(a["agent_type"]) == agent and str(a["design_kind"]) == kind
        assert float(a["rho"]) == (cfg["rho"] if kind == "hinf" else np.inf)
        assert np.array_equal(a["sched_indices"], [it["index"] for it in cfg["agents"][agent]["scheduling"]])


# ----------------------------------------------------------------------------- (b) certificates
def _block(a, k):
    """The (76)/(78) block of vertex k from the stored arrays, written out with numpy only:
    [[Phi, Y^T, W Cq^T, W dF^T], [Y, -Rt^-1, 0, 0], [Cq W, 0, -I, 0], [dF W, 0, 0, -I]]."""
    A, W, Y, g, E = a["vertices_A"][k], a["W"], a["Y"][k], a["g"], a["lemma_rows"]
    n, m = g.shape
    Rt = a["R"] + float(a["delta_eps"]) ** 2 * np.eye(m)
    Phi = A @ W + W @ A.T + g @ Y + Y.T @ g.T + 2.0 * E @ E.T
    if str(a["design_kind"]) == "hinf":
        Phi = Phi + (a["D"] @ a["D"].T + a["Am"] @ a["Am"].T) / float(a["rho"]) ** 2
    w, V = np.linalg.eigh(a["Qt"])                            # Cq^T Cq = Qt (Qt is singular: no Cholesky)
    Cq = (V[:, w > 1e-12 * w.max()] * np.sqrt(w[w > 1e-12 * w.max()])).T
    dF = a["delta_F"]
    q, r = Cq.shape[0], dF.shape[0]
    Z = np.zeros
    F = np.block([[Phi, Y.T, W @ Cq.T, W @ dF.T],
                  [Y, -np.linalg.inv(Rt), Z((m, q)), Z((m, r))],
                  [Cq @ W, Z((q, m)), -np.eye(q), Z((q, r))],
                  [dF @ W, Z((r, m)), Z((r, q)), -np.eye(r)]])
    return 0.5 * (F + F.T)


@pytest.mark.parametrize("name", ARTIFACTS)
def test_certificate_is_strictly_feasible_from_the_stored_arrays(artifacts, name):
    a = artifacts[name]
    margin = float(a["margin"])
    L = a["vertices_A"].shape[0]
    assert L >= 100                                            # the paper's L ~ 160 (N20: 128)
    max_eig = np.array([np.linalg.eigvalsh(_block(a, k)).max() for k in range(L)])
    assert max_eig.max() < -0.5 * margin                       # every vertex, with margin
    np.testing.assert_allclose(max_eig, a["cert_max_eig"], rtol=1e-6, atol=1e-9)   # what was stored
    W = a["W"]
    assert np.allclose(W, W.T, rtol=0, atol=1e-9 * np.abs(W).max())
    min_w = np.linalg.eigvalsh(0.5 * (W + W.T)).min()
    assert min_w > 0.5 * margin and min_w >= float(a["w_min"]) * (1 - 1e-6)
    if str(a["design_kind"]) == "h2":                         # (80), sign corrected: lambda >= e0^T W^-1 e0
        bound = a["e0"] @ np.linalg.solve(W, a["e0"])
        assert 0 < bound <= float(a["lambda_h2"]) * (1 + 1e-5)


@pytest.mark.parametrize("name", ARTIFACTS)
def test_gains_are_the_certified_ones_and_their_poles_lie_in_the_region(artifacts, name):
    a = artifacts[name]
    keep = a["lmi_states"]
    n = a["K"].shape[2]
    excluded = np.setdiff1d(np.arange(n), keep)
    K_lmi = np.linalg.solve(a["W"], a["Y"].transpose(0, 2, 1)).transpose(0, 2, 1)      # K_k = Y_k W^-1
    np.testing.assert_allclose(a["K"][:, :, keep], K_lmi, rtol=1e-6, atol=1e-9)
    assert not np.any(a["K"][:, :, excluded])                  # scheduling parameters get no feedback
    cfg = yaml.safe_load(str(a["config_yaml"]))["agents"][str(a["agent_type"])]
    alpha, h = cfg["pole_region"]["min_decay"], cfg["pole_region"]["sample_time"]
    assert np.allclose(a["pole_region"], [alpha, 0.5 / h, 0.5 / h - alpha, h])   # [alpha, c, r, h] (N49)
    c, r = 0.5 / h, 0.5 / h - alpha
    for A, K in zip(a["vertices_A"], a["K"][:, :, keep]):     # every vertex loop has its poles in the region
        ev = np.linalg.eigvals(A + a["g"] @ K)
        assert ev.real.max() < -alpha and np.abs(ev + c).max() < r and np.abs(ev).max() < 1.0 / h


@pytest.mark.parametrize("agent, box, region", [("leader", 0.02, 0.02), ("follower", 0.15, 0.45)])
def test_tp_approximation_errors_are_within_the_measured_bounds(artifacts, agent, box, region):
    """||A - sum h_k A_k|| / ||A|| on 1000 random off-grid points of the scheduling box and of the whole
    region (N20: leader 1.2e-2 / 1.2e-2, follower 0.13 / 0.40 with 2-point grids)."""
    for kind in ("hinf", "h2"):
        a = artifacts[f"{agent}_{kind}.npz"]
        assert 0 < float(a["approx_error_mean"]) <= float(a["approx_error_max"]) < box
        assert float(a["region_error_max"]) < region
        assert np.array_equal(a["tp_vertices"].shape[0:1], a["K"].shape[0:1])


def test_leader_design_includes_the_estimated_model_error(artifacts):
    """The leader is designed with the Assumption IV.1 bounds of the +-10 % / friction true plant on
    the velocity-type coordinates (N20); the follower nominally (no such bound exists, N20)."""
    for kind in ("hinf", "h2"):
        lead, fol = artifacts[f"leader_{kind}.npz"], artifacts[f"follower_{kind}.npz"]
        assert str(lead["model_error"]) == "estimate" and float(lead["delta_eps"]) > 0.05
        dF = np.diag(lead["delta_F"])
        assert np.array_equal(np.flatnonzero(dF), lead["delta_F_coordinates"]) and dF.max() > 0.3
        assert str(fol["model_error"]) == "zero" and not np.any(fol["delta_F"])
        for a in (lead, fol):
            assert np.allclose(a["lemma_rows"], a["g"])           # lemma_rows: matched (N18)


# ----------------------------------------------------------------------------- (c) stale gains
@pytest.mark.parametrize("agent", ["leader", "follower"])
def test_controller_refuses_gains_of_another_model(agent):
    path = GAINS / f"{agent}_hinf.npz"
    params = LOADERS[agent]()
    law = PDCLaw(path, expected_model_hash=fingerprint(params))          # the right model: accepted
    e = np.zeros(law.n)
    assert np.array_equal(law(e), np.zeros(law.K.shape[1]))
    if agent == "leader":
        other = dataclasses.replace(params, m_t1=params.m_t1 * 1.01)
    else:
        other = dataclasses.replace(params, masses=params.masses * 1.01)
    with pytest.raises(StaleGains, match="re-run `hybrid-team design`"):
        PDCLaw(path, expected_model_hash=fingerprint(other))


# ----------------------------------------------------------------------------- design options used here
@pytest.mark.parametrize("edit, message", [
    (lambda c: c["agents"]["leader"].update(model_error_coordinates=[4, 99]), "model_error_coordinates"),
    (lambda c: c["agents"]["leader"].update(model_error_coordinates=[4, 4]), "model_error_coordinates"),
    (lambda c: c["agents"]["follower"].update(model_error="maybe"), "agents.follower: model_error"),
    (lambda c: c["agents"]["follower"].update(lemma_rows="some"), "agents.follower: lemma_rows"),
    (lambda c: c.update(cutting_planes={"n_init": 0}), "cutting_planes"),
    (lambda c: c.update(cutting_planes={"rounds": 3}), "cutting_planes"),
    (lambda c: c.update(cutting_planes="yes"), "cutting_planes"),
    (lambda c: c.update(roster={"teams": 3, "followers_per_team": 6}), r"roster: removed \(.*never read at run time"),
])
def test_bad_options_of_the_paper_design_are_refused(tmp_path, edit, message):
    from hybrid_team_control.design import pipeline
    cfg = yaml.safe_load(DESIGN.read_text())
    edit(cfg)
    path = tmp_path / "design.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match=message):
        pipeline.load_design(path)


def test_per_agent_options_default_to_the_top_level_ones(tmp_path):
    from hybrid_team_control.design import pipeline
    cfg = pipeline.load_design(DESIGN)
    assert cfg.agent("leader").model_error == "estimate" == cfg.model_error
    assert cfg.agent("follower").model_error == "zero"
    assert cfg.agent("follower").lemma_rows == cfg.lemma_rows == "matched"
    assert cfg.agent("follower").model_error_coordinates is None


def test_follower_certificates_cover_the_gait_position_correction():
    """N29: the gait walks the body at xdot_d - k_x (X_R - X_d), which puts -k_x on the X~_R diagonal
    of every vertex matrix; the stored W, Y still satisfy (76) / (78) at every vertex with the gait's
    default k_x. The check can fail: H2 with k_x = 100 does not hold (measured 2026-12-22: H2 holds to
    k_x = 50, H-inf to 100)."""
    from hybrid_team_control.design import pipeline as P
    from hybrid_team_control.control.gait import GaitParams
    for kind in ("hinf", "h2"):
        rep = P.verify_artifact(GAINS / f"follower_{kind}.npz")
        pc = rep["position_correction"]
        assert pc["gain"] == GaitParams().position_gain == 0.5
        assert len(pc["max_eig"]) == 128 and max(pc["max_eig"]) < 0 and rep["ok"]
    bad = P.verify_artifact(GAINS / "follower_h2.npz", position_gain=100.0)
    assert max(bad["position_correction"]["max_eig"]) > 0 and not bad["ok"]
    assert "position_correction" not in P.verify_artifact(GAINS / "leader_hinf.npz")
    assert "position_correction" not in P.verify_artifact(GAINS / "follower_hinf.npz", position_gain=0.0)
