"""Recording: MCAP writing (ROS 2 CDR, ros2msg schemas), loading runs back, replay."""
