"""LMI synthesis, Section V.B: Theorem 3 (76)-(77), Remark 5 (78)-(80), PDC law (69).

Small physically shaped vertex sets (n = 8: 4 reference-model states with A_r = -10 I, 2 position
errors, 2 velocity errors, g = [0; I], vertex-dependent couplings; feasible at rho = 6.5, the
smallest feasible rho is ~4.8).  Every certificate here is recomputed with numpy, never read from
the solver.
"""
import numpy as np
import pytest

from hybrid_team_control.design import lmi
from hybrid_team_control.design.lmi import InfeasibleDesign

RHO = 6.5
MARGIN = 1e-3
RNG = np.random.default_rng(20261214)


@pytest.fixture(scope="module")
def sysd():
    return lmi.example_vertex_set(n=8, m=2, L=6, seed=0)


@pytest.fixture(scope="module")
def e0():
    return np.r_[np.zeros(4), 0.5, 0.5, 0.1, 0.1]


def hinf(d, rho=RHO, **kw):
    kw.setdefault("progress", False)
    kw.setdefault("margin", MARGIN)
    return lmi.synthesize_hinf(d["A"], d["D"], d["Am"], d["g"], d["Qt"], d["R"], d["dF"],
                               d["deps"], rho, **kw)


def h2(d, e0, **kw):
    kw.setdefault("progress", False)
    kw.setdefault("margin", MARGIN)
    return lmi.synthesize_h2(d["A"], d["g"], d["Qt"], d["R"], d["dF"], d["deps"], e0, **kw)


def Rt_of(d):
    return d["R"] + d["deps"] ** 2 * np.eye(d["g"].shape[1])


def schur77(d, W, Y, k, rho=RHO):
    """Left-hand side of (77) at vertex k (numpy)."""
    A, D, Am, g = d["A"][k], d["D"][k], d["Am"][k], d["g"]
    n = A.shape[0]
    Rt = Rt_of(d)
    S = (Am @ Am.T + D @ D.T) / rho ** 2
    return (A @ W + W @ A.T + g @ Y + Y.T @ g.T + 2 * np.eye(n) + S + Y.T @ Rt @ Y
            + W @ (d["Qt"] + d["dF"].T @ d["dF"]) @ W)


def random_pd(n, scale=1.0):
    X = RNG.standard_normal((n, n))
    return scale * (X @ X.T / n + 0.1 * np.eye(n))


# ----------------------------------------------------------------------------- numpy blocks
def test_psd_factor_of_singular_weight(sysd):
    Qt = sysd["Qt"]
    C = lmi.psd_factor(Qt)
    assert C.shape == (np.linalg.matrix_rank(Qt), Qt.shape[0]) == (4, 8)   # zero rows dropped
    np.testing.assert_allclose(C.T @ C, Qt, atol=1e-15)
    with pytest.raises(ValueError, match="not PSD"):
        lmi.psd_factor(-np.eye(3))


def test_hinf_block_layout_and_schur_equivalence(sysd):
    d = sysd
    n, m = d["g"].shape
    W, Y = random_pd(n), RNG.standard_normal((m, n))
    Rt = Rt_of(d)
    F = lmi.hinf_lmi_blocks(W, Y, d["A"][2], d["D"][2], d["Am"][2], d["g"], d["Qt"], Rt,
                            d["dF"], RHO)
    q = np.linalg.matrix_rank(d["Qt"])
    assert F.shape == (n + m + q + n,) * 2
    np.testing.assert_allclose(F, F.T, atol=1e-12)
    np.testing.assert_allclose(F[n:n + m, n:n + m], -np.linalg.inv(Rt), rtol=1e-12)
    np.testing.assert_allclose(F[n:n + m, :n], Y)
    C = lmi.psd_factor(d["Qt"])
    np.testing.assert_allclose(F[n + m:n + m + q, :n], C @ W, atol=1e-14)
    np.testing.assert_allclose(F[n + m + q:, :n], d["dF"] @ W, atol=1e-14)
    # Schur complement: the lower-right block is -blkdiag(Rt^-1, I, I) < 0, so
    # F + blkdiag(0, ...) has F_11 - F_12 F_22^-1 F_21 = (77)
    F11, F12, F22 = F[:n, :n], F[:n, n:], F[n:, n:]
    np.testing.assert_allclose(F11 - F12 @ np.linalg.solve(F22, F12.T), schur77(d, W, Y, 2),
                               rtol=1e-9, atol=1e-9)
    # stacked evaluation = per-vertex evaluation; H2 block = H-inf block without 1/rho^2 terms
    Fs = lmi.hinf_lmi_blocks(W, Y, d["A"], d["D"], d["Am"], d["g"], d["Qt"], Rt, d["dF"], RHO)
    np.testing.assert_allclose(Fs[2], F)
    F2 = lmi.h2_lmi_blocks(W, Y, d["A"][2], d["g"], d["Qt"], Rt, d["dF"])
    S = (d["Am"][2] @ d["Am"][2].T + d["D"][2] @ d["D"][2].T) / RHO ** 2
    np.testing.assert_allclose(F - F2, np.pad(S, ((0, F.shape[0] - n), (0, F.shape[0] - n))),
                               atol=1e-12)


