"""Metrics, figures and report of issue 6 on synthetic signals with known answers, and on a
synthetic RunData of 2 teams x (1 leader + 2 followers) (no MCAP needed); one end-to-end test
through `recording.bag.load_run` + `hybrid-team report` when the loader exists."""
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from hybrid_team_sim.recording.run_data import AgentSeries, RunData
from hybrid_team_sim.report import figures, metrics
from hybrid_team_sim.report.metrics import (achieved_attenuation, compare_runs, compute_metrics,
                                            control_effort, energy, integral, lyapunov_value,
                                            quadratic_integral, step_peak_deviation, transient_time,
                                            trapezoid, window_stats)
from hybrid_team_sim.report.report import main as report_main
from hybrid_team_sim.report.report import write_report

PNG = b"\x89PNG\r\n\x1a\n"


def nonuniform_grid(t0, t1, n, seed=0):
    """Sorted random times including both ends (steps vary by a factor ~10)."""
    rng = np.random.default_rng(seed)
    steps = rng.uniform(0.1, 1.0, n - 1)
    t = np.concatenate([[0.0], np.cumsum(steps)])
    return t0 + (t1 - t0) * t / t[-1]


# ----------------------------------------------------------------------------- numerics
def test_trapezoid_exact_for_linear_on_nonuniform_grid_and_windows():
    t = nonuniform_grid(0.0, 3.0, 37)
    y = 2 * t + 1
    assert trapezoid(t, y) == pytest.approx(12.0, rel=1e-12)
    # a window cut between samples: ∫_{0.5}^{2.5} (2t+1) dt = 8
    assert integral(t, y, 0.5, 2.5) == pytest.approx(8.0, rel=1e-12)
    # windows beyond the record are clipped to it
    assert integral(t, y, -5.0, 50.0) == pytest.approx(12.0, rel=1e-12)
    assert trapezoid([1.0], [3.0]) == 0.0


def test_energy_and_quadratic_integral_known_values():
    t = nonuniform_grid(0.0, 1.0, 4001, seed=1)
    x = np.column_stack([t, 2 * t])                    # xᵀx = 5 t²  -> 5/3
    assert energy(t, x) == pytest.approx(5.0 / 3.0, rel=1e-5)
    M = np.array([[2.0, 0.5], [0.5, 1.0]])             # xᵀMx = (2 + 2 + 4) t² = 8 t² -> 8/3
    assert quadratic_integral(t, x, M) == pytest.approx(8.0 / 3.0, rel=1e-5)
    assert lyapunov_value([1.0, 2.0], np.diag([2.0, 4.0])) == pytest.approx(0.5 + 1.0)


def test_transient_time_exponential_decay_nonuniform():
    t = nonuniform_grid(0.0, 40.0, 8001, seed=2)
    e = 1.0 * np.exp(-t / 5.0)
    assert transient_time(t, e, 0.1) == pytest.approx(5.0 * math.log(10.0), abs=2e-3)
    # always inside the band -> the first time; never settles -> None
    assert transient_time(t, 0.01 * np.ones_like(t), 0.1) == pytest.approx(0.0)
    assert transient_time(t, np.ones_like(t), 0.1) is None
    # a bump inside an excluded window is not tested; without the exclusion it sets the time
    t2 = np.linspace(0.0, 100.0, 10001)
    e2 = np.exp(-t2 / 5.0) + np.where((t2 >= 60) & (t2 <= 65), 0.5, 0.0)
    assert transient_time(t2, e2, 0.1, exclude=[(60.0, 70.0)]) == pytest.approx(5 * math.log(10), abs=2e-3)
    assert transient_time(t2, e2, 0.1) == pytest.approx(65.0, abs=0.02)
    # vector errors use the norm: [0.6, 0.8] exp(-t/5) has norm exp(-t/5)
    vec = np.column_stack([0.6 * np.exp(-t / 5), 0.8 * np.exp(-t / 5)])
    assert transient_time(t, vec, 0.1) == pytest.approx(5.0 * math.log(10.0), abs=2e-3)


