"""Planar trajectories and the TUM text format (`timestamp x y z qx qy qz qw`, one pose per line, `#` comments).

A Trajectory2D keeps the poses in the order given (path order), not sorted by time: real logs (the Intel CARMEN log)
have stamps that run backwards, and scoring looks poses up by nearest stamp, never by position in a sorted list.
Only yaw is kept: reading a pose with roll or pitch (|qx|, |qy| > 1e-3 after normalizing) is an error.
"""

import dataclasses
import math

import numpy as np

from ekf_rgbd_slam.mapio import atomic_path
from ekf_rgbd_slam.yaw_quaternion import quaternion_from_yaw, yaw_from_quaternion


class TumFormatError(ValueError):
    """A TUM line that does not parse; the message names the file and the line number."""


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory2D:
    stamps: np.ndarray  # [s] (N,) float64, in path order
    poses: np.ndarray  # (N, 3) x [m], y [m], theta [rad]

    def __post_init__(self):
        stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 3)
        if len(stamps) != len(poses):
            raise ValueError("%d stamps but %d poses" % (len(stamps), len(poses)))
        object.__setattr__(self, "stamps", stamps)
        object.__setattr__(self, "poses", poses)

    def __len__(self):
        return len(self.stamps)


def read_tum(path):
    """Read a TUM file into a Trajectory2D (z dropped, yaw from the quaternion)."""
    stamps, poses = [], []
    with open(path, "r") as f:
        for line_no, line in enumerate(f, start=1):
            tok = line.split()
            if not tok or tok[0].startswith("#"):
                continue
            if len(tok) != 8:
                raise TumFormatError(
                    "%s:%d: expected 8 fields 'timestamp x y z qx qy qz qw', got %d" % (path, line_no, len(tok))
                )
            try:
                t, x, y, _z, qx, qy, qz, qw = (float(v) for v in tok)
            except ValueError:
                raise TumFormatError("%s:%d: not a number in %r" % (path, line_no, line.strip())) from None
            norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            if not norm > 0.0 or not all(math.isfinite(v) for v in (t, x, y)):
                raise TumFormatError("%s:%d: invalid pose %r" % (path, line_no, line.strip()))
            qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
            if abs(qx) > 1e-3 or abs(qy) > 1e-3:
                raise TumFormatError("%s:%d: rotation is not about z only (qx=%g qy=%g)" % (path, line_no, qx, qy))
            stamps.append(t)
            poses.append((x, y, yaw_from_quaternion(qx, qy, qz, qw)))
    return Trajectory2D(np.array(stamps), np.array(poses).reshape(-1, 3))


def write_tum(path, traj, header=None):
    """Write traj as TUM (z = 0; stamps and positions to the microsecond and micrometre), atomically; `header`
    lines are written as `# ` comments."""
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            f.write("".join("# %s\n" % h for h in (header or "").splitlines()))
            lines = []
            for t, (x, y, th) in zip(traj.stamps, traj.poses):
                _qx, _qy, qz, qw = quaternion_from_yaw(th)
                lines.append("%.6f %.6f %.6f 0 0 0 %.9f %.9f\n" % (t, x, y, qz, qw))
                if len(lines) == 4096:  # in blocks: a 200 000-pose trajectory's text is not held whole
                    f.write("".join(lines))
                    lines = []
            f.write("".join(lines))


def to_evo(traj):
    """The trajectory as an evo PoseTrajectory3D (z = 0), same order."""
    from evo.core.trajectory import PoseTrajectory3D

    n = len(traj)
    xyz = np.column_stack([traj.poses[:, 0], traj.poses[:, 1], np.zeros(n)])
    qx, qy, qz, qw = quaternion_from_yaw(traj.poses[:, 2])
    wxyz = np.column_stack([qw, qx, qy, qz])
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=wxyz, timestamps=traj.stamps.copy())
