#!/usr/bin/env bash
# Set up and build the workspace: system packages (apt, only what is missing), the PyPI venv, catkin_make (Release).
# Idempotent: when everything is in place it only re-runs the (incremental) build, which takes seconds.
#
# Debian 12 / Ubuntu with Debian's ROS 1 packages: uses the Debian package names.
# A stock ROS Noetic machine (/opt/ros/noetic): uses ros-noetic-* names and sources /opt/ros/noetic/setup.bash.
set -euo pipefail

ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ws"

log() { printf '[setup] %s\n' "$*"; }

if [ -f /opt/ros/noetic/setup.bash ]; then
  ros_flavour=noetic
  pkgs=(ros-noetic-ros-base ros-noetic-rospy ros-noetic-roslaunch ros-noetic-rosbag ros-noetic-rostest
        ros-noetic-tf2-ros ros-noetic-nav-msgs ros-noetic-sensor-msgs ros-noetic-visualization-msgs
        ros-noetic-std-srvs ros-noetic-map-msgs ros-noetic-rviz ros-noetic-message-filters
        python3-catkin-tools python3-numpy python3-yaml python3-matplotlib python3-scipy python3-venv python3-pip
        pybind11-dev libeigen3-dev libpcl-dev libceres-dev xvfb imagemagick build-essential cmake ccache)
else
  ros_flavour=debian
  pkgs=(ros-core-dev python3-rospy python3-roslaunch python3-rosbag python3-rostest python3-tf2-ros
        python3-nav-msgs python3-sensor-msgs python3-visualization-msgs python3-geometry-msgs python3-std-msgs
        python3-std-srvs python3-map-msgs python3-tf2-msgs python3-message-filters python3-rosservice
        python3-rostopic python3-rosnode python3-rosgraph-msgs
        libtf2-ros-dev rosbash rviz
        python3-numpy python3-yaml python3-matplotlib python3-scipy python3-venv python3-pip
        pybind11-dev libeigen3-dev libpcl-dev libceres-dev xvfb imagemagick build-essential cmake ccache)
fi

missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  log "installing ${#missing[@]} system packages ($ros_flavour): ${missing[*]}"
  sudo_cmd=()
  [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
  "${sudo_cmd[@]}" apt-get update -q
  DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  log "system packages: all present ($ros_flavour)"
fi

# The venv: PyPI-only packages; reinstalled only when requirements.txt changes.
stamp=.venv/.requirements.sha256
want=$(sha256sum requirements.txt | awk '{print $1}')
if [ ! -x .venv/bin/python3 ]; then
  log "creating .venv from /usr/bin/python3 (--system-site-packages)"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  log "installing requirements.txt into .venv"
  .venv/bin/python3 -m pip install -q --disable-pip-version-check -r requirements.txt > .venv/pip.log 2>&1 || {
    tail -n 30 .venv/pip.log; log "pip install failed; see .venv/pip.log"; exit 1; }
  echo "$want" > "$stamp"
else
  log "venv: up to date"
fi

# The Noetic check's interpreter (scripts/noetic_check.sh): Python 3.8 (pyenv's) with Noetic's numpy, scipy and
# pybind11 from requirements-noetic.txt. Not needed where python3 is already 3.8 (then the main build is the check).
noetic_venv=build_noetic/venv38
py38=$(ls -d "$(pyenv root 2>/dev/null || echo /nonexistent)"/versions/3.8*/bin/python3.8 2>/dev/null | tail -n 1 || true)
want=$(sha256sum requirements-noetic.txt | awk '{print $1}')
if [ -z "$py38" ]; then
  log "no pyenv Python 3.8: the Noetic check (tests/test_noetic_compat.py) will be skipped"
elif [ "$(cat "$noetic_venv/.requirements.sha256" 2>/dev/null)" != "$want" ]; then
  log "creating $noetic_venv from $py38 (requirements-noetic.txt)"
  rm -rf "$noetic_venv"
  "$py38" -m venv "$noetic_venv"
  "$noetic_venv/bin/python3" -m pip install -q --disable-pip-version-check -r requirements-noetic.txt \
    > "$noetic_venv/pip.log" 2>&1 || {
    tail -n 30 "$noetic_venv/pip.log"; log "pip install failed; see $noetic_venv/pip.log"; exit 1; }
  echo "$want" > "$noetic_venv/.requirements.sha256"
else
  log "Noetic check venv: up to date"
fi

# Build. catkin_make is incremental; Release for the C++ core.
if [ "$ros_flavour" = noetic ]; then
  set +u; source /opt/ros/noetic/setup.bash; set -u
fi
# ccache (a build tool, not a dependency of the packages): the test suite builds the core twice more (the install
# space, the Noetic check) from the same sources and flags; with one cache in build_ccache/ those builds are hits.
launcher=()
if command -v ccache > /dev/null; then
  export CCACHE_DIR="${CCACHE_DIR:-$ws/build_ccache}"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi
log "catkin_make (Release)"
catkin_make -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 "${launcher[@]}" -j"$(nproc)" > build.log 2>&1 || {
  tail -n 60 build.log; log "build failed; full log in $ws/build.log"; exit 1; }
log "built; run 'source scripts/env.sh' to use the workspace in a shell"