def test_window_stats_rms_and_peak_known_values():
    t = nonuniform_grid(0.0, 20.0, 20001, seed=3)
    e0, tau, T = 2.0, 4.0, 20.0
    e = e0 * np.exp(-t / tau)
    s = window_stats(t, e)
    expect = math.sqrt(e0 ** 2 * tau / 2 * (1 - math.exp(-2 * T / tau)) / T)
    assert s["rms"] == pytest.approx(expect, rel=1e-5)
    assert s["peak"] == pytest.approx(e0)
    assert s["duration_s"] == pytest.approx(T)
    # a sinusoid over whole periods: RMS = A / sqrt(2); excluding a window leaves whole periods
    ts = nonuniform_grid(0.0, 10.0, 40001, seed=4)
    y = 3.0 * np.sin(2 * math.pi * ts)
    assert window_stats(ts, y, 2.0, 10.0)["rms"] == pytest.approx(3.0 / math.sqrt(2), rel=1e-4)
    big = y + np.where((ts > 4.1) & (ts < 5.9), 100.0, 0.0)   # inside the excluded window
    w = window_stats(ts, big, 0.0, 10.0, exclude=[(4.0, 6.0)])
    assert w["rms"] == pytest.approx(3.0 / math.sqrt(2), rel=1e-3)
    assert w["peak"] == pytest.approx(3.0, rel=1e-3)
    assert w["duration_s"] == pytest.approx(8.0)
    assert window_stats(ts, y, 20.0, 30.0)["rms"] is None       # window outside the run


def test_control_effort_constant_torque():
    t = nonuniform_grid(0.0, 10.0, 101, seed=5)
    U = np.tile([1.0, -2.0], (t.size, 1))
    eff = control_effort(t, U)
    assert eff["energy"] == pytest.approx(50.0)
    assert eff["rms"] == pytest.approx(math.sqrt(5.0))
    assert eff["rms_per_channel"] == pytest.approx([1.0, 2.0])
    assert eff["peak_abs"] == pytest.approx(2.0)


def test_step_peak_deviation_known_bump():
    t = nonuniform_grid(0.0, 100.0, 20001, seed=6)
    base = 0.05
    bump = 0.2 * np.exp(-((t - 62.0) / 0.5) ** 2)
    e = base + bump
    r = step_peak_deviation(t, e, (60.0, 70.0), 0.5)
    assert r["baseline"] == pytest.approx(base, abs=1e-6)
    assert r["peak_deviation"] == pytest.approx(0.2, abs=1e-4)
    assert r["time_of_peak_s"] == pytest.approx(62.0, abs=0.02)
    assert not r["clipped"]
    short = step_peak_deviation(t[t < 50], e[t < 50], (60.0, 70.0))
    assert short["peak_deviation"] is None and "outside" in short["reason"]
    clipped = step_peak_deviation(t[t < 65], e[t < 65], (60.0, 70.0))
    assert clipped["clipped"] and clipped["window_s"][1] < 65.0


