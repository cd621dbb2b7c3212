"""Accuracy on real data, in CI: the first 1200 of the Intel lab log's 2672 scans (946 s, ~160 m) through the
SlamPipeline in-process with sick_lms.yaml (carmen.pipeline_inputs: no bag), scored against ../shared/data/reference
restricted to that segment: the Kuemmerle relations whose two stamps lie in it (1086 local, the log's first 22
loop relations) and the ATE against the reference trajectory (SE(2)-aligned). The log's odometry on the same
segment is scored the same way and must lose.

Measured (deterministic: the pipeline runs offline, solves in the calling thread), filtered / optimized / odometry:
  loop  0.0665 / 0.0850 / 0.173 m      ATE  0.080 / 0.081 / 0.194 m      local  0.027 / 0.026 / 0.014 m
Local relations (consecutive scans ~1 m apart) are not asserted against odometry: this log's "odometry" is
chained scan matching, locally better than a line filter; what it lacks, and what is asserted, is the loop.
Tolerances ~1.5x measured. The whole log (make bench) takes ~5x as long.
"""

import os

import numpy as np
import pytest

from conftest import SHARED_DATA

from ekf_rgbd_slam import carmen, scoring
from ekf_rgbd_slam.config import config_dir, load_config
from ekf_rgbd_slam.pipeline import SlamPipeline
from ekf_rgbd_slam.trajectory import Trajectory2D, read_tum

SCANS = 1200
RELATIONS = SHARED_DATA / "reference" / "intel-lab.relations"
REFERENCE = SHARED_DATA / "reference" / "intel-lab.tum"
LOG = SHARED_DATA / "carmen" / "intel-lab.openloop.log"
MAX_LOOP = 0.10  # [m] mean translational error over the segment's loop relations (measured 0.0665)
MAX_LOOP_OPTIMIZED = 0.13  # [m] (measured 0.085)
MAX_ATE = 0.12  # [m] filtered and optimized (measured 0.080, 0.081)
MAX_LOCAL = 0.04  # [m] (measured 0.027 filtered, 0.026 optimized)
MAX_FRACTION_OF_ODOMETRY = 0.6  # loop and ATE error / odometry's (measured 0.38-0.49)

pytestmark = pytest.mark.skipif(
    not all(p.is_file() for p in (LOG, RELATIONS, REFERENCE)),
    reason="the Intel lab log and its reference are not in %s" % SHARED_DATA,
)


@pytest.fixture(scope="module")
def segment(intel_carmen_log):
    """{name: Trajectory2D on the original stamps} for filtered, optimized, odometry; the segment's relations."""
    config, _ = load_config(yaml_path=os.path.join(config_dir(), "sick_lms.yaml"))
    pipeline = SlamPipeline(config)
    original, odometry = {}, []  # scan stamp (monotonic clock) -> ipc_timestamp; (ipc_timestamp, x, y, theta)
    for scan, odom_pose, mount, ipc_stamp in carmen.pipeline_inputs(intel_carmen_log.lasers[:SCANS]):
        assert pipeline.process_scan(scan, odom_pose, mount).status == "processed"
        original[scan.stamp] = ipc_stamp
        odometry.append((ipc_stamp,) + odom_pose)
    pipeline.finalize()
    odometry = np.array(odometry)

    def on_original_stamps(rows):
        rows = np.array(rows, dtype=float)
        return Trajectory2D([original[t] for t in rows[:, 0]], rows[:, 1:])

    trajectories = {
        "filtered": on_original_stamps(list(pipeline.trajectory)),
        "optimized": on_original_stamps(pipeline.optimized_trajectory()),
        "odometry": Trajectory2D(odometry[:, 0], odometry[:, 1:]),
    }
    first, last = min(original.values()), max(original.values())
    relations = {
        name: scoring.Relations(r.t_i[inside], r.t_j[inside], r.z[inside])
        for name, r in scoring.read_relations(str(RELATIONS)).items()
        for inside in [(r.t_i >= first) & (r.t_i <= last) & (r.t_j >= first) & (r.t_j <= last)]
    }
    return trajectories, relations


def scores(trajectory, relations):
    return {s.section: s for s in scoring.score_relations(trajectory, relations)}


def test_segment_relations_beat_odometry_on_the_loop(segment):
    trajectories, relations = segment
    assert len(relations["loop"].t_i) == 22 and len(relations["local"].t_i) == 1086
    by_name = {name: scores(t, relations) for name, t in trajectories.items()}
    for name, s in by_name.items():
        print(
            "%-9s local %.4f m (%d/%d)  loop %.4f m (%d/%d)"
            % (
                name,
                s["local"].trans_mean,
                s["local"].used,
                s["local"].total,
                s["loop"].trans_mean,
                s["loop"].used,
                s["loop"].total,
            )
        )
        assert s["local"].coverage == 1.0 and s["loop"].coverage == 1.0, name
    odometry_loop = by_name["odometry"]["loop"].trans_mean
    assert odometry_loop > 0.15  # the segment's loop is open in dead reckoning
    assert by_name["filtered"]["loop"].trans_mean < MAX_LOOP
    assert by_name["optimized"]["loop"].trans_mean < MAX_LOOP_OPTIMIZED
    for name in ("filtered", "optimized"):
        assert by_name[name]["loop"].trans_mean < MAX_FRACTION_OF_ODOMETRY * odometry_loop, name
        assert by_name[name]["local"].trans_mean < MAX_LOCAL, name


def test_segment_ate_against_the_reference_beats_odometry(segment):
    trajectories, _ = segment
    reference = read_tum(str(REFERENCE))
    ate = {name: scoring.ate(reference, t, "se2", max_dt=0.05) for name, t in trajectories.items()}
    print(", ".join("%s ATE %.4f m (%d poses)" % (name, a.rmse, a.matched) for name, a in ate.items()))
    assert all(a.matched == SCANS for a in ate.values())
    assert ate["odometry"].rmse > 0.15
    for name in ("filtered", "optimized"):
        assert ate[name].rmse < MAX_ATE, name
        assert ate[name].rmse < MAX_FRACTION_OF_ODOMETRY * ate["odometry"].rmse, name
