"""ROS 2 launch file: the paper's scenario (Section VI), recorded — the Docker image's default.

    ros2 launch hybrid_team_sim paper_scenario.launch.py [record:=paper.mcap] [gain_kind:=h2] [backend:=dds]
"""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration


def generate_launch_description():
    here = os.path.dirname(os.path.abspath(__file__))
    return LaunchDescription([
        DeclareLaunchArgument("record", default_value="paper.mcap"),
        DeclareLaunchArgument("gain_kind", default_value="hinf"),
        DeclareLaunchArgument("backend", default_value="rclpy"),
        IncludeLaunchDescription(
            PythonLaunchDescriptionSource(os.path.join(here, "scenario.launch.py")),
            launch_arguments={"record": LaunchConfiguration("record"),
                              "gain_kind": LaunchConfiguration("gain_kind"),
                              "backend": LaunchConfiguration("backend")}.items()),
    ])
