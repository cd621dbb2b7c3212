#!/usr/bin/env bash
# The main job (`make demo`). Until the simulator lands: line extraction on a built-in synthetic scan.
set -euo pipefail
ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ws"
source scripts/env.sh
exec python3 -m ekf_rgbd_slam.demo "$@"
