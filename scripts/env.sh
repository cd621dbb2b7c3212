# Source this to use the built workspace: ROS (Noetic if present), devel space, and the tools' venv.
# shellcheck shell=bash
_ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
case $- in *u*) _had_u=1; set +u ;; *) _had_u= ;; esac
[ -f /opt/ros/noetic/setup.bash ] && source /opt/ros/noetic/setup.bash
# catkin's setup.bash reads "$@" as its own options: a script's `--help` would reach it. Source it without them.
_args=("$@")
set --
source "$_ws/devel/setup.bash"
set -- "${_args[@]}"
[ -n "$_had_u" ] && set -u
# The venv's python3 is /usr/bin/python3 plus the PyPI tools; first on PATH so `python3` sees ROS and them.
export PATH="$_ws/.venv/bin:$PATH"
export EKF_RGBD_SLAM_WS="$_ws"
# The compiler cache of scripts/setup.sh, so that every build of the workspace shares it.
export CCACHE_DIR="${CCACHE_DIR:-$_ws/build_ccache}"
unset _ws _had_u _args
