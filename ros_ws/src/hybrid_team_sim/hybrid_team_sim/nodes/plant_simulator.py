"""`ros2 run hybrid_team_sim plant_simulator` — integrates the true plants of a scenario's agents in
deterministic lock-step with their controllers. Thin shell around lockstep.SimulatorHost
(the protocol and link model) and plant.PlantSimulator (the physics).

Each step k: publish /clock t_k and every agent's /<agent>/state (step k); wait for every
/<agent>/command of step k (after `lockstep.timeout` the last command is held and the miss
counted); publish /<agent>/injected; integrate to t_k+1. With --agents (per-team split), the
states of coupled agents simulated elsewhere are taken from their published /state of step k.
With processes.topics: per_team the same messages go as one array per team and step on
/team<i>/states, /team<i>/commands and /team<i>/injected (NOTES N27).
"""
from __future__ import annotations

import argparse
import sys

from ..node_set import PARAMETERS
from hybrid_team_control.runtime.run_identity import check_run_id
from hybrid_team_control.runtime.scenario import ScenarioError, node_scenario
from hybrid_team_control.transport.node import node_for_main, report_published, shutdown, split_ros_args

from ..lockstep import SimulatorHost, run_lockstep
from ..plant import PlantSimulator


def _readers(value):
    """--expected-readers: 'N' -> N; 'i=N,j=M' -> {i: N, j: M}."""
    text = str(value)
    try:
        if "=" not in text:
            return int(text)
        out = {}
        for part in text.split(","):
            team, _, n = part.partition("=")
            out[int(team)] = int(n)
        return out
    except ValueError:
        raise ValueError(f"--expected-readers {text!r}: expected a count N or per team 'i=N,j=M'") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="plant_simulator", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="scenario YAML (parameter 'scenario')")
    ap.add_argument("--agents", help="comma-separated agents to simulate here (default: all)")
    ap.add_argument("--expected-readers", default=None,
                    help="subscribers each state topic must have before starting (controller + recorder): "
                         "N, or per team 'i=N,...' (processes.topics: per_team)")
    ap.add_argument("--injected-readers", type=int, default=0,
                    help="subscribers every injected-terms topic must have before starting (1: a launched recorder)")
    ap.add_argument("--wait-for-start", action="store_true",
                    help="after matching, wait for a 'start' line on stdin (the launcher's go)")
    ap.add_argument("--summary", help="write the run summary JSON here")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(split_ros_args(argv)[0])
    node = node_for_main("plant_simulator", PARAMETERS["plant_simulator"], argv)
    if node is None:
        return 2
    try:
        sc = node_scenario(node, args.scenario, certify=True)    # the set's gain checks (N36)
        agents = args.agents or node.param("agents")
        ids = [a.strip() for a in str(agents).split(",")] if agents else None
        sim = PlantSimulator(sc, ids)
        readers = _readers(args.expected_readers or node.param("expected_readers"))
        inj = args.injected_readers or node.param("injected_readers")
        run_id = check_run_id(node.param("run_id"))
        host = SimulatorHost(node, sim, readers, inj, run_id=run_id)     # PlantSimulator has loaded its kernels
        if not run_id:
            node.get_logger().warning("no run_id parameter: this run's messages carry no run identity, and "
                                      "commands of another node set on this domain are not told apart (N40)")
    except (ScenarioError, ValueError, KeyError) as exc:
        print(f"plant_simulator: error: {exc}", file=sys.stderr)
        node.destroy()
        shutdown()
        return 2
    try:
        return run_lockstep(node, sc, sim, host, args.wait_for_start, args.summary)
    except KeyboardInterrupt:          # rclpy's SIGINT outside spin_once: stopped
        return 130
    finally:
        running = node.ok()
        if not report_published(node, 4.0) and running:    # the final states reach every reader (Fast DDS acks on its heartbeat, ~2-3 s)
            node.get_logger().warning("not every reader acknowledged the final samples within 4 s")
        node.destroy()
        shutdown()


if __name__ == "__main__":
    sys.exit(main())
