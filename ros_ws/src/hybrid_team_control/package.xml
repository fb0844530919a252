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

  <!-- setup.py: setuptools (and its distutils) -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- ROS 2: the rclpy backend, its parameters, the message types on the wire and the ament
       index (hybrid_team_control.resources); the launch files are hybrid_team_sim's -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>hybrid_team_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <!-- Python: numerics, parameter/scenario YAML, Pinocchio (the biped model is checked against it;
       rosdep key `pinocchio`, released into Jazzy), numba (the compiled run-time kernels) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>python3-numba</exec_depend>

  <!-- pip-only (no rosdep key resolves on Ubuntu 24.04; installed from requirements.lock, see
       docker/Dockerfile):
       cyclonedds  the Python binding of Cyclone DDS (the native DDS backend), PyPI `cyclonedds`
       cvxpy       the offline LMI design (`hybrid-team design` only), PyPI `cvxpy`; rosdistro's
                   pip key python3-cvxpy-pip is marked end-of-life (migrate_eol_2025_04_30)
       cvxopt      the design's structured KKT solver, PyPI `cvxopt`
       python3-numba: the rosdistro python.yaml checked maps it for Ubuntu bionic and focal only,
       so `rosdep install` on noble may have to skip that key and take numba from pip as well -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
