# ROS 2 Jazzy image of the hybrid-team workspace.  Build from the repository root:
#   docker build -f docker/Dockerfile -t hybrid-team .
# See docker/README.md.  (Not built on the development machine: no container engine there.)
FROM ros:jazzy

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive

# Plain apt, no rosdep: every other ROS dependency of ros_ws (rclpy, ros2launch, ament_cmake,
# rosidl_default_generators, std/geometry/rosgraph/builtin msgs) is already in ros:jazzy (ros-base).
# python3-venv provides ensurepip for the venv below.
RUN apt-get update \
 && apt-get install -y --no-install-recommends ros-jazzy-rmw-cyclonedds-cpp python3-venv \
 && rm -rf /var/lib/apt/lists/*

# Pinned Python set.  Ubuntu 24.04 marks the system Python EXTERNALLY-MANAGED (PEP 668).  A venv
# with --system-site-packages is cleaner than `pip --break-system-packages`: apt's files are never
# overwritten, /usr/bin/python3 (which runs the `ros2` CLI and launch) keeps Ubuntu's packages, and
# the venv still sees apt's Python deps of ROS (lark, ...); rclpy itself comes from /opt/ros/jazzy
# through PYTHONPATH when setup.bash is sourced.  Every pin resolves to a cp312 wheel (empy: sdist).
# Consequence for numpy: processes run by /opt/venv/bin/python (our nodes, via their shebangs) import
# the lock's numpy 2.4.6 instead of Ubuntu's python3-numpy 1.26.4.  ROS's apt-built C extensions were
# compiled against numpy 1.x; one that uses the numpy C API can refuse to import under numpy 2
# ("compiled using NumPy 1.x cannot be run in NumPy 2.x").  hybrid_team_msgs is compiled below against
# the venv's numpy 2 (fine with both), and its fields are unbounded sequences (array.array in Python,
# not numpy).  If an apt-built extension does break, the way out is numpy<2 in the image, which the
# rest of the lock (scipy, cvxpy, pin) would then have to accept.
ENV VIRTUAL_ENV=/opt/venv
ENV PATH=/opt/venv/bin:$PATH
COPY requirements.lock /tmp/requirements.lock
RUN python3 -m venv --system-site-packages "$VIRTUAL_ENV" \
 && "$VIRTUAL_ENV/bin/python" -m pip install --no-cache-dir --disable-pip-version-check \
      -r /tmp/requirements.lock \
 && rm /tmp/requirements.lock

# Build the workspace with the venv's colcon, so console scripts get the venv interpreter in their
# shebang (colcon runs setup.py with its own sys.executable) and CMake/rosidl use it as well.
# The venv's empy 4 shadows apt's empy 3 for rosidl; Jazzy's rosidl supports both since 4.6.5.
WORKDIR /ws
COPY ros_ws/src ./src
# the precomputed gains: the scenario files name design/gains, resolved from the working directory
COPY design ./design
RUN source /opt/ros/jazzy/setup.bash \
 && /opt/venv/bin/colcon build --cmake-args -DPython3_EXECUTABLE=/opt/venv/bin/python3 \
 && rm -rf build log
# Compile the numba run-time kernels into the installed packages' __pycache__ (design/NOTES.md N26),
# so that the nodes of `ros2 launch` load them instead of each compiling them at start-up.
RUN source /opt/ros/jazzy/setup.bash && . /ws/install/local_setup.sh \
 && /opt/venv/bin/python -c "from hybrid_team_control.design import follower_kernels, leader_kernels; \
from hybrid_team_control.models import tractor_trailer_kernels; from hybrid_team_sim import plant_kernels; \
follower_kernels.warm_up(); leader_kernels.warm_up(); tractor_trailer_kernels.warm_up(); plant_kernels.warm_up()"

ENV RMW_IMPLEMENTATION=rmw_cyclonedds_cpp
# Sources ROS and the overlay (local_setup.sh is always written by colcon-core), then runs CMD.
ENTRYPOINT ["/bin/bash", "-c", "source /opt/ros/jazzy/setup.bash && . /ws/install/local_setup.sh && exec \"$@\"", "--"]
CMD ["ros2", "launch", "hybrid_team_control", "paper_scenario.launch.py"]
