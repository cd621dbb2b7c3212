#!/usr/bin/env bash
# The Noetic compatibility check: build slam_core and its bindings against pybind11 2.4.3 for Python 3.8 and run
# the ROS-free tests with numpy 1.17 / scipy 1.3 (the versions of Ubuntu 20.04). Needs build_noetic/venv38, made by
# scripts/setup.sh from requirements-noetic.txt. The build is incremental (build_noetic/core, gitignored).
#   scripts/noetic_check.sh [pytest args]
set -euo pipefail
ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ws"
py="$ws/build_noetic/venv38/bin/python3"
build="$ws/build_noetic/core"
[ -x "$py" ] || { echo "noetic_check: $py missing; run scripts/setup.sh (needs pyenv's Python 3.8)" >&2; exit 2; }

# The tests that need neither ROS nor the tools' PyPI packages (rosbags, evo).
tests=(tests/test_depth.py tests/test_ekf_consistency.py tests/test_ekf_filter.py tests/test_ekf_models.py
       tests/test_ekf_property.py tests/test_grid.py tests/test_grid_intel.py tests/test_lines_oracle.py
       tests/test_lines_properties.py tests/test_lines_real.py tests/test_lines_synthetic.py
       tests/test_pipeline.py tests/test_typed_config.py tests/test_sim.py tests/test_sim_depth.py
       tests/test_backend.py tests/test_mapio.py tests/test_core_threads.py tests/test_global_search.py)

# The core's own sources compile with the same flags as in the main build: ccache (scripts/setup.sh) hits them.
launcher=()
if command -v ccache > /dev/null; then
  export CCACHE_DIR="${CCACHE_DIR:-$ws/build_ccache}"
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
fi
if [ ! -f "$build/CMakeCache.txt" ]; then
  cmake -S src/slam_core_cpp -B "$build" -DSLAM_CORE_STANDALONE=ON -DCMAKE_BUILD_TYPE=Release "${launcher[@]}" \
    -DPYTHON_EXECUTABLE="$py" -Dpybind11_DIR="$ws/tests/noetic" > "$ws/build_noetic/cmake.log" 2>&1 || {
    tail -n 40 "$ws/build_noetic/cmake.log"; exit 1; }
fi
cmake --build "$build" -j2 > "$ws/build_noetic/build.log" 2>&1 || {
  grep -i -E -B2 -A6 'error' "$ws/build_noetic/build.log" | head -n 80; echo "noetic_check: build failed, see $ws/build_noetic/build.log"; exit 1; }
"$py" -c "import sys, numpy, scipy, pybind11
print('noetic_check: Python %d.%d.%d, numpy %s, scipy %s, pybind11 %s' % (sys.version_info[:3] + (numpy.__version__, scipy.__version__, pybind11.__version__)))"
export PYTHONPATH="$ws/src/slam_core_cpp/python:$build/python:$ws/src/ekf_rgbd_slam/src"
# The one test that runs /usr/bin/python3 on the main devel space by design is not a Python 3.8 check; the
# simulator's long routes (a minute of the check's time) run the same code as its short tests, on the main
# interpreter only.
exec "$py" -m pytest -p no:cacheprovider -q "${tests[@]}" \
  --deselect tests/test_lines_real.py::test_python_api_from_system_python_after_sourcing_devel \
  --deselect "tests/test_sim.py::test_route_covers_the_world_and_returns_to_start" \
  --deselect tests/test_sim.py::test_the_depth_camera_sees_walls_along_the_office_route \
  --deselect tests/test_sim_depth.py::test_office_obstacles_and_their_heights "$@"
