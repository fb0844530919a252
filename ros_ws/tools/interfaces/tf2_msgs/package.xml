<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>Stand-in for ROS 2 Jazzy's tf2_msgs with its message TFMessage only (same definition),
    built by ros_ws/tools/build_msgs.sh only where `import tf2_msgs` fails (the ROS 2 wheels on PyPI
    do not ship it). A full ROS 2 install uses the real package.</description>
  <maintainer email="maintainers@users.noreply.hybridteam.example">maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
