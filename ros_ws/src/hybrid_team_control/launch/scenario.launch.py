"""ROS 2 launch file: the node set of a scenario YAML (the same set `hybrid-team launch` starts).

    ros2 launch hybrid_team_control scenario.launch.py scenario:=/path/to/scenario.yaml \
        [record:=out/run.mcap] [gain_kind:=h2]

Under ROS 2 the simulator starts once its own endpoints are matched (no stdin handshake).
"""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from hybrid_team_control.runtime.node_set import node_set
from hybrid_team_control.runtime.scenario import load_scenario


def default_scenario() -> str:
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory("hybrid_team_control"), "scenarios", "paper.yaml")
    except Exception:  # noqa: BLE001 - source tree
        return os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scenarios", "paper.yaml")


def _nodes(context):
    path = LaunchConfiguration("scenario").perform(context)
    record = LaunchConfiguration("record").perform(context) or None
    kind = LaunchConfiguration("gain_kind").perform(context) or None
    sc = load_scenario(path)                    # refused here, before any node starts
    return [Node(package=s.package, executable=s.executable, name=s.name, namespace=s.namespace,
                 arguments=list(s.arguments), output="screen")
            for s in node_set(sc, path, record, kind, wait_for_start=False)]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value=default_scenario(), description="scenario YAML"),
        DeclareLaunchArgument("record", default_value="", description="MCAP file to record to (empty: none)"),
        DeclareLaunchArgument("gain_kind", default_value="", description="hinf or h2 (empty: the scenario's)"),
        OpaqueFunction(function=_nodes),
    ])
