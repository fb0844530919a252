"""ROS 2 launch file: the node set of a scenario YAML (the same set `hybrid-team launch` starts,
from the same `hybrid_team_sim.node_set`, with the same parameters).

    ros2 launch hybrid_team_sim scenario.launch.py scenario:=/path/to/scenario.yaml \
        [record:=out/run.mcap] [gain_kind:=h2] [backend:=rclpy|dds] [run_id:=N]

Start: there is no start signal under ros2 launch; the plant simulator steps only once every
endpoint it needs is matched (controllers, recorder), and a controller creates its endpoints only
after its compiled kernels are warm, so matched means ready. End: when every plant simulator has
exited (the run is over) the launch shuts down (SIGINT to every node: the recorder closes its
MCAP); any other node exiting (a refused gain file, a crash) shuts it down too, with the reason,
except the controllers and leader_reference under `processes.respawn: {enabled: true}`, which
launch restarts (respawn_delay = backoff, at most max_restarts times; the simulator does not wait
for a dead controller's agents meanwhile, N39). Run identity (N40): every node gets the same
`run_id`, drawn afresh per launch unless given; messages of another run are dropped and counted.

Light on purpose: this file and what it imports (hybrid_team_sim.node_set, the scenario without the
gain check; no numba, LMI, rclpy or DDS). The gain files are checked by each node at its start.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def default_scenario() -> str:
    """The shipped paper scenario: the installed share/hybrid_team_control (ament index or install
    prefix), or the source checkout's (hybrid_team_control.resources)."""
    from hybrid_team_control import resources
    return str(resources.find_data("scenarios/paper.yaml"))


def node_actions(path: str, record, gain_kind, backend: str, run_id: str = "") -> list:
    """The launch actions of a scenario's node set: one Node per process of node_set, and
    the handlers that end the launch (all simulators exited, or any other node exited)."""
    from hybrid_team_sim.node_set import node_set
    from hybrid_team_control.runtime.run_identity import new_run_id
    from hybrid_team_control.runtime.scenario import load_scenario
    sc = load_scenario(path, check_gain_files=False)      # a malformed scenario is refused here
    try:
        rid = int(run_id) if str(run_id).strip() else new_run_id()
    except ValueError:
        raise ValueError(f"run_id {run_id!r}: expected an integer 1 to 2147483647") from None
    specs = node_set(sc, path, record or None, gain_kind or None, wait_for_start=False, run_id=rid)
    env = {"HYBRID_TEAM_BACKEND": backend} if backend else {}
    rs = sc.respawn                  # processes.respawn: launch's own respawn (a fixed delay)

    def respawn(spec) -> dict:
        if not (rs.enabled and spec.respawnable):
            return {}
        return {"respawn": True, "respawn_delay": rs.backoff,
                "respawn_max_retries": int(rs.max_restarts)}
    nodes = [Node(package=s.package, executable=s.executable, name=s.name, namespace=s.namespace,
                  parameters=[dict(s.parameters)], arguments=list(s.arguments), output="screen",
                  additional_env=env, **respawn(s))
             for s in specs]
    sims = [n for n, s in zip(nodes, specs) if s.executable == "plant_simulator"]
    left = {id(n) for n in sims}

    def simulator_exited(event, context, node):
        left.discard(id(node))
        if not left:
            return [Shutdown(reason="the simulation is over (every plant simulator exited)")]
        return None

    handlers = [RegisterEventHandler(OnProcessExit(
        target_action=n, on_exit=lambda event, context, n=n: simulator_exited(event, context, n)))
        for n in sims]
    handlers += [RegisterEventHandler(OnProcessExit(
        target_action=n, on_exit=[Shutdown(reason=f"node {s.name} exited before the simulation ended")]))
        for n, s in zip(nodes, specs) if s.executable != "plant_simulator" and not respawn(s)]
    return nodes + handlers


def _nodes(context):
    def arg(name):
        return LaunchConfiguration(name).perform(context)
    return node_actions(arg("scenario"), arg("record"), arg("gain_kind"), arg("backend"), arg("run_id"))


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value=default_scenario(), description="scenario YAML"),
        DeclareLaunchArgument("record", default_value="", description="MCAP file to record to (empty: none)"),
        DeclareLaunchArgument("gain_kind", default_value="", description="hinf or h2 (empty: the scenario's)"),
        DeclareLaunchArgument("backend", default_value="rclpy",
                              description="transport of the nodes: rclpy (ROS 2) or dds (native Cyclone DDS)"),
        DeclareLaunchArgument("run_id", default_value="",
                              description="the run's identity, 1..2147483647 (empty: a fresh one; NOTES N40)"),
        OpaqueFunction(function=_nodes),
    ])
