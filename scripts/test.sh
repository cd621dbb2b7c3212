#!/usr/bin/env bash
# The test command (`make test`): unit tests of the cores, then ROS-level tests against real roscores.
# Extra arguments go to pytest (e.g. scripts/test.sh -k grid).
set -euo pipefail
ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ws"
source scripts/env.sh
mkdir -p output/test
exec python3 -m pytest tests -ra --timeout=900 --junitxml=output/test/junit.xml "$@"
