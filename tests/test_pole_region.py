"""LMI pole regions (D-stability) in place of the gain cap (issue 15 item 3, design/NOTES.md N49):
the structured solver's algebra, agreement with cvxpy, the committed design's discretised loops at
random region points, the configuration's validation and verify-gains on corrupted artifacts."""
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hybrid_team_control.design import lmi
from hybrid_team_control.design.lmi_blocks import _prepare
from hybrid_team_control.design.lmi_regions import PoleRegion, region_blocks, sampled_loop_check, zoh
from hybrid_team_control.design.lmi_structured import _StructuredSDP

ROOT = Path(__file__).resolve().parents[1]
GAINS = ROOT / "design" / "gains"


def _small(region, kind="hinf", L=5, n=6, m=2, seed=3):
    ex = lmi.example_vertex_set(n=n, m=m, L=L, seed=seed)
    d = _prepare(kind, ex["A"], ex["D"], ex["Am"], ex["g"], ex["Qt"], ex["R"], ex.get("dF", 0.0),
                 ex.get("deps", 0.0), 5.0 if kind == "hinf" else None,
                 e0=np.ones(n) if kind == "h2" else None)
    d.region = region
    return ex, d


def _sym_cones(sdp, rng):
    """A random vector of symmetric cone matrices in cvxopt's layout."""
    parts = []
    for s in sdp.sdims:
        X = rng.standard_normal((s, s))
        parts.append((X + X.T).ravel())
    return np.concatenate(parts)


@pytest.mark.parametrize("kind", ["hinf", "h2"])
def test_structured_operator_adjoint_and_schur_complement_with_region_blocks(kind):
    """<G x, z> = <x, G^T z>, and the structured Schur complement equals G^T (Z (.) Z) G assembled
    column by column from G, with the decay and disk families present."""
    region = PoleRegion.validated(2.5, 6.0, 4.0, None, "test")     # c - r = 2 < alpha: both blocks imposed
    assert region.decay_block and region.has_disk
    _, d = _small(region, kind)
    sdp = _StructuredSDP(d, list(range(d.L)), 1e-3)
    assert [f.name for f in sdp.families] == ["main", "decay", "disk"]
    rng = np.random.default_rng(0)
    x = rng.standard_normal(sdp.nx)
    z = _sym_cones(sdp, rng)
    assert np.dot(sdp._G(x), z) == pytest.approx(np.dot(x, sdp._GT(*sdp._split(z))), rel=1e-10)
    # random positive definite cone scalings Z_i; H x = G^T (Z G x Z)
    Zs = []
    for s in sdp.sdims:
        X = rng.standard_normal((s, s))
        Zs.append(X @ X.T + s * np.eye(s))
    Z0, o, Zf = Zs[0], 1, []
    for f in sdp.families:
        Zf.append(np.stack(Zs[o:o + sdp.Ls]))
        o += sdp.Ls
    Z2 = Zs[-1] if sdp.h2 else None
    H = sdp._hessian(Z0, Zf, Z2)
    cols = []
    for j in range(sdp.nx):
        Gx = sdp._G(np.eye(sdp.nx)[j])
        B0, Bf, B2 = sdp._split(Gx)
        S = sdp._GT(Z0 @ B0 @ Z0, [Z @ B @ Z for Z, B in zip(Zf, Bf)], None if B2 is None else Z2 @ B2 @ Z2)
        cols.append(S)
    np.testing.assert_allclose(H, np.column_stack(cols), rtol=1e-9, atol=1e-9 * np.abs(H).max())


def test_region_blocks_of_the_structured_solver_are_the_numpy_blocks():
    """h - G(W) of each region family equals minus (block + m I) of lmi_regions.region_blocks."""
    region = PoleRegion.validated(2.5, 6.0, 4.0, None, "test")
    _, d = _small(region)
    sdp = _StructuredSDP(d, list(range(d.L)), 1e-3)
    rng = np.random.default_rng(1)
    X = rng.standard_normal((d.n, d.n))
    W = X @ X.T + np.eye(d.n)
    x = W[np.triu_indices(d.n)]
    s = sdp.h - sdp._G(x)
    _, Sf, _ = sdp._split(s)
    Y = lmi.structured_Y(d.g, d.Rt)
    for got, want in zip(Sf[1:], region_blocks(region, W, Y, d.A, d.g)):
        np.testing.assert_allclose(got, -(want + 1e-3 * np.eye(want.shape[1])), atol=1e-10)


