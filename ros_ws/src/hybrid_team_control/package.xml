<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hybrid_team_control</name>
  <version>0.1.0</version>
  <description>Robust H-infinity decentralized leader-follower formation tracking for hybrid teams of
    tractor-trailers and 12-joint bipeds: plant models, offline TP/LMI design, per-agent controller
    and leader-reference nodes.</description>
  <maintainer email="maintainers@users.noreply.hybridteam.example">maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>hybrid_team_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip-only on Jazzy: pin (Pinocchio wheels), numba, cvxpy, cyclonedds; see docker/Dockerfile -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
