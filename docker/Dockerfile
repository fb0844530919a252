# ROS 2 Jazzy image of the hybrid-team workspace.  Build from the repository root:
#   docker build -f docker/Dockerfile -t hybrid-team .
# See docker/README.md.  (Not built on the development machine: no container engine there; its build
# step, docker/build_workspace.sh, runs in CI in tests/test_packaging.py.)
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive

# Plain apt, no rosdep: the ROS dependencies of ros_ws (rclpy, rcl_interfaces, ros2launch, launch_ros,
# ament_index_python, ament_cmake, rosidl_default_generators, std/geometry/sensor/visualization/tf2/
# rosgraph/builtin msgs) are
# in ros:jazzy (ros-base); rmw_cyclonedds_cpp is the rmw the image runs with.  python3-venv provides
# ensurepip for the venv below, python3-dev the headers the rosidl Python type support compiles with.
# Pinocchio and numba (package.xml keys `pinocchio`, `python3-numba`) are not taken from apt: the
# pinned pip set below has them (pin, numba), built against the same numpy as the rest.
RUN apt-get update \
 && apt-get install -y --no-install-recommends ros-jazzy-rmw-cyclonedds-cpp python3-venv python3-dev \
 && rm -rf /var/lib/apt/lists/*

# Pinned pip set: requirements.lock minus what apt already provides for this image's Python 3.12.
# The lock is the project venv's set (Python 3.11).  Left out:
#   ros-*        the ROS 2 Jazzy wheels from PyPI (the venv's are cp311 builds): a second ROS 2 next
#                to the apt one ros:jazzy has, which the nodes and ros2 launch use here
#   lark-parser  their rosidl parser's lark (apt's python3-lark serves the apt rosidl)
#   pytest*, coverage, iniconfig, pluggy   test tooling, not needed to build or run
# Every remaining pin has a cp312 manylinux wheel (empy: a pure-Python sdist), as checked for this
# same set with `pip install --dry-run --python-version 3.12` (docker/README.md).  The whole lock, as
# this image installed it before the lock gained the ros-* wheels, would put them beside apt's ROS.
# Ubuntu 24.04 marks the system Python EXTERNALLY-MANAGED (PEP 668): a venv with
# --system-site-packages instead of `pip --break-system-packages`, so apt's files are never
# overwritten, /usr/bin/python3 (which runs the `ros2` CLI and launch) keeps Ubuntu's packages, and
# the venv still sees apt's Python deps of ROS (lark, ...); rclpy itself comes from /opt/ros/jazzy
# through PYTHONPATH when setup.bash is sourced.
# Consequence for numpy: processes run by /opt/venv/bin/python (our nodes, via their shebangs) import
# the lock's numpy 2.4.6 instead of Ubuntu's python3-numpy 1.26.4.  ROS's apt-built C extensions were
# compiled against numpy 1.x; one that uses the numpy C API can refuse to import under numpy 2
# ("compiled using NumPy 1.x cannot be run in NumPy 2.x").  hybrid_team_msgs is compiled below against
# the venv's numpy 2 (fine with both), and its fields are unbounded sequences (array.array in Python,
# not numpy).  If an apt-built extension does break, the way out is numpy<2 in the image, which the
# rest of the pins (scipy, cvxpy, pin, numba) would then have to accept.
ENV VIRTUAL_ENV=/opt/venv
ENV PATH=/opt/venv/bin:$PATH
COPY requirements.lock /tmp/requirements.lock
RUN python3 -m venv --system-site-packages "$VIRTUAL_ENV" \
 && grep -vE '^(ros-|lark-parser==|pytest|coverage==|iniconfig==|pluggy==)' /tmp/requirements.lock > /tmp/image.txt \
 && "$VIRTUAL_ENV/bin/python" -m pip install --no-cache-dir --disable-pip-version-check -r /tmp/image.txt \
 && rm /tmp/requirements.lock /tmp/image.txt

# The workspace keeps the repository's layout: setup.py of hybrid_team_control installs design/
# (paper.yaml, the certified gains) into share/hybrid_team_control/design, found from there at run
# time through the ament index; the build script and the CMake fix-up it passes sit where they do
# in the checkout.
WORKDIR /ws
COPY ros_ws/src /ws/ros_ws/src
COPY ros_ws/tools /ws/ros_ws/tools
COPY design /ws/design
COPY docker/build_workspace.sh /ws/docker/build_workspace.sh

# Plain colcon build (no --symlink-install) of all three packages with the venv's colcon, so console
# scripts get the venv interpreter in their shebang and CMake/rosidl use it as well -- the same
# script tests/test_packaging.py runs against the ROS 2 wheels.  The sources are not needed
# afterwards: everything the nodes read is installed.
# The venv's empy 4 shadows apt's empy 3 for rosidl; Jazzy's rosidl supports both since 4.6.5.
RUN source /opt/ros/jazzy/setup.bash \
 && PYTHON=/opt/venv/bin/python bash /ws/docker/build_workspace.sh /ws/ros_ws/src /ws/ros_ws/build /ws/ros_ws/install \
 && rm -rf /ws/ros_ws/build /ws/ros_ws/log

# Compile the numba run-time kernels into the installed packages' __pycache__ (design/NOTES.md N26),
# so that the nodes of `ros2 launch` load them instead of each compiling them at start-up.
RUN source /opt/ros/jazzy/setup.bash && . /ws/ros_ws/install/local_setup.sh \
 && /opt/venv/bin/python -c "from hybrid_team_control.control import follower_kernels, leader_kernels; \
from hybrid_team_control.models import tractor_trailer_kernels; from hybrid_team_sim import plant_kernels; \
follower_kernels.warm_up(); leader_kernels.warm_up(); tractor_trailer_kernels.warm_up(); plant_kernels.warm_up()"

ENV RMW_IMPLEMENTATION=rmw_cyclonedds_cpp
WORKDIR /ws/out
# Sources ROS and the overlay (local_setup.sh is always written by colcon-core), then runs CMD.
ENTRYPOINT ["/bin/bash", "-c", "source /opt/ros/jazzy/setup.bash && . /ws/ros_ws/install/local_setup.sh && exec \"$@\"", "--"]
CMD ["ros2", "launch", "hybrid_team_sim", "paper_scenario.launch.py", "record:=/ws/out/paper.mcap"]
