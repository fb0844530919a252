"""The ROS parameters this package's executables declare, with their typed defaults (what
`ros2 param list` shows; the node files declare exactly these). The node set that starts them
(hybrid_team_sim.node_set) passes only these. run_id: the node set's run (N40, run_identity.py)."""

PARAMETERS = {
    "leader_reference": {"scenario": "", "run_id": 0},
    # extra_compute_s: an injected delay per control step, for overload tests (bench/overload.py)
    "agent_controller": {"scenario": "", "agents": "", "agent_id": "", "gain_kind": "", "diagnostics_readers": 0,
                         "extra_compute_s": 0.0, "run_id": 0},
}
