"""The scenario stepped in one process without DDS: the same pure classes the nodes wrap
(PlantSimulator, AgentController, LeaderReference), called directly. Used by bench/runtime.py for
the DDS-overhead ratio, and by tests/test_lockstep_protocol.py, which checks that the protocol
classes (SimulatorHost, ControllerHost) on an in-memory transport reproduce it bit for bit."""
from __future__ import annotations

import time

import numpy as np

from hybrid_team_control.runtime.controller import AgentController
from hybrid_team_control.runtime.leader_reference import LeaderReference
from hybrid_team_control.runtime.messages import wire_time
from hybrid_team_control.runtime.scenario import Scenario

from .plant import PlantSimulator


def run_inprocess(sc: Scenario, n_steps: int | None = None, gain_kind: str | None = None) -> dict:
    kind = gain_kind or sc.gain_kind
    n = sc.n_steps if n_steps is None else int(n_steps)
    sim = PlantSimulator(sc)
    ref = LeaderReference(sc.plan(), sc.control_period, sc.rates.reference_lookahead, n)
    ctrl = {a.agent_id: AgentController.create(a.agent_id, a.role, a.gains[kind], sc.control_period,
                                               gait_params=sc.gait_params)
            for a in sc.agents}
    from hybrid_team_control.control import follower_kernels, leader_kernels
    follower_kernels.warm_up()        # loaded before the clock starts, as the nodes do before READY
    leader_kernels.warm_up()
    states = {a: [sim.X[a].copy()] for a in ctrl}
    compute_us = {a: [] for a in ctrl}
    compute_cpu_us = {a: [] for a in ctrl}
    t0 = time.perf_counter()
    for k in range(n):
        t, r01, offs = ref.sample(k)
        t = wire_time(t)              # as the nodes read it from the messages' stamps
        for aid, c in ctrl.items():
            c.on_reference(t, r01, offs)
            out = c.step(k, t, sim.X[aid])
            if out is not None:
                sim.set_command(aid, out.torque)
                compute_us[aid].append(out.compute_time_us)
                compute_cpu_us[aid].append(out.compute_cpu_us)
        sim.advance(sim.exogenous())
        for aid in ctrl:
            states[aid].append(sim.X[aid].copy())
    wall = time.perf_counter() - t0
    return {"steps": n, "wall_s": wall, "real_time_factor": n * sc.control_period / max(wall, 1e-9),
            "states": {a: np.array(v) for a, v in states.items()}, "compute_us": compute_us, "compute_cpu_us": compute_cpu_us,
            "failed": dict(sim.failed)}