def test_structured_and_cvxpy_routes_agree_and_the_poles_are_in_the_region():
    ex = lmi.example_vertex_set(n=6, m=2, L=6, seed=5)
    region = PoleRegion.validated(0.5, 20.0, 19.0, 0.025, "test")
    kw = dict(margin=1e-3, progress=False, pole_region=region)
    args = (ex["A"], ex["D"], ex["Am"], ex["g"], ex["Qt"], ex["R"], 0.0, 0.0, 8.0)
    for solver in ("CVXOPT_KKT", "CLARABEL"):
        res = lmi.synthesize_hinf(*args, solver=solver, **kw)
        assert res.certificate.region_max_eig is not None and res.certificate.region_max_eig.max() < 0
        for A, K in zip(ex["A"], res.K):
            ev = np.linalg.eigvals(A + ex["g"] @ K)
            assert ev.real.max() < -0.5 and np.abs(ev + 20.0).max() < 19.0
    # too fast a decay: infeasible, and the error names the pole region
    bad = PoleRegion.validated(15.0, 20.0, 5.0, None, "test")
    with pytest.raises(lmi.InfeasibleDesign):
        lmi.synthesize_hinf(*args, solver="CVXOPT_KKT", margin=1e-3, progress=False, pole_region=bad, escalate=False)


def test_a_region_violated_at_an_unimposed_vertex_is_caught_by_the_certificate():
    """Solve with the region on a vertex subset only, then certify all L: the numpy certificate
    includes the region blocks, so the cutting-plane loop adds the violating vertices."""
    ex = lmi.example_vertex_set(n=6, m=2, L=8, seed=7)
    region = PoleRegion.validated(0.8, 20.0, 19.0, None, "test")
    res = lmi.synthesize_hinf(ex["A"], ex["D"], ex["Am"], ex["g"], ex["Qt"], ex["R"], 0.0, 0.0, 8.0,
                              margin=1e-3, progress=False, pole_region=region, cutting_planes=True, n_init=1,
                              add_per_round=1)
    assert res.certificate.violation.max() < 0
    lmi.check_certificate(res, ex["A"], ex["D"], ex["Am"], ex["g"], ex["Qt"], ex["R"], 0.0, 0.0)


# ----------------------------------------------------------------------------- the sampled loop
def test_zoh_matches_expm_and_euler_contraction_bound():
    """zoh() against a fine Riemann sum; for a loop inside the disk (c h <= 1) the Euler step
    contracts ||.||_P at least by 1 - h (c - r) (the argument of N49)."""
    rng = np.random.default_rng(2)
    A = rng.standard_normal((4, 4))
    g = rng.standard_normal((4, 2))
    h = 0.01
    Phi, Gam = zoh(A, g, h)
    from scipy.linalg import expm
    taus = (np.arange(4000) + 0.5) * h / 4000
    Gam_ref = sum(expm(A * t) for t in taus) @ g * (h / 4000)
    np.testing.assert_allclose(Phi, expm(A * h), rtol=1e-12)
    np.testing.assert_allclose(Gam, Gam_ref, rtol=1e-6, atol=1e-10)
    c, r = 0.5 / h, 0.5 / h - 1.0
    A_cl = -c * np.eye(4) + 0.9 * r * np.linalg.qr(rng.standard_normal((4, 4)))[0]   # ||A_cl + c I||_2 < r
    euler = np.linalg.norm(np.eye(4) + h * A_cl, 2)
    assert euler <= 1 - h * (c - 0.9 * r) + 1e-12
    chk = sampled_loop_check([A_cl], [np.zeros((2, 4))], g, np.eye(4), h)   # the exact ZOH loop e^{A_cl h}
    assert chk["max_P_norm"] < 1 and chk["max_spectral_radius"] < math.exp(-(c - 0.9 * r) * h) + 1e-12


@pytest.fixture(scope="module")
def committed():
    from hybrid_team_control.design.design_config import load_design
    from hybrid_team_control.design.pipeline import build_agent
    cfg = load_design(ROOT / "design" / "paper.yaml")
    return {kind: build_agent(kind, cfg) for kind in ("leader", "follower")}


