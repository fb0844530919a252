# Stand-in for ROS 2's tf2_msgs with only its message (TFMessage), built by ros_ws/tools/build_msgs.sh
# where the environment has no tf2_msgs (the ROS 2 wheels on PyPI lack it). The definition is the
# upstream one, so the type (and its RIHS01 hash) is the same. Outside ros_ws/src: a colcon build on a
# full ROS 2 install never sees it and uses the real package.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