def test_achieved_attenuation_known_quadratic_integral():
    T = 4.0
    t = nonuniform_grid(0.0, T, 40001, seed=7)
    a = np.array([0.3, -0.4])
    e = np.exp(-t)[:, None] * a                       # ∫eᵀQe = aᵀQa (1 - e^{-2T}) / 2
    Q = np.diag([2.0, 3.0])
    u = (0.5 * np.exp(-t))[:, None]                   # ∫uᵀRu = 0.25 R (1 - e^{-2T}) / 2
    R = np.array([[4.0]])
    W = np.diag([0.5, 0.25])                          # V(e0) = aᵀ W⁻¹ a
    v = np.tile([0.1, 0.2, 0.2], (t.size, 1))         # ∫vᵀv = 0.09 T
    xm = np.tile([1.0, 0.0], (t.size, 1))             # ∫xᵀx = T
    k = (1 - math.exp(-2 * T)) / 2
    num = (a @ Q @ a) * k + 0.25 * 4.0 * k - (a[0] ** 2 / 0.5 + a[1] ** 2 / 0.25)
    den = 0.09 * T + T
    res = achieved_attenuation(t, e, Q, t, u, R, W, {"disturbance": (t, v), "coupling": (t, xm)}, rho=6.5)
    assert res["V_e0"] == pytest.approx(a[0] ** 2 / 0.5 + a[1] ** 2 / 0.25)
    assert res["numerator"] == pytest.approx(num, rel=1e-6)
    assert res["denominator"] == pytest.approx(den, rel=1e-9)
    assert res["ratio"] == pytest.approx(num / den, rel=1e-6)
    assert res["ratio_without_initial_term"] == pytest.approx((num + res["V_e0"]) / den, rel=1e-6)
    assert res["rho_squared"] == pytest.approx(6.5 ** 2)
    assert res["below_rho_squared"] is True
    # an energy may be given already integrated; H2 (rho inf) has no comparison
    res2 = achieved_attenuation(t, e, Q, t, u, R, W, {"x": den}, rho=float("inf"))
    assert res2["ratio"] == pytest.approx(num / den, rel=1e-6)
    assert res2["rho_squared"] is None and res2["below_rho_squared"] is None


def test_config_is_validated():
    with pytest.raises(ValueError, match="unknown key 'bandwidth'"):
        metrics.resolve_config({"bandwidth": 1})
    with pytest.raises(ValueError, match="step_window"):
        metrics.resolve_config({"step_window": [70, 60]})


# ----------------------------------------------------------------------------- synthetic run
TAU = 5.0          # error decay time constant of the synthetic agents
E0 = 0.5           # initial position error [m]


