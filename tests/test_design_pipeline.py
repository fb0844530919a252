"""The offline design pipeline end to end on a reduced configuration, the artifacts, verify-gains
and the run-time PDC law (69)."""
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from hybrid_team_control.design import lmi, pipeline
from hybrid_team_control.design.design_config import TpOptions
from hybrid_team_control.control.pdc import PDCLaw, StaleGains
from hybrid_team_control.models.tractor_trailer import TractorTrailer

SMALL = Path(__file__).parent / "data" / "design_small.yaml"


@pytest.fixture(scope="module")
def small_design(tmp_path_factory):
    out = tmp_path_factory.mktemp("gains")
    summary = pipeline.run_design(SMALL, out, progress=lambda msg: None)
    return out, summary


@pytest.mark.slow
def test_reduced_design_runs_end_to_end_and_is_certified(small_design):
    out, summary = small_design
    for kind in ("hinf", "h2"):
        rep = pipeline.verify_artifact(out / f"leader_{kind}.npz")
        assert rep["ok"] and rep["gains_match"]
        assert max(rep["max_eig"]) < -1e-4 and rep["min_eig_W"] > 0
        assert summary[f"leader_{kind}"]["vertices"] == len(rep["max_eig"]) >= 4


def test_gains_stabilise_every_vertex(small_design):
    out, _ = small_design
    a = pipeline.load_artifact(out / "leader_hinf.npz")
    for A_k, K_k in zip(a["vertices_A"], a["K"]):
        assert np.linalg.eigvals(A_k + a["g"] @ K_k).real.max() < 0


def test_h2_bound_is_the_objective(small_design):
    out, _ = small_design
    a = pipeline.load_artifact(out / "leader_h2.npz")
    bound = a["e0"] @ np.linalg.solve(a["W"], a["e0"])
    assert float(a["lambda_h2"]) >= bound * (1 - 1e-5)


def test_artifact_records_model_hash_and_configuration(small_design):
    out, _ = small_design
    a = pipeline.load_artifact(out / "leader_hinf.npz")
    assert str(a["model_hash"]) == TractorTrailer().model_hash       # recomputed from the parameters
    assert yaml.safe_load(str(a["config_yaml"]))["rho"] == 6.5
    assert float(a["approx_error_max"]) < 1e-2


def test_pdc_law_and_stale_gains(small_design):
    out, _ = small_design
    path = out / "leader_hinf.npz"
    law = PDCLaw(path, expected_model_hash=TractorTrailer().model_hash)
    e = np.random.default_rng(0).normal(size=15) * 0.1
    h = law.weights(e)
    assert np.all(h >= -1e-12) and abs(h.sum() - 1) < 1e-12
    assert np.allclose(law(e), np.tensordot(h, law.K, axes=1) @ e)
    with pytest.raises(StaleGains, match="re-run"):
        PDCLaw(path, expected_model_hash="0" * 64)
    with pytest.raises(ValueError, match="length 15"):
        law(np.zeros(14))


def test_tampered_certificate_is_refused(small_design, tmp_path):
    out, _ = small_design
    a = dict(np.load(out / "leader_hinf.npz", allow_pickle=False))
    a["W"] = a["W"] * -1.0
    bad = tmp_path / "bad.npz"
    np.savez(bad, **a)
    rep = pipeline.verify_artifact(bad)
    assert not rep["ok"] and rep["min_eig_W"] < 0


@pytest.mark.slow              # in the full suite, not in --quick
def test_estimated_model_error_makes_this_design_infeasible_with_a_clear_error(tmp_path):
    """Assumption IV.1 bounds estimated from the +/-10 % true plant: (76) has no solution here; the
    error names the vertex (this is a finding, recorded in design/NOTES.md)."""
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["model_error"] = "estimate"
    path = tmp_path / "design.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(lmi.InfeasibleDesign, match=r"vertex \d+"):
        pipeline.run_design(path, tmp_path / "out", kinds=("hinf",), progress=lambda msg: None)
    assert not (tmp_path / "out" / "leader_hinf.npz").exists()


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.update(rhoo=1), "unknown key 'rhoo'"),
    (lambda c: c["agents"]["leader"]["weights"].update(R=[1.0]), r"weights.R: expected 2"),
    (lambda c: c.update(solver="MOSEK"), "solver"),
    (lambda c: c["agents"]["leader"]["scheduling"][0].update(index=99), "outside the error state"),
    (lambda c: c.update(model_error="maybe"), "model_error"),
    (lambda c: c.update(lemma_rows="some"), "lemma_rows"),
    (lambda c: c.update(h2={"x0": [0.1, 0.1]}), "h2: unknown key 'x0'"),
    (lambda c: c.update(tp={"max_rank": 0}), "tp.max_rank"),
    (lambda c: c["agents"]["leader"].update(coupled_agents=0), "coupled_agents: expected an integer >= 1"),
    (lambda c: c["agents"]["leader"].update(region=[{"name": "v", "index": 4, "range": [0, 1]}]),
     "region: an index is scheduled twice"),
])
def test_bad_design_configuration(tmp_path, edit, message):
    cfg = yaml.safe_load(SMALL.read_text())
    edit(cfg)
    path = tmp_path / "design.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match=message):
        agent = pipeline.build_agent("leader", pipeline.load_design(path))
        del agent


