"""Stand-in for launch_ros (see ../launch/../README.md)."""