def _rot_err(phi, d):
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def synthetic_run(T=80.0, dt=0.05, teams=2, followers=2, step_gain=0.05, seed=0, path="synthetic.mcap",
                  with_reference=True):
    """A recorded-run stand-in: every agent's planar error is E0 exp(-t/TAU) (along a fixed direction)
    plus a bump of height `step_gain` peaking at 62 s; headings and velocities decay likewise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, T + 1e-9, dt)
    n = t.size
    step = np.arange(n, dtype=np.int64)
    decay = np.exp(-t / TAU)
    bump = step_gain * np.exp(-((t - 62.0) / 0.8) ** 2)
    perr = (E0 * decay + bump)
    dirv = np.array([0.6, 0.8])
    # team-1 leader's ideal trajectory r01 (leader layout), straight line at 0.2 m/s heading 0
    r01 = np.zeros((n, 9))
    r01[:, 0] = 0.2 * t
    r01[:, 4] = 0.2
    agents, offsets = {}, {}
    for i in range(1, teams + 1):
        aid = f"team{i}/leader"
        off = np.zeros((n, 9))
        off[:, 1] = 4.0 * (i - 1)
        Xr = r01 + off
        X = np.zeros((n, 6))
        X[:, :2] = Xr[:, :2] + perr[:, None] * dirv
        X[:, 2:4] = Xr[:, 2:4] + 0.1 * decay[:, None]
        X[:, 4] = Xr[:, 4] + 0.05 * decay + 0.5 * bump
        X[:, 5] = Xr[:, 5]
        til = np.zeros((n, 6))
        til[:, :2] = _rot_err(Xr[:, 2], X[:, :2] - Xr[:, :2])
        til[:, 2:4] = X[:, 2:4] - Xr[:, 2:4]
        til[:, 4:6] = X[:, 4:6] - Xr[:, 4:6]
        u = -0.5 * til[:, [0, 4]]
        agents[aid] = AgentSeries(
            agent_id=aid, team=i, index=0, role="leader", state_t=t, state_step=step, state=X,
            command_t=t, command_step=step, torque=0.2 * np.column_stack([np.sin(t), np.cos(t)]) + u,
            diag_t=t, diag_step=step, tracking_error=til, position_error=np.linalg.norm(X[:, :2] - Xr[:, :2], axis=1),
            reference_state=Xr, error_state=np.hstack([Xr, til]), feedback=u,
            compute_time_us=np.full(n, 20.0), dropped_inputs=np.zeros(n, np.int64),
            stale_reference_steps=np.zeros(n, np.int64), injected_t=t, injected_step=step,
            disturbance=rng.normal(0, math.sqrt(0.1), (n, 6)), coupling=0.01 * X * X.sum(axis=1, keepdims=True) / 6)
        offsets[aid] = off
        for j in range(1, followers + 1):
            fid = f"team{i}/follower{j}"
            foff = np.zeros((n, 9))
            foff[:, 0] = -1.0 - 0.5 * j
            foff[:, 1] = 4.0 * (i - 1) + (j - 1.5)
            Xr = np.zeros((n, 9))
            Xr[:, 0:2] = r01[:, 0:2] + foff[:, 0:2]
            Xr[:, 3] = 0.2
            X = np.zeros((n, 27))
            X[:, :12] = 0.05 * decay[:, None] * np.linspace(-1, 1, 12)
            X[:, 12:14] = Xr[:, :2] + perr[:, None] * dirv
            X[:, 14] = Xr[:, 2] + 0.1 * decay
            X[:, 15:27] = 0.01 * np.sin(t)[:, None]
            til = np.zeros((n, 27))
            til[:, :12] = X[:, :12]
            til[:, 12:14] = _rot_err(Xr[:, 2], X[:, 12:14] - Xr[:, :2])
            til[:, 14] = X[:, 14] - Xr[:, 2]
            til[:, 15:27] = X[:, 15:27]
            u = -0.1 * til[:, 15:27]
            agents[fid] = AgentSeries(
                agent_id=fid, team=i, index=j, role="follower", state_t=t, state_step=step, state=X,
                command_t=t, command_step=step, torque=u + 0.5, diag_t=t, diag_step=step,
                tracking_error=til, position_error=np.linalg.norm(X[:, 12:14] - Xr[:, :2], axis=1),
                reference_state=Xr, error_state=np.hstack([Xr, til]), feedback=u,
                injected_t=t, injected_step=step, disturbance=rng.normal(0, math.sqrt(0.1), (n, 27)),
                coupling=1e-3 * X)
            offsets[fid] = foff
    return RunData(path=path, agents=agents, reference_t=t if with_reference else np.zeros(0),
                   r01=r01 if with_reference else np.zeros((0, 9)), offsets=offsets if with_reference else {},
                   clock=t, metadata={"hybrid_team": {"scenario_yaml":
                                      "obstacles:\n  - {center: [5.0, 2.0], radius: 0.5}\n"}},
                   message_counts={"/clock": n})


def synthetic_gains(kind="hinf"):
    rho = 6.5 if kind == "hinf" else float("inf")
    lead = {"W": np.eye(15), "Qt": np.diag(np.r_[np.zeros(9), [5e-3, 5e-3, 1e-3, 1e-3], [1e-3, 1e-3]]),
            "R": 1e-3 * np.eye(2), "rho": np.array(rho), "design_kind": np.array(kind)}
    foll = {"W": 2.0 * np.eye(36), "Qt": np.diag(np.r_[np.zeros(17), 1e-5 * np.ones(4), 1e-6 * np.ones(3),
                                                         np.zeros(12)]),
            "R": 1e-4 * np.eye(12), "rho": np.array(rho), "design_kind": np.array(kind)}
    return {"leader": lead, "follower": foll}


@pytest.fixture(scope="module")
def runs():
    return {"hinf": synthetic_run(step_gain=0.05, seed=1, path="hinf.mcap"),
            "h2": synthetic_run(step_gain=0.15, seed=2, path="h2.mcap")}


@pytest.fixture(scope="module")
def run_metrics(runs):
    return {k: compute_metrics(r, synthetic_gains(k), {"coupling_source": "states"}) for k, r in runs.items()}


def test_compute_metrics_known_answers_and_strict_json(runs, run_metrics):
    m = run_metrics["hinf"]
    json.dumps(m, allow_nan=False)                              # strict JSON
    assert set(m["agents"]) == set(runs["hinf"].agents)
    expect_transient = TAU * math.log(E0 / 0.1)
    for aid, a in m["agents"].items():
        assert a["available"]
        # the step bump (60-70 s) is excluded from the transient test
        assert a["transient"]["time_s"] == pytest.approx(expect_transient, abs=0.01)
        # the H∞ bump (0.05 m) stays inside the band, the H2 one (0.15 m) leaves it
        assert a["transient"]["time_including_step_s"] == pytest.approx(expect_transient, abs=0.01)
        assert run_metrics["h2"]["agents"][aid]["transient"]["time_including_step_s"] > 60.0
        pos = a["steady_state"]["position_m"]
        assert pos["peak"] == pytest.approx(0.1, abs=1e-3)       # the band edge right after the transient
        assert a["step_window"]["position_m"]["peak_deviation"] == pytest.approx(0.05, abs=2e-3)
        assert a["effort"]["torque"]["energy"] > 0
        att = a["attenuation"]
        assert att["available"] and att["coupling_source"] == "states"
        assert math.isfinite(att["ratio"]) and att["below_rho_squared"] is True
    assert m["summary"]["all_settled"]
    assert m["summary"]["attenuation"]["all_below_rho_squared"] is True
    assert m["summary"]["by_role"]["follower"]["n_agents"] == 4


def test_attenuation_wiring_matches_hand_computation(runs, run_metrics):
    """compute_metrics' (53) for one leader equals the formula evaluated by hand with numpy."""
    run = runs["hinf"]
    a = run.agents["team2/leader"]
    g = synthetic_gains("hinf")["leader"]
    t = a.diag_t
    e, u = a.error_state, a.feedback
    num = (np.trapezoid(np.einsum("ni,ij,nj->n", e, g["Qt"], e), t)
           + np.trapezoid(np.einsum("ni,ij,nj->n", u, g["R"], u), t) - e[0] @ e[0])
    r = run.r01 + run.offsets["team2/leader"]
    other = run.agents["team1/leader"].state
    den = (np.trapezoid((r * r).sum(1), t) + np.trapezoid((a.disturbance ** 2).sum(1), t)
           + np.trapezoid((other ** 2).sum(1), t))
    att = run_metrics["hinf"]["agents"]["team2/leader"]["attenuation"]
    assert att["coupled_agents"] == ["team1/leader"]
    assert att["ratio"] == pytest.approx(num / den, rel=1e-9)
    # followers couple with the other followers of their team only
    fatt = run_metrics["hinf"]["agents"]["team1/follower1"]["attenuation"]
    assert fatt["coupled_agents"] == ["team1/follower2"]
    # without gains: reported unavailable, with the reason
    m = compute_metrics(run, None)
    assert m["agents"]["team1/leader"]["attenuation"]["available"] is False
    # injected coupling instead of the coupled states, and r estimated from X_r without /formation/reference
    m2 = compute_metrics(synthetic_run(T=20.0, with_reference=False), synthetic_gains(),
                         {"coupling_source": "injected"})
    a2 = m2["agents"]["team1/leader"]["attenuation"]
    assert a2["coupling_source"] == "injected" and "estimated" in a2["sources"]["reference_input"]


