#!/usr/bin/env bash
# The test command (`make test`): unit tests of the cores, then ROS-level tests against real roscores.
# Extra arguments go to both pytest runs (e.g. scripts/test.sh -k grid).
#   1. Everything that runs no ROS process in real time (the cores, the offline runner, the Noetic and fuzz
#      checks): CPU-bound, on two workers (pytest-xdist; a file stays on one worker, so its fixtures are shared).
#   2. The ROS-level tests (marker `ros`, tests/conftest.py: roscores, roslaunch, bags played at a rate): one at a
#      time, so that no other test's load changes their timing.
set -uo pipefail
ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ws"
source scripts/env.sh
mkdir -p output/test
workers=$(( $(nproc) < 2 ? 1 : 2 ))
python3 -m pytest tests -m "not ros" -n "$workers" --dist loadfile -ra --timeout=900 \
  --junitxml=output/test/junit-unit.xml "$@"
unit=$?
python3 -m pytest tests -m ros -ra --timeout=900 --junitxml=output/test/junit-ros.xml "$@"
ros=$?
# pytest's 5: nothing collected in that half (e.g. -k that selects only the other one).
for rc in $unit $ros; do
  if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then echo "test: unit tests rc $unit, ROS tests rc $ros" >&2; exit 1; fi
done
[ "$unit" -eq 0 ] || [ "$ros" -eq 0 ] || { echo "test: no test selected" >&2; exit 5; }
