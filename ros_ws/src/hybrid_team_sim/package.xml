<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hybrid_team_sim</name>
  <version>0.1.0</version>
  <description>Plant simulator (true dynamics of every agent, disturbance and co-channel coupling
    injection), MCAP recording and replay, launcher and the hybrid-team command line.</description>
  <maintainer email="maintainers@users.noreply.hybridteam.example">maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- setup.py: setuptools -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- the models, controllers, scenario and transport it runs on -->
  <exec_depend>hybrid_team_control</exec_depend>
  <exec_depend>hybrid_team_msgs</exec_depend>

  <!-- ROS 2: the node shells on the rclpy backend, /clock, the message types it records, the
       system launch files (launch/*.launch.py) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- the visualizer's standard topics: /tf, joint states, robot descriptions, markers -->
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python: numerics, the compiled coupling sums (numba), scenario YAML, the report's figures -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <!-- pip-only (no rosdep key resolves on Ubuntu 24.04; installed from requirements.lock, see
       docker/Dockerfile):
       mcap        the MCAP writer and reader (recording, replay, report), PyPI `mcap`
       rosbags     reads recordings back (`rosbags.highlevel.AnyReader`), PyPI `rosbags`
       zstandard   MCAP chunk compression, PyPI `zstandard`
       lz4         MCAP lz4 chunks when reading, PyPI `lz4`
       foxglove_websocket  the live Foxglove view (`hybrid-team view`, foxglove_bridge.py), PyPI
                   `foxglove-websocket` (with its dependency `websockets`)
       cyclonedds  the native DDS backend's Python binding, PyPI `cyclonedds` -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