def test_compare_runs_side_by_side(run_metrics):
    c = compare_runs(run_metrics["hinf"], run_metrics["h2"])
    json.dumps(c, allow_nan=False)
    row = c["agents"]["team2/follower1"]["position_m"]
    assert row["hinf"] == pytest.approx(0.05, abs=2e-3)
    assert row["h2"] == pytest.approx(0.15, abs=3e-3)
    assert row["ratio_hinf_over_h2"] == pytest.approx(1 / 3, abs=0.02)
    assert c["summary"]["agents_hinf_smaller"] == 6
    assert c["step_window_s"] == [60.0, 70.0]


def test_short_run_is_robust():
    run = synthetic_run(T=3.0)
    m = compute_metrics(run, synthetic_gains())
    json.dumps(m, allow_nan=False)
    a = m["agents"]["team1/leader"]
    assert a["transient"]["time_s"] is None                     # 3 s: still outside the band
    assert a["step_window"]["position_m"]["peak_deviation"] is None


# ----------------------------------------------------------------------------- figures and report
def _is_png(p):
    p = Path(p)
    return p.exists() and p.stat().st_size > 1000 and p.read_bytes()[:8] == PNG


@pytest.fixture(scope="module")
def report(runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    res = write_report(runs, out, {k: synthetic_gains(k) for k in runs},
                       {"snapshots": [0, 40, 170], "json_next_to_bag": False,
                        "obstacles": [((5.0, 2.0), 0.5)]}, progress=None)
    return out, res


def test_figures_are_nonempty_pngs(report):
    out, res = report
    assert not res["skipped"], res["skipped"]
    names = set(res["figures"])
    for stem in ("fig05_trajectories", "fig06_leader_tracking", "fig07_leader_velocity",
                 "fig08_follower_tracking", "fig09_joint_error", "fig10_torques", "formation_error"):
        assert f"{stem}_hinf" in names and f"{stem}_h2" in names
    for name in ("fig11_leader_comparison", "fig12_leader_velocity_comparison",
                 "fig13_follower_comparison", "step_error_comparison"):
        assert name in names
    for f in res["figures"].values():
        assert _is_png(f["path"]), f


def test_report_md_references_every_png(report):
    out, res = report
    md = Path(res["report_md"]).read_text()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 18                     # 7 per run + 4 comparisons
    linked = set(re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md))
    assert linked == set(pngs)
    assert "H∞ vs H2 in the step window" in md
    assert "## Metrics: hinf" in md and "## Metrics: h2" in md
    doc = json.loads(Path(res["metrics_json"]).read_text())
    assert set(doc["runs"]) == {"hinf", "h2"} and doc["comparison"]["summary"]["n_agents"] == 6