@pytest.mark.parametrize("name", ["leader_hinf", "leader_h2", "follower_hinf", "follower_h2"])
def test_committed_design_on_the_discretised_loop_at_1000_random_region_points(committed, name):
    """The stored PDC gains with the nominal Jacobian A(e) (not the TP model) at 1000 random points of
    the whole region, discretised by the 100 Hz zero-order hold: every frozen sampled loop has its
    eigenvalues inside the unit circle, and at >= 99 % of the points inside exp(-alpha h), the image
    of the decay rate (N49; the exceptions are region points the TP model does not represent, N50)."""
    from hybrid_team_control.artifact import load_artifact
    from hybrid_team_control.control.tp_weights import TPModel
    from hybrid_team_control.design.sampled_loop import sampled_region_check
    a = load_artifact(GAINS / f"{name}.npz")
    reg = PoleRegion.from_array(a["pole_region"])
    agent = committed[name.split("_")[0]]
    tp = TPModel.from_artifact(a)
    chk = sampled_region_check(agent, tp, a["K"], a["W"], a["lmi_states"], reg.sample_time,
                               np.random.default_rng(11), n_points=1000)
    z = math.exp(-reg.min_decay * reg.sample_time)
    assert chk["n"] == 1000 and chk["max_spectral_radius"] < 1.0
    assert np.mean(chk["spectral_radius"] < z) >= 0.99
    stored = a["sampled_check"]            # what the design measured with its own draw
    assert stored[0] == 1000 and stored[2] < 1.0 and stored[4] >= 990


# ----------------------------------------------------------------------------- configuration and verify-gains
@pytest.mark.parametrize("m, message", [
    ({"min_decay": -1}, "min_decay"),
    ({"min_decay": 0.1, "disk_center": 10.0}, "go together"),
    ({"disk_center": 10.0, "disk_radius": 11.0}, "right half-plane"),
    ({"min_decay": 0.1, "sample_time": 0.0}, "sample_time"),
    ({"min_decay": 0.1, "disk_center": 80.0, "disk_radius": 60.0, "sample_time": 0.01}, "exceeds"),
    ({"min_decay": 60.0, "sample_time": 0.01}, "1 / \\(2 sample_time\\)"),
    ({"decay": 0.1}, "unknown key 'decay'"),
    ("fast", "expected a mapping"),
])
def test_bad_pole_regions_are_refused(m, message):
    with pytest.raises(ValueError, match=message):
        PoleRegion.parse(m, "agents.leader.pole_region")


def test_default_disk_from_the_sample_time_implies_the_decay():
    r = PoleRegion.parse({"min_decay": 0.03, "sample_time": 0.01}, "x")
    assert (r.disk_center, r.disk_radius) == (50.0, pytest.approx(49.97)) and not r.decay_block
    assert PoleRegion.from_array(r.to_array()) == r


