#!/usr/bin/env bash
# `make bench`: every benchmark in one run, merged into bench_results/results.{json,md,png} (about 10-15 min).
# Bags are made in a temporary directory: a 60 s and a 30 Hz simulator bag, the Intel lab log converted.
set -euo pipefail
ws=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ws"
source scripts/env.sh
tmp=$(mktemp -d /tmp/ekf_bench.XXXXXX)
trap 'rm -rf "$tmp"' EXIT
log() { printf '\n[bench] %s\n' "$*"; }

log "bags"
python3 scripts/sim_record -o "$tmp/sim10.bag" --duration 60
# 30 Hz scans: the sensor rate must divide the step rate 1/dt, so the step goes to 90 Hz.
sed -e 's/^dt: .*/dt: 0.011111111111111112/' -e 's/^\(  rate:\) .*/\1 30.0/' \
  src/ekf_rgbd_slam/config/sim_kinect.yaml > "$tmp/sim30.yaml"
python3 scripts/sim_record --config "$tmp/sim30.yaml" -o "$tmp/sim30.bag" --duration 30
python3 scripts/carmen_to_bag ../shared/data/carmen/intel-lab.openloop.log "$tmp/intel.bag" 2>&1 | grep -v '%|'

log "line extraction (scripts/bench_lines.py)"
python3 scripts/bench_lines.py
log "EKF scan step vs features (scripts/bench_ekf.py)"
python3 scripts/bench_ekf.py
log "depth image -> scan (scripts/bench_depth.py)"
python3 scripts/bench_depth.py
log "offline runner, step vs features, memory (scripts/bench_pipeline.py)"
python3 scripts/bench_pipeline.py --sim-bag "$tmp/sim10.bag" --intel-bag "$tmp/intel.bag" --runs 3 --hours 2
log "pipeline step back to back vs after idling (scripts/bench_idle.py)"
python3 scripts/bench_idle.py --intel-bag "$tmp/intel.bag"
log "node latency and CPU through a roscore (scripts/bench_node.py)"
python3 scripts/bench_node.py --bag10 "$tmp/sim10.bag" --bag30 "$tmp/sim30.bag" --intel-bag "$tmp/intel.bag" \
  --intel-rate 20 --intel-features bench_results/pipeline.json --repeats 3
log "filter vs keyframe back end: simulator worlds and CARMEN logs (scripts/bench_backend.py)"
python3 scripts/bench_backend.py
log "global localization in the office from no guess, 10 seeds (scripts/bench_global_loc.py)"
python3 scripts/bench_global_loc.py --runs 10
log "Intel: first half mapped, second half localized on it (scripts/bench_intel_halves.py)"
python3 scripts/bench_intel_halves.py --bag "$tmp/intel.bag"
log "report (scripts/bench_report.py)"
python3 scripts/bench_report.py
