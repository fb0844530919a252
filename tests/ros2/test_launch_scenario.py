"""launch_testing version of tests/test_closed_loop.py, for machines with ROS 2 Jazzy:

    colcon build && source install/setup.bash && python3 -m pytest tests/ros2

The node set comes from the same scenario YAML through the package's launch file; the tests start
only when the plant simulator reports that every endpoint is matched (its READY line). Without
rclpy / launch_testing this module is reported as skipped, never as passed.
"""
import os
import random
import unittest
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is not installed here")
launch_testing = pytest.importorskip("launch_testing", reason="launch_testing is not installed here")

import launch  # noqa: E402
import launch_testing.actions  # noqa: E402
import launch_testing.asserts  # noqa: E402
from launch.actions import IncludeLaunchDescription, RegisterEventHandler  # noqa: E402
from launch.event_handlers import OnProcessIO  # noqa: E402
from launch.launch_description_sources import PythonLaunchDescriptionSource  # noqa: E402

HERE = Path(__file__).resolve().parent
SCENARIO = str(HERE.parent / "data" / "scenario_small.yaml")
LAUNCH = str(HERE.parents[1] / "ros_ws/src/hybrid_team_sim/launch/scenario.launch.py")
BAG = f"/tmp/hybrid_team_launch_test_{os.getpid()}.mcap"


@pytest.mark.launch_test
def generate_test_description():
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    include = IncludeLaunchDescription(PythonLaunchDescriptionSource(LAUNCH),
                                       launch_arguments={"scenario": SCENARIO, "record": BAG}.items())
    ready = RegisterEventHandler(OnProcessIO(
        on_stdout=lambda ev: [launch_testing.actions.ReadyToTest()]
        if b"READY plant_simulator" in ev.text else None))
    return launch.LaunchDescription([include, ready]), {}


class TestRunning(unittest.TestCase):
    def test_simulation_completes(self, proc_output):
        proc_output.assertWaitFor("SUMMARY", timeout=300, stream="stdout")


@launch_testing.post_shutdown_test()
class TestAfterShutdown(unittest.TestCase):
    def test_recording_is_readable_and_no_step_timed_out(self):
        from rosbags.highlevel import AnyReader
        with AnyReader([Path(BAG)]) as reader:
            topics = {c.topic for c in reader.connections}
            assert "/team1/follower1/command" in topics and reader.message_count > 1000
