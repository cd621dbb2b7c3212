"""Scan messages + tf -> SlamPipeline: the part of the node that the offline runner shares.

Both the rospy node and the offline bag runner hand this class the same genpy messages (the runner deserializes
the bag's raw bytes with the ROS message classes) and a tf2 BufferCore (tf2_ros.Buffer online, a plain
tf2.BufferCore filled from the bag offline), so on the same bag they compute the same trajectory.
"""

import time

import numpy as np
import tf2_py as tf2
from slam_core.depth import DepthToScan

from ekf_rgbd_slam import conversions
from ekf_rgbd_slam.odometry_buffer import SampleTimes
from ekf_rgbd_slam.pipeline import ScanInput, SensorMount, SlamPipeline
from ekf_rgbd_slam.ratelimit import cause_of

# [s] (sensor time) a longer gap between scans is reported: the sensor, its driver or the network stopped for a while.
SCAN_GAP_WARN = 2.0
TF_ERRORS = (tf2.LookupException, tf2.ConnectivityException, tf2.ExtrapolationException, tf2.InvalidArgumentException)


class ScanFrontend:
    """Look up odometry and the sensor mount for each LaserScan (or depth image, or point cloud: turned into a scan
    first), check it, and run the pipeline."""

    def __init__(self, config, tf_core, warn, odometry_buffer=None, on_time_jump=None, background=False):
        self.config = config
        self.pipeline = SlamPipeline(config, notice=warn, background=background)
        self.depth = DepthToScan(config.depth) if config.input.source in ("depth", "points") else None
        self.tf = tf_core
        self.warn = warn
        self.odometry_buffer = odometry_buffer
        # The stamps of the odometry samples: the odometry buffer's own (topic), or fed from tf (note_transforms).
        self.odometry_samples = odometry_buffer if odometry_buffer is not None else SampleTimes()
        self.on_time_jump = on_time_jump
        self.beam_count = None
        self.scan_frame = None

    def note_transforms(self, transforms):
        """geometry_msgs/TransformStamped taken into tf: the odometry samples among them (odom_frame -> child).
        Ignored with odometry from a topic, whose buffer holds its own samples."""
        if self.odometry_buffer is not None:
            return
        odom = self.config.odom_frame.lstrip("/")
        for t in transforms:
            if t.header.frame_id.lstrip("/") == odom:
                self.odometry_samples.add(t.header.stamp.to_sec())

    def odometry_at(self, stamp):
        """odom -> base pose at `stamp` (rospy/genpy Time), or None with a warning naming what is missing.

        A pose that would be interpolated across an outage of the odometry (samples further apart than
        input/max_odometry_gap around the scan) is refused: it would be a guess of the motion, not a measurement.
        The next scan inside measured odometry takes the whole motion since the last used scan, which odometry
        (cumulative) still has right."""
        c = self.config
        around = self.odometry_samples.bracket(stamp.to_sec())
        if around is not None and around[1] - around[0] > c.input.max_odometry_gap:
            self.warn(
                "odom_gap",
                "no odometry between %.3f and %.3f (%.1f s, input/max_odometry_gap = %g s): scan "
                "at %.3f skipped rather than placed by interpolating over the outage"
                % (around[0], around[1], around[1] - around[0], c.input.max_odometry_gap, stamp.to_sec()),
            )
            return None
        if self.odometry_buffer is not None:
            pose = self.odometry_buffer.interpolate(stamp.to_sec())
            if pose is None:
                self.warn(
                    "odom",
                    "no odometry message around scan time %.3f (%s)"
                    % (stamp.to_sec(), self.odometry_buffer.describe()),
                )
            return pose
        try:
            t = self.tf.lookup_transform_core(c.odom_frame, c.base_frame, stamp)
        except TF_ERRORS as err:
            self.warn(
                "tf_odom",
                "missing transform %s -> %s at scan time %.3f: %s" % (c.odom_frame, c.base_frame, stamp.to_sec(), err),
            )
            return None
        return conversions.pose2_from_transform(t.transform)

    def sensor_transform(self, frame, stamp, what):
        """base_frame <- the sensor's frame at `stamp` (geometry_msgs/Transform), or None with a warning."""
        try:
            return self.tf.lookup_transform_core(self.config.base_frame, frame, stamp).transform
        except TF_ERRORS as err:
            self.warn(
                "tf_mount",
                "missing transform %s -> %s (the %s's frame) at %.3f: %s"
                % (self.config.base_frame, frame or "''", what, stamp.to_sec(), err),
            )
            return None

    def mount_of(self, frame, stamp):
        c = self.config
        transform = self.sensor_transform(frame, stamp, "scan")
        if transform is None:
            return None
        mount, tilt = conversions.mount_from_transform(transform)
        if tilt > c.input.max_tilt:
            self.warn(
                "tilt",
                "scan frame %s is tilted %.1f deg from level; the scan is used as if it were "
                "horizontal" % (frame, np.degrees(tilt)),
            )
        return mount

    def check_scan(self, msg, scan):
        if self.beam_count is not None and len(scan.ranges) != self.beam_count:
            self.warn(
                "beams",
                "beam count changed from %d to %d; continuing with the new scans" % (self.beam_count, len(scan.ranges)),
            )
        self.beam_count = len(scan.ranges)
        if self.scan_frame is not None and msg.header.frame_id != self.scan_frame:
            self.warn("frame", "scan frame changed from %s to %s" % (self.scan_frame, msg.header.frame_id))
        self.scan_frame = msg.header.frame_id
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(scan.ranges) & (scan.ranges >= scan.range_min) & (scan.ranges <= scan.range_max)
        if not valid.any():
            self.warn(
                "no_valid",
                "scan at %.3f has no valid range (%d beams NaN, inf or outside [range_min, "
                "range_max]); used as no-returns" % (scan.stamp, len(scan.ranges)),
            )

    def process(self, msg, defer=False):
        """One sensor_msgs/LaserScan; returns the pipeline's StepResult, or None when it could not be used.
        defer: see SlamPipeline.process_scan."""
        scan = conversions.scan_from_msg(msg)
        self.check_scan(msg, scan)
        odom_pose = self.odometry_at(msg.header.stamp)
        if odom_pose is None:
            return None
        mount = self.mount_of(msg.header.frame_id, msg.header.stamp)
        if mount is None:
            return None
        return self._run(scan, odom_pose, mount, defer)

    def process_depth(self, image_msg, info_msg, defer=False):
        """A depth image (16UC1 [mm] or 32FC1 [m]) and its CameraInfo: turned into a planar scan in the robot
        frame by the core (height band, nearest return per bearing), then the same pipeline as a LaserScan."""
        try:
            depth = conversions.depth_image_to_array(image_msg)
            fx, fy, cx, cy = conversions.camera_intrinsics(info_msg)
        except ValueError as err:
            self.warn("depth_format", "depth image at %.3f rejected: %s" % (image_msg.header.stamp.to_sec(), err))
            return None
        return self._run_camera(
            image_msg.header,
            "depth image",
            "depth_rejected",
            lambda pose: self.depth.from_depth_image(depth, fx, fy, cx, cy, pose),
            "",
            defer,
        )

    def process_points(self, cloud_msg, defer=False):
        """A sensor_msgs/PointCloud2 (x, y, z FLOAT32 in the camera's optical frame, organized or not): binned by
        the core into the scan of `points/` (height band and ranges of `depth/`), then the same pipeline as a
        LaserScan."""
        try:
            points = conversions.cloud_points(cloud_msg)
        except ValueError as err:
            self.warn("points_format", "point cloud at %.3f rejected: %s" % (cloud_msg.header.stamp.to_sec(), err))
            return None
        p = self.config.points
        finite = int(np.count_nonzero(np.isfinite(points).all(axis=1)))
        return self._run_camera(
            cloud_msg.header,
            "point cloud",
            "points_rejected",
            lambda pose: self.depth.from_points(points, pose, p.angle_min, p.angle_max, p.num_bins),
            " (%d of %d points finite)" % (finite, len(points)),
            defer,
        )

    def _run_camera(self, header, what, rejected, to_scan, detail, defer):
        """The depth camera inputs: odometry and the camera pose at the stamp, to_scan(camera pose 4x4) -> the
        core's VirtualScan, then the pipeline. detail: said when the scan has no return."""
        stamp = header.stamp
        odom_pose = self.odometry_at(stamp)
        if odom_pose is None:
            return None
        transform = self.sensor_transform(header.frame_id, stamp, what)
        if transform is None:
            return None
        t0 = time.perf_counter()
        try:
            virtual = to_scan(conversions.transform_matrix(transform))
        except ValueError as err:
            self.warn(rejected, "%s at %.3f in frame %s rejected: %s" % (what, stamp.to_sec(), header.frame_id, err))
            return None
        convert_seconds = time.perf_counter() - t0
        if not np.isfinite(virtual.ranges).any():
            d = self.config.depth
            self.warn(
                "no_valid",
                "%s at %.3f has no return between %g and %g m above the floor and %g to %g m away%s;"
                " used as no-returns"
                % (what, stamp.to_sec(), d.min_height, d.max_height, d.range_min, d.range_max, detail),
            )
        scan = ScanInput(
            stamp.to_sec(),
            virtual.ranges,
            virtual.angle_min,
            virtual.angle_increment,
            virtual.range_min,
            virtual.range_max,
        )
        result = self._run(
            scan, odom_pose, SensorMount(virtual.mount[0], virtual.mount[1], virtual.mount[2], False), defer
        )
        # ~processing_time of a depth frame includes its conversion to a scan
        return result if result is None else result._replace(seconds=result.seconds + convert_seconds)

    def _run(self, scan, odom_pose, mount, defer=False):
        last = self.pipeline.last_stamp
        if last is not None and scan.stamp - last > SCAN_GAP_WARN:
            self.warn(
                "gap",
                "no scan for %.1f s (%.3f to %.3f): sensor, driver or network outage? Mapping goes on, "
                "odometry bridges the gap" % (scan.stamp - last, last, scan.stamp),
            )
        try:
            result = self.pipeline.process_scan(scan, odom_pose, mount, defer)
            if result.status == "time_jump":
                if self.on_time_jump is not None:
                    self.on_time_jump(scan.stamp)
                self.pipeline.reset()
                result = self.pipeline.process_scan(scan, odom_pose, mount, defer)
        except ValueError as err:
            self.warn("rejected: " + cause_of(err), "scan at %.3f rejected: %s" % (scan.stamp, err))
            return None
        if result.status == "out_of_order":
            self.warn("order", "scan at %.3f is not newer than the previous one; dropped" % scan.stamp)
        return result