def test_structured_Y_minimises_the_schur_form(sysd):
    """Completing the square: (77)(Y) - (77)(Y*) = (Y - Y*)^T Rt (Y - Y*) >= 0 for every W, k."""
    d = sysd
    n, m = d["g"].shape
    Rt = Rt_of(d)
    Ys = lmi.structured_Y(d["g"], Rt)
    np.testing.assert_allclose(Ys, -np.linalg.solve(Rt, d["g"].T))
    for k in range(d["A"].shape[0]):
        W = random_pd(n, scale=RNG.uniform(0.1, 3))
        Y = Ys + RNG.standard_normal((m, n))
        diff = schur77(d, W, Y, k) - schur77(d, W, Ys, k)
        np.testing.assert_allclose(diff, (Y - Ys).T @ Rt @ (Y - Ys), rtol=1e-9, atol=1e-9)
        assert np.linalg.eigvalsh(diff).min() > -1e-9


# ----------------------------------------------------------------------------- H-inf synthesis
@pytest.fixture(scope="module")
def reduced(sysd):
    return hinf(sysd)


def test_reduced_design_is_certified_with_numpy(sysd, reduced):
    d, r = sysd, reduced
    L, n = d["A"].shape[:2]
    m = d["g"].shape[1]
    assert r.kind == "hinf" and r.formulation == "reduced" and r.solver == "CVXOPT_KKT"
    assert r.W.shape == (n, n) and r.Y.shape == r.K.shape == (L, m, n)
    # Y_k = -Rt^{-1} g^T at every vertex, K_k = Y_k W^{-1}
    Ys = -np.linalg.solve(Rt_of(d), d["g"].T)
    for k in range(L):
        np.testing.assert_allclose(r.Y[k], Ys, rtol=1e-12)
        np.testing.assert_allclose(r.K[k], Ys @ np.linalg.inv(r.W), rtol=1e-8, atol=1e-10)
    F = lmi.hinf_lmi_blocks(r.W, r.Y, d["A"], d["D"], d["Am"], d["g"], d["Qt"], Rt_of(d),
                            d["dF"], RHO)
    max_eig = np.linalg.eigvalsh(F)[:, -1]
    assert np.all(max_eig < -MARGIN / 2)
    np.testing.assert_allclose(r.certificate.max_eig, max_eig, rtol=1e-10, atol=1e-12)
    assert np.linalg.eigvalsh(r.W).min() > MARGIN / 2
    cert = lmi.check_certificate(r, d["A"], d["D"], d["Am"], d["g"], d["Qt"], d["R"], d["dF"],
                                 d["deps"], RHO, required_margin=MARGIN / 2)
    assert cert.max_block_eig < -MARGIN / 2


def test_check_certificate_rejects_bad_points(sysd, reduced):
    d = sysd
    args = (d["A"], d["D"], d["Am"], d["g"], d["Qt"], d["R"], d["dF"], d["deps"], RHO)
    import dataclasses
    # a certified design is not certified at a much smaller rho: the failing vertex is named
    with pytest.raises(InfeasibleDesign, match=r"vertex \d+: max eigenvalue of the \(76\) block"
                                               r" is \+") as ei:
        lmi.check_certificate(reduced, *args[:-1], rho=1.0, required_margin=1e-6)
    assert ei.value.vertex is not None and ei.value.block == "(76)"
    assert ei.value.max_eig > 0
    # required margin larger than the achieved one
    with pytest.raises(InfeasibleDesign, match="must be <"):
        lmi.check_certificate(reduced, *args, required_margin=10.0)
    # W not positive definite
    bad = dataclasses.replace(reduced, W=-reduced.W)
    with pytest.raises(InfeasibleDesign, match="W not positive definite: min eigenvalue"):
        lmi.check_certificate(bad, *args, required_margin=1e-6)