def test_figures_skip_with_reason_on_a_short_single_run(tmp_path):
    run = synthetic_run(T=2.0, teams=1, followers=0)
    res = figures.make_figures({"hinf": run}, tmp_path)
    assert _is_png(res["figures"]["fig05_trajectories_hinf"]["path"])
    assert "fig08_follower_tracking_hinf" in res["skipped"]
    assert "no follower" in res["skipped"]["fig08_follower_tracking_hinf"]
    assert "comparison" in res["skipped"]
    with pytest.raises(figures.FigureSkipped, match="outside"):
        figures.plot_step_overlay({"hinf": run, "h2": run}, tmp_path / "x.png", (60.0, 70.0))


# ----------------------------------------------------------------------------- end to end
def _stamp(t):
    sec = int(math.floor(t))
    return {"sec": sec, "nanosec": int(round((t - sec) * 1e9)) % 1_000_000_000}


def write_mcap(run, path):
    """Record a RunData as the run's topics (what the recorder writes) with the project's writer."""
    from hybrid_team_sim.recording.mcap_writer import BagWriter
    P = "hybrid_team_msgs/msg/"
    with BagWriter(path) as w:
        w.add_scenario(run.metadata["hybrid_team"]["scenario_yaml"])
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        w.add_topic("/formation/reference", P + "FormationReference")
        for k, t in enumerate(run.reference_t):
            w.write("/clock", {"clock": _stamp(t)}, int(t * 1e9))
            w.write("/formation/reference", {
                "header": {"stamp": _stamp(t), "frame_id": "world"}, "r01": run.r01[k],
                "offsets": [{"agent_id": aid, "offset": off[k]} for aid, off in run.offsets.items()]},
                int(t * 1e9))
        for aid, a in run.agents.items():
            for kind, typ in (("state", "AgentState"), ("command", "AgentCommand"),
                              ("diagnostics", "ControllerDiagnostics"), ("injected", "InjectedTerms")):
                w.add_topic(f"/{aid}/{kind}", P + typ)
            for k, t in enumerate(a.state_t):
                ns, hdr, st = int(t * 1e9), {"stamp": _stamp(t), "frame_id": "world"}, int(a.state_step[k])
                w.write(f"/{aid}/state", {"header": hdr, "agent_id": aid, "team": a.team, "index": a.index,
                                          "role": 0 if a.role == "leader" else 1, "step": st,
                                          "status": int(a.state_status[k]) if a.state_status.size else 0,
                                          "state": a.state[k]}, ns)
                w.write(f"/{aid}/command", {"header": hdr, "agent_id": aid, "step": st,
                                            "torque": a.torque[k]}, ns)
                w.write(f"/{aid}/diagnostics", {
                    "header": hdr, "agent_id": aid, "step": st, "tracking_error": a.tracking_error[k],
                    "position_error": float(a.position_error[k]), "reference_state": a.reference_state[k],
                    "error_state": a.error_state[k], "feedback": a.feedback[k], "compute_time_us": 20.0,
                    "dropped_inputs": 0, "stale_reference_steps": 0}, ns)
                w.write(f"/{aid}/injected", {"header": hdr, "agent_id": aid, "step": st,
                                             "disturbance": a.disturbance[k], "coupling": a.coupling[k]}, ns)