def test_design_file_is_read_into_frozen_sections_with_their_defaults():
    cfg = pipeline.load_design(SMALL)
    assert cfg.text == SMALL.read_text() and cfg.path == str(SMALL)
    assert (cfg.reference_rate, cfg.rho, cfg.solver, cfg.margin) == (10.0, 6.5, "CLARABEL", 1e-3)
    assert cfg.tp == TpOptions("cno", 1e-6, None) and cfg.h2.initial_position_error == (0.5, 0.5)
    assert cfg.cutting_planes.solver_options() == {"cutting_planes": False} and cfg.lemma_rows == "all"
    leader = cfg.agent("leader")
    assert cfg.agent_types == ["leader"] and leader.model_error == cfg.model_error == "zero"
    assert (leader.region, leader.lmi_exclude, leader.max_gain, leader.model_error_coordinates) == ((), (), None, None)
    assert [(c.index, c.points) for c in leader.scheduling] == [(4, 2), (11, 3), (13, 2)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.rho = 1.0
    with pytest.raises(ValueError, match="no 'follower' design"):
        cfg.agent("follower")


def test_missing_gain_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        pipeline.load_artifact(tmp_path / "nope.npz")


def test_verify_gains_command(small_design, tmp_path):
    import subprocess
    import sys
    out, _ = small_design
    exe = str(Path(sys.executable).parent / "hybrid-team")
    res = subprocess.run([exe, "verify-gains", str(out / "leader_hinf.npz")], capture_output=True, text=True)
    assert res.returncode == 0 and "certificate: VALID" in res.stdout
    assert res.stdout.count("\n") > 12                      # one line per vertex
    assert "certified region of" in res.stdout               # and the region it certifies (N46)
    sched = yaml.safe_load(SMALL.read_text())["agents"]["leader"]["scheduling"]
    for item in sched:
        assert re.search(rf"scheduling\s+{re.escape(item['name'])}\s", res.stdout), item["name"]
    a = dict(np.load(out / "leader_hinf.npz", allow_pickle=False))
    a["Y"] = a["Y"] * 50.0
    bad = tmp_path / "bad.npz"
    np.savez(bad, **a)
    res = subprocess.run([exe, "verify-gains", str(bad)], capture_output=True, text=True)
    assert res.returncode == 1 and "NOT VALID" in res.stdout


@pytest.mark.slow
def test_matched_lemma_bound_certifies_the_design_with_estimated_model_error(tmp_path):
    """N18: with Lemma 1 applied to the velocity rows only (2 g g^T instead of 2I), the same region
    is certified with Delta F, Delta eps estimated from the true plant; verify-gains re-checks it
    with the stored E."""
    cfg = yaml.safe_load(SMALL.read_text())
    cfg["model_error"] = "estimate"
    cfg["lemma_rows"] = "matched"
    path = tmp_path / "design.yaml"
    path.write_text(yaml.safe_dump(cfg))
    pipeline.run_design(path, tmp_path / "out", kinds=("hinf",), progress=lambda msg: None)
    a = pipeline.load_artifact(tmp_path / "out" / "leader_hinf.npz")
    assert np.abs(a["delta_F"]).max() > 0.1                     # the model error is really there
    assert np.allclose(a["lemma_rows"], a["g"])
    rep = pipeline.verify_artifact(tmp_path / "out" / "leader_hinf.npz")
    assert rep["ok"] and max(rep["max_eig"]) < 0