def _corrupt(tmp_path, key, fn):
    src = GAINS / "leader_hinf.npz"
    with np.load(src, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    a[key] = fn(a[key])
    out = tmp_path / "leader_hinf.npz"
    np.savez(out, **a)
    return out


def test_verify_gains_checks_the_region_and_fails_on_corrupted_artifacts(tmp_path):
    from hybrid_team_control.design.pipeline import verify_artifact
    rep = verify_artifact(GAINS / "leader_hinf.npz")
    assert rep["ok"] and max(rep["pole_region"]["max_eig"]) < 0 and rep["pole_region"]["sampled"]["n"] == 1128
    # a region the gains do not meet (decay 1/s): the blocks are positive, NOT VALID
    faster = _corrupt(tmp_path, "pole_region", lambda r: np.array([1.0, 50.0, 49.0, 0.01]))
    rep = verify_artifact(faster)
    assert not rep["ok"] and max(rep["pole_region"]["max_eig"]) > 0
    # gains scaled up 50x: the sampled loop no longer contracts
    big = _corrupt(tmp_path, "K", lambda K: 50.0 * K)
    assert not verify_artifact(big)["ok"]
    # a malformed region array: a clear error naming it
    bad = _corrupt(tmp_path, "pole_region", lambda r: r[:3])
    with pytest.raises(ValueError, match="pole_region"):
        verify_artifact(bad)
    shutil.rmtree(tmp_path)


def test_w_max_bounds_the_lyapunov_matrix_and_is_checked():
    """W <= w_max I (N51): imposed by both routes, certified, stored, and verify-gains refuses a W above it."""
    ex = lmi.example_vertex_set(n=6, m=2, L=4, seed=9)
    free = lmi.synthesize_h2(ex["A"], ex["g"], ex["Qt"], ex["R"], 0.0, 0.0, np.ones(6), margin=1e-3, progress=False)
    top = float(np.linalg.eigvalsh(free.W).max())
    bound = 0.5 * top
    for solver in ("CVXOPT_KKT", "CLARABEL"):
        res = lmi.synthesize_h2(ex["A"], ex["g"], ex["Qt"], ex["R"], 0.0, 0.0, np.ones(6), margin=1e-3,
                                progress=False, solver=solver, w_max=bound)
        assert res.certificate.max_eig_W < bound
        assert res.certificate.lambda_ >= free.certificate.lambda_ * (1 - 1e-6)   # a restriction costs H2
    with pytest.raises(ValueError, match="w_max"):
        lmi.synthesize_h2(ex["A"], ex["g"], ex["Qt"], ex["R"], 0.0, 0.0, np.ones(6), w_max=-1.0, progress=False)


def test_verify_gains_refuses_a_w_above_its_stored_bound(tmp_path):
    from hybrid_team_control.design.pipeline import verify_artifact
    src = GAINS / "follower_h2.npz"
    with np.load(src, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    rep = verify_artifact(src)
    assert rep["ok"] and rep["max_eig_W"] < float(a["w_max"]) == 1000.0
    a["w_max"] = np.array(0.5 * rep["max_eig_W"])
    np.savez(tmp_path / "follower_h2.npz", **a)
    assert not verify_artifact(tmp_path / "follower_h2.npz")["ok"]


@pytest.mark.parametrize("value, message", [(5.0, "expected a mapping"), ({"h3": 1.0}, "expected a mapping"),
                                            ({"h2": -1.0}, "h2: expected a number > 0"),
                                            ({"h2": float("inf")}, "h2: expected a number > 0")])
def test_bad_w_max_is_refused(tmp_path, value, message):
    import yaml

    from hybrid_team_control.design.design_config import load_design
    cfg = yaml.safe_load((ROOT / "design" / "paper.yaml").read_text())
    cfg["agents"]["follower"]["w_max"] = value
    p = tmp_path / "d.yaml"
    p.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match="agents.follower.w_max" + ("" if "mapping" in message else r"\.") + ".*" + message):
        load_design(p)


def test_block_diagonal_w_removes_the_reference_feedback_in_both_routes():
    """w_blocks (N52): W[i, j] = 0 across blocks, so K = -Rt^-1 g^T W^-1 has zero columns on the block
    that g does not reach (the reference-model states in the agents' designs)."""
    ex = lmi.example_vertex_set(n=6, m=2, L=4, seed=4)
    g = np.zeros((6, 2))
    g[4:, :] = np.eye(2)                   # inputs on the last two rows, as g~_o = [0; I]
    A = ex["A"].copy()
    A[:, :2, :] = 0.0
    A[:, :2, :2] = -3.0 * np.eye(2)        # an autonomous stable "reference" block
    labels = np.array([0, 0, 1, 1, 1, 1])
    for solver in ("CVXOPT_KKT", "CLARABEL"):
        res = lmi.synthesize_hinf(A, ex["D"], ex["Am"], g, ex["Qt"], ex["R"], 0.0, 0.0, 8.0, margin=1e-3,
                                  progress=False, solver=solver, w_blocks=labels)
        assert np.abs(res.W[:2, 2:]).max() < 1e-9 and np.abs(res.K[:, :, :2]).max() < 1e-7
        assert res.certificate.max_block_eig < 0
    with pytest.raises(ValueError, match="w_blocks"):
        lmi.synthesize_hinf(A, ex["D"], ex["Am"], g, ex["Qt"], ex["R"], 0.0, 0.0, 8.0, w_blocks=[0, 1], progress=False)


def test_committed_leader_design_has_no_reference_feedback():
    """decouple_reference (N52): the leader gains have zero columns on X_r (e[0:9]); the follower's do not."""
    from hybrid_team_control.artifact import load_artifact
    for kind in ("hinf", "h2"):
        lead = load_artifact(GAINS / f"leader_{kind}.npz")
        assert bool(lead["decouple_reference"]) and not np.any(lead["K"][:, :, :9])
        assert np.abs(lead["W"][:9, 9:]).max() == 0.0
        fol = load_artifact(GAINS / f"follower_{kind}.npz")
        assert not bool(fol["decouple_reference"])


def test_bad_decouple_reference_is_refused(tmp_path):
    import yaml

    from hybrid_team_control.design.design_config import load_design
    cfg = yaml.safe_load((ROOT / "design" / "paper.yaml").read_text())
    cfg["agents"]["leader"]["decouple_reference"] = "yes"
    p = tmp_path / "d.yaml"
    p.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match="agents.leader.decouple_reference: expected true or false"):
        load_design(p)