def test_report_command_from_a_recorded_mcap(tmp_path, capsys):
    """`hybrid-team report BAG.mcap BAG2.mcap --out DIR` through the MCAP writer and loader."""
    pytest.importorskip("hybrid_team_sim.recording.bag", reason="recording/bag.py (load_run) not written yet")
    pytest.importorskip("hybrid_team_sim.recording.mcap_writer", reason="recording/mcap_writer.py not written yet")
    gains = tmp_path / "gains"
    gains.mkdir()
    bags = []
    for label, gain in (("hinf", 0.05), ("h2", 0.15)):
        bag = tmp_path / f"{label}.mcap"
        write_mcap(synthetic_run(T=66.0, dt=0.5, teams=1, followers=1, step_gain=gain), bag)
        bags.append(str(bag))
        for kind, arrays in synthetic_gains(label).items():
            np.savez(gains / f"{kind}_{label}.npz", format_version=np.array(1), K=np.zeros((1, 1, 1)),
                     Y=np.zeros((1, 1, 1)), vertices_A=np.zeros((1, 1, 1)), model_hash=np.array("x"),
                     agent_type=np.array(kind), **arrays)
    rc = report_main(bags + ["--out", str(tmp_path / "rep"), "--gains-dir", str(gains),
                             "--snapshots", "0", "30", "--figures", "fig05", "step"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "[report] loading" in out and "[report] done" in out
    assert _is_png(tmp_path / "rep" / "step_error_comparison.png")
    assert sorted(p.name for p in (tmp_path / "rep").glob("*.png")) == [
        "fig05_trajectories_h2.png", "fig05_trajectories_hinf.png", "step_error_comparison.png"]
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    att = doc["runs"]["hinf"]["agents"]["team1/follower1"]["attenuation"]
    assert att["available"] and att["below_rho_squared"] is True
    assert "recorded /formation/reference" in att["sources"]["reference_input"]
    assert doc["comparison"]["agents"]["team1/leader"]["position_m"]["ratio_hinf_over_h2"] < 1
    assert (tmp_path / "hinf.metrics.json").exists() and (tmp_path / "h2.metrics.json").exists()
    md = (tmp_path / "rep" / "report.md").read_text()
    for p in (tmp_path / "rep").glob("*.png"):
        assert f"]({p.name})" in md


def test_report_command_refuses_bad_input(tmp_path, capsys):
    pytest.importorskip("hybrid_team_sim.recording.bag", reason="recording/bag.py (load_run) not written yet")
    assert report_main([str(tmp_path / "missing.mcap"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert report_main([str(bad), "--out", str(tmp_path)]) == 2
    assert "error" in capsys.readouterr().err


def test_agents_the_simulator_froze_are_marked_and_left_out_of_the_summary(tmp_path):
    """AgentState.status = STATUS_FROZEN from the step the simulator stopped an agent (N25 (g)):
    the loader reads it, the metrics give diverged_at_s, the summary leaves the agent out and the
    report table says so."""
    from hybrid_team_sim.recording.bag import load_run
    from hybrid_team_sim.report.report import metrics_table
    run = synthetic_run(T=20.0, dt=0.5, teams=1, followers=2)
    bad = "team1/follower2"
    for aid, a in run.agents.items():
        a.state_status = ((a.state_t >= 12.0) if aid == bad else np.zeros(a.state_t.size)).astype(np.int64)
        if aid == bad:
            a.position_error = np.where(a.state_t >= 12.0, 50.0, a.position_error)   # the fallen robot
    bag = tmp_path / "frozen.mcap"
    write_mcap(run, bag)
    for decoder in ("fast", "rosbags"):
        back = load_run(bag, decoder=decoder) if decoder == "rosbags" else load_run(bag)
        np.testing.assert_array_equal(back.agents[bad].state_status, run.agents[bad].state_status)
        assert not back.agents["team1/follower1"].state_status.any()
    m = compute_metrics(load_run(bag), synthetic_gains(), {"coupling_source": "states"})
    assert m["agents"][bad]["diverged_at_s"] == 12.0
    assert m["agents"]["team1/follower1"]["diverged_at_s"] is None
    s = m["summary"]
    assert s["n_diverged"] == 1 and s["diverged"] == {bad: 12.0} and s["n_agents"] == 3
    assert s["steady_position_rms_max_m"] < 50.0 and s["all_settled"]   # the frozen agent is not in it (50.0, False with it)
    text = "\n".join(metrics_table(m))
    assert "diverged at 12.00 s" in text and "team1/follower2 at 12.00 s" in text
    # H-infinity vs H2: an agent frozen in one run is listed, not compared
    from hybrid_team_sim.report.metrics import compare_runs
    from hybrid_team_sim.report.report import comparison_table
    ok = compute_metrics(synthetic_run(T=20.0, dt=0.5, teams=1, followers=2), synthetic_gains(),
                         {"coupling_source": "states", "step_window": [10.0, 14.0]})
    m2 = compute_metrics(load_run(bag), synthetic_gains(), {"coupling_source": "states", "step_window": [10.0, 14.0]})
    c = compare_runs(ok, m2)
    assert c["summary"]["diverged"] == [bad] and c["summary"]["n_compared"] == 2
    assert c["agents"][bad]["diverged_at_s"] == {"hinf": None, "h2": 12.0}
    assert "H2 diverged at 12.00 s" in "\n".join(comparison_table(c))


def test_reference_estimate_without_the_formation_reference_uses_the_designs_rate():
    """Without /formation/reference, r = X_r + dX_r/dt / rate (Remark 1) with the rate the gain
    artifact was designed for; without an artifact the config's rate, and the note says so."""
    from types import SimpleNamespace
    from hybrid_team_sim.report.attenuation import reference_input
    from hybrid_team_sim.report.metrics import resolve_config
    t = np.linspace(0.0, 1.0, 101)
    Xr = np.outer(t, np.arange(1.0, 10.0))              # dX_r/dt = [1..9]
    run = SimpleNamespace(reference_t=np.zeros(0), r01=np.zeros((0, 9)), offsets={})
    agent = SimpleNamespace(agent_id="team1/leader", role="leader", diag_t=t, reference_state=Xr)
    _, r, how = reference_input(run, agent, resolve_config(), reference_rate=4.0)
    assert np.allclose(r, Xr + np.arange(1.0, 10.0) / 4.0) and "the design's reference rate" in how
    _, r, how = reference_input(run, agent, resolve_config({"reference_rate": 2.0}))
    assert np.allclose(r, Xr + np.arange(1.0, 10.0) / 2.0) and "assumed" in how