def test_full_formulation_agrees_and_its_gains_satisfy_the_certificate(sysd, reduced):
    d = sysd
    full = hinf(d, formulation="full", solver="CLARABEL")
    assert full.formulation == "full" and full.solver == "CLARABEL"
    assert np.all(full.certificate.max_eig < -MARGIN / 2)
    assert full.certificate.min_eig_W > MARGIN / 2
    # the full solution's Y_k are not the structured ones, but replacing them by Y* keeps the
    # certificate (Y* is optimal for every W): max eigenvalue of (77) can only decrease
    Ys = lmi.structured_Y(d["g"], Rt_of(d))
    assert not np.allclose(full.Y[0], Ys, rtol=1e-3)
    for k in range(d["A"].shape[0]):
        e_full = np.linalg.eigvalsh(schur77(d, full.W, full.Y[k], k)).max()
        e_star = np.linalg.eigvalsh(schur77(d, full.W, Ys, k)).max()
        assert e_star <= e_full + 1e-9 and e_star < 0
    F = lmi.hinf_lmi_blocks(full.W, np.broadcast_to(Ys, full.Y.shape), d["A"], d["D"], d["Am"],
                            d["g"], d["Qt"], Rt_of(d), d["dF"], RHO)
    assert np.linalg.eigvalsh(F)[:, -1].max() < -MARGIN / 2
    # SCS on the full problem: also feasible and certified (possibly after escalation)
    scs = hinf(d, formulation="full", solver="SCS")
    assert scs.certificate.max_block_eig < -MARGIN / 2


@pytest.mark.parametrize("rho", [3.0, 4.6])
def test_reduced_and_full_agree_on_infeasibility(sysd, rho):
    """Below the smallest feasible rho (~4.8) both formulations are infeasible."""
    with pytest.raises(InfeasibleDesign):
        hinf(sysd, rho=rho)
    with pytest.raises(InfeasibleDesign):
        hinf(sysd, rho=rho, formulation="full", solver="CLARABEL")


@pytest.mark.parametrize("solver", ["CVXOPT_KKT", "CLARABEL", "CVXOPT", "SCS"])
def test_solvers_agree_on_feasibility(sysd, solver):
    r = hinf(sysd, solver=solver)
    assert r.certificate.max_block_eig < -MARGIN / 2


@pytest.mark.parametrize("kind", ["hinf", "h2"])
@pytest.mark.parametrize("cutting_planes", [False, True])
def test_unstable_uncontrollable_mode_is_named(kind, cutting_planes, e0):
    d = lmi.example_vertex_set(n=8, m=2, L=6, seed=0, unstable_vertex=3)
    with pytest.raises(InfeasibleDesign, match=r"vertex 3\b") as ei:
        if kind == "hinf":
            hinf(d, cutting_planes=cutting_planes)
        else:
            h2(d, e0, cutting_planes=cutting_planes)
    assert ei.value.vertex == 3
    assert ei.value.block == ("(76)" if kind == "hinf" else "(78)")
    assert "on its own" in str(ei.value)


def test_closed_loop_is_hurwitz_at_vertices_and_convex_combinations(sysd, reduced):
    d = sysd
    full = hinf(d, formulation="full", solver="CLARABEL")
    g = d["g"]
    for r in (reduced, full):
        P = np.linalg.inv(r.W)
        Acl = d["A"] + g @ r.K                       # (L, n, n)
        for k in range(Acl.shape[0]):
            assert np.linalg.eigvals(Acl[k]).real.max() < 0
        for _ in range(50):
            h = RNG.dirichlet(0.3 * np.ones(Acl.shape[0]))
            # PDC (69) with constant g: sum_i h_i A_i + g sum_j h_j K_j = sum_k h_k (A_k + g K_k)
            Ah = np.einsum("k,kij->ij", h, d["A"]) + g @ np.einsum("k,kij->ij", h, r.K)
            np.testing.assert_allclose(Ah, np.einsum("k,kij->ij", h, Acl), atol=1e-9)
            assert np.linalg.eigvals(Ah).real.max() < 0
            # common quadratic Lyapunov function: P Ah + Ah^T P < 0
            assert np.linalg.eigvalsh(P @ Ah + Ah.T @ P).max() < 0


def test_cutting_planes_certify_all_vertices_with_fewer_imposed():
    d = lmi.example_vertex_set(n=8, m=2, L=40, seed=1)
    r = hinf(d, cutting_planes=True, n_init=2, add_per_round=2)
    assert len(r.certificate.max_eig) == 40
    assert np.all(r.certificate.max_eig < -MARGIN / 2)
    assert len(r.vertices_used) < 40
    # same data, all vertices imposed: feasible too
    assert hinf(d).certificate.max_block_eig < -MARGIN / 2
    # a vertex subset without cutting planes is certified on all vertices or rejected
    try:
        r2 = hinf(d, vertex_subset=[0])
        assert np.all(r2.certificate.max_eig < -MARGIN / 2)
    except InfeasibleDesign as e:
        assert e.vertex is not None and e.vertex != 0


