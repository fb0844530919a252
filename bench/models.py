"""Model micro-benchmarks: microseconds per call of f_0, f_j, ID_t, ID_R, the leader's control step, biped forward dynamics and RK4 step.

    .venv/bin/python bench/models.py [--calls 10000]

Each figure is the median over blocks of 50 calls (>= 10 000 calls in all) of the public, input-
checking API, on states cycled from a set of random states in the operating region.  Side by side:
the bare Pinocchio kernels (RNEA, ABA) on the same states, so the Python overhead of our layer is
visible; the compiled joint-space dynamics (models/biped_kernels.py) next to pin.aba, and the
simulator's per-biped RK4 step (hybrid_team_sim.plant: h = 5 ms, torque and exogenous term held)
as one compiled call next to the Python RK4 loop over the pin.aba flow it replaced.  The machine
is noisy (2 cores shared): read ratios rather than absolute values.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pinocchio as pin

from hybrid_team_control.models import biped_kernels as kern
from hybrid_team_control.models.biped import PAPER_OF_PIN, PIN_OF_PAPER, Biped
from hybrid_team_control.models.params import load_biped, load_tractor_trailer
from hybrid_team_control.models.tractor_trailer import TractorTrailer
from hybrid_team_control.models.validation import as_vector

TARGETS_US = {"biped ID_R (22)": 10.0, "biped f_j (26)": 30.0}


def per_call_us(fn, args_list, calls: int, block: int = 50) -> float:
    n = len(args_list)
    for i in range(200):                      # warm-up
        fn(*args_list[i % n])
    blocks = []
    done = 0
    while done < calls:
        t0 = time.perf_counter_ns()
        for i in range(done, done + block):
            fn(*args_list[i % n])
        blocks.append((time.perf_counter_ns() - t0) / block / 1e3)
        done += block
    return statistics.median(blocks)


def pinocchio_flow(m: Biped, x, U):
    """Biped.dynamics as it was before the compiled dynamics: input checks, kernel kinematics, pin.aba."""
    x, U = as_vector("X_j", x, 27), as_vector("U", U, 12)
    q, Vh = x[0:12], x[15:27]
    out = np.empty(27)
    O, A, ank = np.empty((2, 4, 3)), np.empty((2, 4, 3)), np.empty(6)
    qdot = out[0:12]
    kern.flow_kinematics(q, Vh, m.leg_geometry, m.params.stance_switch_width, float(x[14]), qdot, out[12:15], O, A, ank)
    vp = qdot[PAPER_OF_PIN]
    qdd = pin.aba(m.model, m.data, q[PAPER_OF_PIN], vp, U[PAPER_OF_PIN] - m.friction * vp)[PIN_OF_PAPER]
    kern.ankle_acceleration(O, A, ank, qdot, qdd, out[15:23])
    out[23:27] = qdd[8:]
    return out


def python_rk4_step(m: Biped, x, U, w, h):
    """One RK4 step as PlantSimulator.advance ran it before (flow by pin.aba)."""
    with np.errstate(over="raise", invalid="raise"):
        k1 = pinocchio_flow(m, x, U) + w
        k2 = pinocchio_flow(m, x + 0.5 * h * k1, U) + w
        k3 = pinocchio_flow(m, x + 0.5 * h * k2, U) + w
        k4 = pinocchio_flow(m, x + h * k3, U) + w
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if not np.all(np.isfinite(x)):
        raise FloatingPointError("state became non-finite")
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=10_000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    tt, bp = TractorTrailer(load_tractor_trailer()), Biped(load_biped())
    bp_true = Biped(load_biped(true_plant=True))
    K = 64
    x0 = [np.r_[rng.uniform(-1, 1, 3), rng.uniform(-1, 1), rng.uniform(-1, 1, 2)] for _ in range(K)]
    xj = [np.r_[bp.params.standing_posture + rng.uniform(-0.2, 0.2, 12), rng.uniform(-1, 1, 3),
                rng.uniform(-0.3, 0.3, 12)] for _ in range(K)]
    acc2 = [rng.normal(size=2) for _ in range(K)]
    acc12 = [rng.normal(size=12) for _ in range(K)]
    tau12 = [rng.normal(size=12) for _ in range(K)]
    qp = [bp.to_pin(x[:12]) for x in xj]
    vp = [bp.to_pin(bp.joint_velocity(x[:12], x[15:])) for x in xj]
    w27 = [0.1 * rng.normal(size=27) for _ in range(K)]
    qdd_out = np.empty(12)
    h = 0.005
    # the leader's control step: error state (43) -> u = K e -> U = tau_inv + tau_fb (48)-(49)
    from hybrid_team_control.control.error_system import LeaderErrorSystem
    from hybrid_team_control.control.pdc import PDCLaw
    from pathlib import Path
    les = LeaderErrorSystem(tt)
    K0 = PDCLaw(Path(__file__).resolve().parents[1] / "design/gains/leader_hinf.npz").K0
    xr = [np.r_[x[:4] + rng.uniform(-0.2, 0.2, 4), x[4:6] + rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.1, 0.1, 3)]
          for x in x0]

    def leader_step_composed(x, r):
        e = les.error_state(x, r)
        u = K0 @ e
        return les.torque(e, u)

    cases = [
        ("leader f_0 (25)", tt.f, [(x,) for x in x0]),
        ("leader ID_t (13)", tt.inverse_dynamics, [(a, x[4:], x[:4]) for a, x in zip(acc2, x0)]),
        ("leader control step, composed in Python (error_state, K, torque)", leader_step_composed,
         list(zip(x0, xr))),
        ("leader control step, compiled (LeaderErrorSystem.control_step)",
         lambda x, r: les.control_step(x, r, K0), list(zip(x0, xr))),
        ("biped f_j (26)", bp.f, [(x,) for x in xj]),
        ("biped ID_R (22)", bp.inverse_dynamics, [(a, x[15:], x[:12]) for a, x in zip(acc12, xj)]),
        ("biped forward dynamics, true plant (26) with torque", bp_true.dynamics,
         [(x, u) for x, u in zip(xj, tau12)]),
        ("  kernel: pinocchio.rnea (joint space)", lambda q, v, a: pin.rnea(bp.model, bp.data, q, v, a),
         [(q, v, bp.to_pin(a)) for q, v, a in zip(qp, vp, acc12)]),
        ("  kernel: pinocchio.aba (joint space)", lambda q, v, t: pin.aba(bp.model, bp.data, q, v, t),
         [(q, v, bp.to_pin(t)) for q, v, t in zip(qp, vp, tau12)]),
        ("  kernel: compiled forward dynamics (CRBA+RNEA+Cholesky)",
         lambda q, v, t: kern.forward_dynamics(q, v, t, bp.leg_dynamics, qdd_out),
         [(x[:12], bp.to_paper(v), t) for x, v, t in zip(xj, vp, tau12)]),
        ("biped flow by pin.aba (previous Biped.dynamics), true plant",
         lambda x, u: pinocchio_flow(bp_true, x, u), [(x, u) for x, u in zip(xj, tau12)]),
        ("biped RK4 step, Python loop over the pin.aba flow (before)",
         lambda x, u, w: python_rk4_step(bp_true, x, u, w, h), [(x, u, w) for x, u, w in zip(xj, tau12, w27)]),
        ("biped RK4 step, fused compiled call (Biped.rk4_step)",
         lambda x, u, w: bp_true.rk4_step(x, u, w, h, 1), [(x, u, w) for x, u, w in zip(xj, tau12, w27)]),
        ("biped control period (2 RK4 steps), fused compiled call",
         lambda x, u, w: bp_true.rk4_step(x, u, w, h, 2), [(x, u, w) for x, u, w in zip(xj, tau12, w27)]),
    ]
    print(f"{'call':58s} {'us/call':>9s} {'target':>8s}")
    results = {}
    for name, fn, arglist in cases:
        us = per_call_us(fn, arglist, args.calls)
        results[name] = us
        target = TARGETS_US.get(name)
        verdict = "" if target is None else (f"{target:6.1f}  {'met' if us <= target else 'MISSED'}")
        print(f"{name:58s} {us:9.2f} {verdict:>8s}")
    rnea = results["  kernel: pinocchio.rnea (joint space)"]
    print(f"\nratio ID_R (22) / bare RNEA: {results['biped ID_R (22)'] / rnea:.1f}x "
          "(the hybrid task/joint map (17)-(18) in one compiled kernel, models/biped_kernels.py, plus the RNEA call)")
    print(f"ratio f_j / bare ABA: {results['biped f_j (26)'] / results['  kernel: pinocchio.aba (joint space)']:.1f}x")
    print(f"ratio compiled forward dynamics / bare ABA: "
          f"{results['  kernel: compiled forward dynamics (CRBA+RNEA+Cholesky)'] / results['  kernel: pinocchio.aba (joint space)']:.2f}x")
    print(f"speed-up of the leader control step: "
          f"{results['leader control step, composed in Python (error_state, K, torque)'] / results['leader control step, compiled (LeaderErrorSystem.control_step)']:.1f}x")
    print(f"speed-up of the RK4 step per biped: {results['biped RK4 step, Python loop over the pin.aba flow (before)'] / results['biped RK4 step, fused compiled call (Biped.rk4_step)']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
