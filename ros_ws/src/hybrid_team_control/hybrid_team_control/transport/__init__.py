"""Transport: ROS 2 message definitions and the two backends (rclpy, or native Cyclone DDS with
ROS 2's wire conventions)."""