# ----------------------------------------------------------------------------- H2
def test_h2_minimises_the_bound(sysd, reduced, e0):
    d = sysd
    r = h2(d, e0)
    assert r.kind == "h2" and r.rho is None
    V = float(e0 @ np.linalg.solve(r.W, e0))
    np.testing.assert_allclose(r.certificate.lambda_, V, rtol=1e-12)
    assert r.lambda_ >= V * (1 - 1e-5)                # the (80) Schur block holds
    assert r.lambda_ <= V * (1 + 1e-4)                # ... and is tight at the optimum
    F = lmi.h2_lmi_blocks(r.W, r.Y, d["A"], d["g"], d["Qt"], Rt_of(d), d["dF"])
    assert np.linalg.eigvalsh(F)[:, -1].max() < -MARGIN / 2
    # the H-inf design satisfies (78) too (fewer terms), so it is feasible for the H2 problem:
    V_hinf = float(e0 @ np.linalg.solve(reduced.W, e0))
    assert V < V_hinf
    # full formulation (W, Y_k) reaches the same optimum
    rf = h2(d, e0, formulation="full", solver="CLARABEL")
    np.testing.assert_allclose(rf.certificate.lambda_, V, rtol=1e-4)
    # and the cutting-plane solution is the same optimum
    rc = h2(d, e0, cutting_planes=True, n_init=1, add_per_round=1)
    np.testing.assert_allclose(rc.certificate.lambda_, V, rtol=1e-4)
    lmi.check_certificate(r, d["A"], None, None, d["g"], d["Qt"], d["R"], d["dF"], d["deps"])


@pytest.mark.slow              # in the full suite, not in --quick
def test_scs_margin_issue_is_detected_and_handled(sysd, e0):
    """SCS at eps 1e-4 returns 'optimal' H2 points that violate (78): re-solved, never accepted."""
    d = sysd
    loose = dict(eps_abs=1e-4, eps_rel=1e-4)
    with pytest.raises(InfeasibleDesign, match="not certified"):
        h2(d, e0, solver="SCS", solver_opts=loose, escalate=False)
    r = h2(d, e0, solver="SCS", solver_opts=loose)
    assert len(r.attempts) >= 2 and r.attempts[0]["status"] == "optimal"
    assert r.attempts[0]["cert_max_eig_working"] > -MARGIN / 2       # the rejected SCS point
    assert any("not certified" in n for n in r.notes)
    assert r.certificate.max_block_eig < -MARGIN / 2
    assert r.lambda_ >= r.certificate.lambda_ * (1 - 1e-5)


# ----------------------------------------------------------------------------- bisection
def test_min_feasible_rho_bisection(sysd):
    d = sysd
    tol = 1e-2
    s = lmi.min_feasible_rho(d["A"], d["D"], d["Am"], d["g"], d["Qt"], d["R"], d["dF"],
                             d["deps"], lo=1.0, hi=20.0, tol=tol, progress=False)
    assert 1.0 < s.rho_infeasible < s.rho <= 20.0
    assert s.rho - s.rho_infeasible <= tol * s.rho
    assert s.result.rho == s.rho and s.result.certificate.max_block_eig < -MARGIN / 2
    assert 4.0 < s.rho < RHO                          # feasible at the paper's rho = 6.5
    with pytest.raises(InfeasibleDesign):
        hinf(d, rho=s.rho_infeasible)
    hinf(d, rho=s.rho * (1 + tol))                    # monotone: feasible above
    # reporting the smallest feasible rho on failure
    with pytest.raises(InfeasibleDesign, match="smallest feasible rho") as ei:
        hinf(d, rho=3.0, find_min_rho=True, rho_hi=20.0)
    assert ei.value.min_feasible_rho == pytest.approx(s.rho, rel=2 * tol)
    # no rho helps against an unstable uncontrollable mode
    du = lmi.example_vertex_set(n=8, m=2, L=6, seed=0, unstable_vertex=1)
    with pytest.raises(InfeasibleDesign, match=r"infeasible at rho_hi=20.*vertex 1\b"):
        lmi.min_feasible_rho(du["A"], du["D"], du["Am"], du["g"], du["Qt"], du["R"], du["dF"],
                             du["deps"], lo=1.0, hi=20.0, progress=False)


# ----------------------------------------------------------------------------- misc
def test_progress_callback_and_validation(sysd):
    d = sysd
    msgs = []
    hinf(d, progress=msgs.append)
    assert any("CVXOPT_KKT: status optimal" in m and "solve" in m for m in msgs)
    assert all(m.startswith("[lmi ") and "s] " in m for m in msgs)
    msgs = []
    hinf(d, solver="SCS", progress=msgs.append)
    assert any("compile" in m and "solve" in m for m in msgs)
    with pytest.raises(ValueError, match="margin"):
        hinf(d, margin=2.0)
    with pytest.raises(ValueError, match="solver"):
        hinf(d, solver="MOSEK")
    with pytest.raises(ValueError, match="reduced formulation only"):
        hinf(d, solver="CVXOPT_KKT", formulation="full")
