#!/usr/bin/env bash
# Build the ROS 2 workspace plainly with colcon (no --symlink-install): hybrid_team_msgs (ament_cmake
# + rosidl), hybrid_team_control and hybrid_team_sim (ament_python), each into its own prefix under
# INSTALL_BASE, the layout `source INSTALL_BASE/setup.bash`, `ros2 run` and `ros2 launch` use.
#
#   docker/build_workspace.sh SRC BUILD_BASE INSTALL_BASE
#
# The one recipe both places run: docker/Dockerfile (ROS 2 from apt, `source /opt/ros/jazzy/setup.bash`
# first) and tests/test_packaging.py (ROS 2 from the PyPI wheels, the project's venv as the ROS
# prefix), so CI exercises the image's build step.
#
# Environment:
#   PYTHON               the interpreter of the nodes and of rosidl (default: python3 on PATH); its
#                        colcon (next to it) runs the build, so console scripts get it as shebang
#   AMENT_PREFIX_PATH    the underlay (ROS 2) prefixes; required. CMAKE_PREFIX_PATH defaults to it
#   COLCON_LOG_BASE      colcon's log folder (default: BUILD_BASE/../log)
#
# -DCMAKE_PROJECT_INCLUDE=ros_ws/tools/pip_wheels_fixup.cmake maps the include paths the PyPI wheels'
# CMake targets carry to this interpreter's (design/NOTES.md, "ROS 2 from PyPI"); against a ROS 2
# from Debian packages nothing matches and it changes nothing, so it is always passed.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="${1:?usage: build_workspace.sh SRC BUILD_BASE INSTALL_BASE}"
build="${2:?usage: build_workspace.sh SRC BUILD_BASE INSTALL_BASE}"
install="${3:?usage: build_workspace.sh SRC BUILD_BASE INSTALL_BASE}"
py="$(command -v "${PYTHON:-python3}")"
colcon="$(dirname "$py")/colcon"
fixup="$here/../ros_ws/tools/pip_wheels_fixup.cmake"

if [[ -z "${AMENT_PREFIX_PATH:-}" ]]; then
  echo "build_workspace.sh: AMENT_PREFIX_PATH is empty: source /opt/ros/jazzy/setup.bash (or name the" \
       "prefix that holds ament_cmake and rosidl) first" >&2
  exit 2
fi
export CMAKE_PREFIX_PATH="${CMAKE_PREFIX_PATH:-$AMENT_PREFIX_PATH}"
for f in "$colcon" "$fixup"; do
  [[ -e "$f" ]] || { echo "build_workspace.sh: $f not found" >&2; exit 2; }
done
for pkg in hybrid_team_msgs hybrid_team_control hybrid_team_sim; do
  [[ -f "$src/$pkg/package.xml" ]] || { echo "build_workspace.sh: $src/$pkg/package.xml not found" >&2; exit 2; }
done

mkdir -p "$build" "$install"
"$colcon" --log-base "${COLCON_LOG_BASE:-$(dirname "$build")/log}" build \
  --base-paths "$src" \
  --build-base "$build" \
  --install-base "$install" \
  --event-handlers console_direct- \
  --cmake-args -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
               "-DPython3_EXECUTABLE=$py" "-DCMAKE_PROJECT_INCLUDE=$fixup"

# every package's prefix, with the files ros2 run / ros2 launch and the ament index need
for pkg in hybrid_team_msgs hybrid_team_control hybrid_team_sim; do
  for f in "share/$pkg/package.xml" "share/ament_index/resource_index/packages/$pkg"; do
    [[ -e "$install/$pkg/$f" ]] || { echo "build_workspace.sh: $install/$pkg/$f missing" >&2; exit 1; }
  done
done
echo "build_workspace.sh: built hybrid_team_msgs, hybrid_team_control, hybrid_team_sim into $install"
