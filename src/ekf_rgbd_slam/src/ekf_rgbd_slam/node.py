"""ekf_rgbd_slam_node: the rospy bridge. Each scan callback reads: convert -> SlamPipeline -> publish.

A drop-in for slam_gmapping: same topics (scan, map, map_metadata, ~entropy), same dynamic_map service, same
map -> odom broadcast from its own thread every transform_publish_period, stamped now + tf_delay, and the same
parameter names where they apply. See README.md for every topic, service, frame and parameter.
"""

import contextlib
import os
import sys
import threading
import time
import traceback
import warnings

import rospkg
import rospy
import tf2_ros
from geometry_msgs.msg import PoseWithCovarianceStamped
from map_msgs.srv import SaveMap, SaveMapResponse
from nav_msgs.msg import MapMetaData, Odometry, Path
from nav_msgs.srv import GetMap, GetMapResponse, SetMap, SetMapResponse
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64
from std_srvs.srv import Empty, EmptyResponse
from visualization_msgs.msg import MarkerArray

import numpy as np

from ekf_rgbd_slam import conversions, mapfile, saveset
from ekf_rgbd_slam.config import load_config
from ekf_rgbd_slam.frontend import ScanFrontend
from ekf_rgbd_slam.ratelimit import RateLimitedLog, cause_of
from ekf_rgbd_slam.odometry_buffer import OdometryBuffer
from ekf_rgbd_slam.typed_config import ConfigError
from ekf_rgbd_slam.watchdog import StepWatchdog

WARN_PERIOD = 5.0  # [s] at most one message per problem kind per this period
SERVICE_LOCK_TIMEOUT = 2.0  # [s] a service waits this long for a running scan step, then fails with "busy"
BACKUP_STEM = "ekf_rgbd_slam_before_reset_"  # + wall time + counter: the map saved when time jumps back
TF_POLL_PERIOD = 0.0001  # [s] wall-clock polling while a scan waits for its transforms
# [s] Python's GIL hand-over period (default 5 ms). A thread that becomes ready (a scan arriving, a queued message to
# write) waits up to this long while another thread of the node runs Python code; 1 ms bounds that wait.
GIL_SWITCH_INTERVAL = 0.001


class OdometrySampleBuffer(tf2_ros.Buffer):
    """tf2_ros.Buffer that also hands every transform it takes to on_transform (the front end notes the stamps of
    the odometry samples, to tell an outage from samples that are merely interpolated between)."""

    def __init__(self, on_transform=None, **kwargs):
        super().__init__(**kwargs)
        self._on_transform = on_transform

    def set_transform(self, transform, authority):
        super().set_transform(transform, authority)
        if self._on_transform is not None:
            self._on_transform(transform)


class SlamNode:
    def __init__(self):
        try:
            self.config, ignored = load_config(rospy.get_param("~", {}))
        except ConfigError as err:
            rospy.logfatal("ekf_rgbd_slam: bad parameter: %s", err)
            raise SystemExit(2)
        if ignored:
            rospy.loginfo("ekf_rgbd_slam: GMapping parameters ignored (no meaning for an EKF): %s", ", ".join(ignored))
        c = self.config
        self.lock = threading.Lock()
        self.tf_buffer = OdometrySampleBuffer(self.note_transform, cache_time=rospy.Duration(60.0))
        self.tf_broadcaster = tf2_ros.TransformBroadcaster()
        self.odometry_buffer = OdometryBuffer() if c.input.odometry == "topic" else None
        self.warn = RateLimitedLog(lambda message: rospy.logwarn("ekf_rgbd_slam: " + message), WARN_PERIOD)
        rospy.on_shutdown(self.warn.flush)
        self.map_dir = c.output.map_dir or rospkg.get_ros_home()  # $ROS_HOME, default ~/.ros
        for line in saveset.recover(self.map_dir):
            rospy.logwarn("ekf_rgbd_slam: %s", line)
        # The back end's solves and grid renders, and the global search, run on worker threads (GIL released in
        # the C++ and NumPy), off the scan callback.
        try:
            self.frontend = ScanFrontend(
                c, self.tf_buffer, self.warn, self.odometry_buffer, on_time_jump=self.after_time_jump, background=True
            )
        except mapfile.MapFileError as err:
            rospy.logfatal("ekf_rgbd_slam: mode %s: %s", c.mode, err)
            raise SystemExit(2)
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.watchdog = StepWatchdog(c.input.step_budget, self.warn)
        self.pipeline = self.frontend.pipeline
        self.map_msg = None
        self.last_map_stamp = None
        self.last_marker_wall = self.last_path_wall = 0.0
        # ~path grows by one pose per scan (rebuilding it from the trajectory each period cost O(path) per publish).
        self.path = Path()
        self.path.header.frame_id = c.map_frame

        self.map_pub = rospy.Publisher("map", conversions.OccupancyGridNumpy, queue_size=1, latch=True)
        self.metadata_pub = rospy.Publisher("map_metadata", MapMetaData, queue_size=1, latch=True)
        # Latched, as GMapping's ~entropy.
        self.entropy_pubs = [
            rospy.Publisher("~entropy", Float64, queue_size=10, latch=True),
            rospy.Publisher("entropy", Float64, queue_size=10, latch=True),
        ]
        # The estimate is written to the socket by the scan callback itself (queue_size None: synchronous publish),
        # not by a queue thread that waits for the GIL while the callback goes on with the map, markers and path.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SyntaxWarning)  # rospy's advice to set queue_size; None is meant here
            self.pose_pub = rospy.Publisher("~pose", PoseWithCovarianceStamped, queue_size=None)
        self.processing_time_pub = rospy.Publisher("~processing_time", Float64, queue_size=10)
        self.path_pub = rospy.Publisher("~path", Path, queue_size=1, latch=True)
        self.marker_pub = rospy.Publisher("~markers", MarkerArray, queue_size=1)
        rospy.Service("dynamic_map", GetMap, self.handle_dynamic_map)
        rospy.Service("~save_map", SaveMap, self.handle_save_map)
        rospy.Service("~reset", Empty, self.handle_reset)
        rospy.Service("~set_pose", SetMap, self.handle_set_pose)
        rospy.Subscriber("initialpose", PoseWithCovarianceStamped, self.handle_initial_pose, queue_size=1)
        if self.odometry_buffer is not None:
            rospy.Subscriber("odom", Odometry, self.handle_odometry, queue_size=100)
        # queue_size=1: scans that arrive while one is processed are dropped, never queued up.
        if c.input.source == "depth":
            import message_filters
            from sensor_msgs.msg import CameraInfo, Image

            image_sub = message_filters.Subscriber(
                "depth/image", Image, queue_size=1, buff_size=1 << 24, tcp_nodelay=True
            )
            info_sub = message_filters.Subscriber("depth/camera_info", CameraInfo, queue_size=1)
            self.depth_sync = message_filters.TimeSynchronizer([image_sub, info_sub], 5)
            self.depth_sync.registerCallback(self.handle_depth)
            inputs = "depth images on %s" % rospy.resolve_name("depth/image")
        elif c.input.source == "points":
            from sensor_msgs.msg import PointCloud2

            # 640x480 x 16 bytes = 4.9 MB per cloud: the receive buffer holds more than one
            rospy.Subscriber(
                "depth/points", PointCloud2, self.handle_points, queue_size=1, buff_size=1 << 25, tcp_nodelay=True
            )
            inputs = "point clouds on %s" % rospy.resolve_name("depth/points")
        else:
            rospy.Subscriber("scan", LaserScan, self.handle_scan, queue_size=1, buff_size=1 << 24, tcp_nodelay=True)
            inputs = "scans on %s" % rospy.resolve_name("scan")
        if c.transform_publish_period > 0.0:
            threading.Thread(target=self.publish_transform_loop, name="map_to_odom", daemon=True).start()
        if c.mode != "mapping":
            rospy.loginfo(
                "ekf_rgbd_slam: mode %s on %s (%d landmarks), robot at (%.2f, %.2f, %.2f) until ~set_pose "
                "or /initialpose",
                c.mode,
                self.pipeline.saved_map.path,
                self.pipeline.slam.num_features,
                *c.map.initial_pose,
            )
            self.publish_map(rospy.Time.now())  # the loaded map, latched, before any scan
        rospy.loginfo(
            "ekf_rgbd_slam: waiting for %s (frames %s -> %s -> %s, odometry from %s)",
            inputs,
            c.map_frame,
            c.odom_frame,
            c.base_frame,
            c.input.odometry,
        )

    # -- inputs ----------------------------------------------------------------------------------------------------
    def handle_odometry(self, msg):
        self.odometry_buffer.add(msg.header.stamp.to_sec(), conversions.pose2_from_pose(msg.pose.pose))

    def note_transform(self, transform):
        frontend = getattr(self, "frontend", None)  # tf may arrive before the front end exists
        if frontend is not None:
            frontend.note_transforms((transform,))

    def wait_for_tf(self, sensor_frame, stamp):
        """Give late tf a moment (GMapping's MessageFilter waits too); the front-end then names what is missing.

        The timeout is in ROS time (bag time under /use_sim_time), but the polling sleeps on the wall clock:
        tf2_ros's own wait sleeps in ROS time, which under sim time only wakes with the next /clock message and
        so added up to a clock period of latency to every scan. A stopped clock (paused bag) ends the wait after
        tf_timeout + 1 s of wall time."""
        c = self.config
        needed = [(c.base_frame, sensor_frame)]
        if self.odometry_buffer is None:
            needed.append((c.odom_frame, c.base_frame))
        deadline = rospy.Time.now() + rospy.Duration(c.input.tf_timeout)
        wall_deadline = time.monotonic() + c.input.tf_timeout + 1.0
        while not all(self.tf_buffer.can_transform_core(target, source, stamp)[0] for target, source in needed):
            if rospy.Time.now() >= deadline or time.monotonic() >= wall_deadline or rospy.is_shutdown():
                return
            time.sleep(TF_POLL_PERIOD)

    def handle_scan(self, msg):
        self.guarded_step(msg.header, lambda: self.frontend.process(msg, defer=True), len(msg.ranges))

    def handle_depth(self, image_msg, info_msg):
        self.guarded_step(
            image_msg.header,
            lambda: self.frontend.process_depth(image_msg, info_msg, defer=True),
            image_msg.width * image_msg.height,
        )

    def handle_points(self, msg):
        self.guarded_step(msg.header, lambda: self.frontend.process_points(msg, defer=True), msg.width * msg.height)

    def guarded_step(self, header, process, size):
        """One input: tf wait, the pipeline, publishing, each timed for the watchdog. An unexpected exception is one
        rate-limited warning per cause (with its traceback the first time), not a traceback per message."""
        step = self.watchdog.start(header.stamp.to_sec(), size)
        try:
            with step.phase("tf wait"):
                self.wait_for_tf(header.frame_id, header.stamp)
            with step.phase("waiting for the previous step"):
                self.lock.acquire()
            try:
                with step.phase("filter"):
                    result = process()
                if result is not None and result.status == "processed":
                    self.publish_outputs(header.stamp, result, step)
            finally:
                self.lock.release()
        except Exception as err:  # noqa: B902 (the callback must survive anything; the cause is reported)
            cause = "callback: %s: %s" % (type(err).__name__, cause_of(err))
            first = cause not in self.warn.counts
            self.warn(
                cause,
                "input at %.3f failed: %s: %s%s"
                % (header.stamp.to_sec(), type(err).__name__, err, "\n" + traceback.format_exc() if first else ""),
            )
        finally:
            self.watchdog.finish(step, "features %d, grid %s" % (self.pipeline.slam.num_features, self.grid_size()))

    def grid_size(self):
        grid = self.pipeline.grid
        return "none" if grid is None else "%d x %d cells" % grid.info[:2]

    def after_time_jump(self, stamp):
        """A bag restarted or looped: keep what was mapped (saved to files), then start afresh."""
        if self.config.output.max_backups == 0:
            saved = "not saved (output/max_backups = 0)"
        else:
            prefix = self.backup_prefix()
            try:
                self.save_files(prefix)
                saved = "saved to %s.pgm/.yaml/.ekf.npz" % prefix
                self.prune_backups()
            except (OSError, ValueError) as err:
                saved = "not saved (%s)" % err
        rospy.logwarn(
            "ekf_rgbd_slam: time moved backwards (scan at %.3f, previous %.3f): the map so far is %s; "
            "filter, map and tf buffer reset" % (stamp, self.pipeline.last_stamp, saved)
        )
        self.tf_buffer.clear()
        self.frontend.odometry_samples.clear()  # (the odometry buffer itself with odometry from a topic)
        self.map_msg = None
        self.last_map_stamp = None
        del self.path.poses[:]

    def backup_prefix(self):
        """A fresh name per jump (wall time, then a counter): each backup is kept, not overwritten."""
        stem = os.path.join(self.map_dir, BACKUP_STEM + time.strftime("%Y%m%dT%H%M%S"))
        n = 0
        while os.path.exists("%s_%03d%s" % (stem, n, saveset.MANIFEST_SUFFIX)):
            n += 1
        return "%s_%03d" % (stem, n)

    def prune_backups(self):
        saveset.keep_newest(os.path.join(self.map_dir, BACKUP_STEM), self.config.output.max_backups)

    # -- outputs ---------------------------------------------------------------------------------------------------
    def publish_outputs(self, stamp, result, step):
        c = self.config
        slam = self.pipeline.slam
        # The estimate first: it is what the latency is about (map -> odom is already updated under the lock). The
        # step was deferred after the EKF's mean update; its covariance update, map management and grid come after.
        # While the global search looks for the robot there is no pose on the map: ~pose and ~path wait, map -> odom
        # is held (identity before the robot was ever found), and a rate-limited warning says so.
        searching = self.pipeline.searching
        if searching:
            self.warn("searching", self.searching_status())
        else:
            self.pose_pub.publish(
                conversions.pose_with_covariance_msg(result.pose, slam.pose_covariance, c.map_frame, stamp)
            )
        finish_start = time.perf_counter()
        with step.phase("map update (EKF covariance, grid)"):
            finished = self.pipeline.finish_step()
        result = result._replace(
            observation=finished.observation, seconds=result.seconds + time.perf_counter() - finish_start
        )
        while self.pipeline.mode_events:
            rospy.loginfo("ekf_rgbd_slam: %s" % self.pipeline.mode_events.popleft()[1])
        while self.pipeline.backend_events:
            rospy.loginfo("ekf_rgbd_slam: %s" % self.pipeline.backend_events.popleft()[1])
        while self.pipeline.backend_errors:
            self.warn("backend", self.pipeline.backend_errors.popleft())
        entropy = Float64(slam.entropy)
        for pub in self.entropy_pubs:
            pub.publish(entropy)
        self.processing_time_pub.publish(Float64(result.seconds))
        if self.last_map_stamp is None or (stamp - self.last_map_stamp).to_sec() >= c.map_update_interval:
            with step.phase("map publishing"):
                self.publish_map(stamp)
        wall = rospy.get_time()
        if c.output.marker_publish_period > 0 and abs(wall - self.last_marker_wall) >= c.output.marker_publish_period:
            self.last_marker_wall = wall
            self.marker_pub.publish(
                conversions.slam_markers(
                    slam.map_features(),
                    slam.tentative_features(),
                    result.lines,
                    result.pose,
                    slam.pose_covariance,
                    c.map_frame,
                    c.base_frame,
                    stamp,
                )
            )
        if not searching:
            self.path.poses.append(conversions.pose_stamped_msg(result.pose, c.map_frame, stamp))
        if len(self.path.poses) > c.output.path_max_poses:
            del self.path.poses[: len(self.path.poses) - c.output.path_max_poses]
        if c.output.path_publish_period > 0 and abs(wall - self.last_path_wall) >= c.output.path_publish_period:
            self.last_path_wall = wall
            self.path.header.stamp = stamp
            self.path_pub.publish(self.path)

    def searching_status(self):
        p = self.pipeline
        last = p.last_search
        return (
            "searching for the robot on the map (global search%s): ~pose not published, map -> odom held; %d "
            "searches so far%s"
            % (
                " after a loss" if p.tracking_while_searching else "",
                p.searches,
                ", the last: score %.2f, evidence %.1f over %d scans" % (last.score, last.evidence, last.window_scans)
                if last is not None
                else "",
            )
        )

    def publish_map(self, stamp):
        occupancy = self.pipeline.occupancy()
        if occupancy is None:
            return
        data, info = occupancy
        self.map_msg = conversions.occupancy_grid_msg(data, info, self.config.map_frame, stamp)
        self.map_pub.publish(self.map_msg)
        self.metadata_pub.publish(self.map_msg.info)
        self.last_map_stamp = stamp

    def publish_transform_loop(self):
        c = self.config
        rate_period = rospy.Duration(c.transform_publish_period)
        while not rospy.is_shutdown():
            # No lock: the pipeline replaces map_to_odom whole, and tf must go on during a long scan step.
            map_to_odom = self.pipeline.map_to_odom.copy()
            now = rospy.Time.now()
            if not now.is_zero():  # sim time before the first /clock
                self.tf_broadcaster.sendTransform(
                    conversions.transform_msg(
                        c.map_frame, c.odom_frame, map_to_odom, now + rospy.Duration(c.effective_tf_delay)
                    )
                )
            try:
                rospy.sleep(rate_period)
            except rospy.exceptions.ROSTimeMovedBackwardsException:
                rospy.logwarn_throttle(WARN_PERIOD, "ekf_rgbd_slam: ROS time moved backwards (bag restarted?)")
            except rospy.exceptions.ROSInterruptException:
                return

    # -- services --------------------------------------------------------------------------------------------------
    def handle_dynamic_map(self, _request):
        map_msg = self.map_msg  # the last published map answers at once, even while a scan step runs
        if map_msg is not None:
            return conversions.GetMapResponseNumpy(map_msg)
        with self.locked("dynamic_map"):
            if self.map_msg is None:
                self.publish_map(rospy.Time.now())
            if self.map_msg is None:
                raise rospy.ServiceException("no map yet: no scan has been processed")
            return conversions.GetMapResponseNumpy(self.map_msg)

    @contextlib.contextmanager
    def locked(self, service):
        """The pipeline's lock for a service; a step that holds it too long makes the service fail, not hang."""
        if not self.lock.acquire(timeout=SERVICE_LOCK_TIMEOUT):
            raise rospy.ServiceException(
                "%s: busy, a scan step has been running for %.1f s" % (service, self.watchdog.running_seconds())
            )
        try:
            yield
        finally:
            self.lock.release()

    def handle_save_map(self, request):
        try:
            prefix = save_path(
                request.filename.data or self.config.output.map_file_prefix,
                self.map_dir,
                self.config.output.allow_absolute_paths,
            )
        except ValueError as err:
            raise rospy.ServiceException("~save_map: %s" % err)
        with self.locked("~save_map"):
            try:
                written = self.save_files(prefix)
            except (OSError, ValueError) as err:
                raise rospy.ServiceException("could not save the map to %s: %s" % (prefix, err))
        rospy.loginfo("ekf_rgbd_slam: map saved: %s", ", ".join(written))
        return SaveMapResponse()

    def save_files(self, prefix):
        """PREFIX.pgm, .yaml, .slam.npz (+ .manifest.json) as one set (mapfile.py): a kill leaves the old set or
        the new one."""
        arrays = self.pipeline.map_arrays()
        if arrays is None:
            raise ValueError("no map yet: no scan has been processed")
        return mapfile.save(prefix, arrays, self.pipeline.occupancy())

    def set_pose(self, msg, where):
        """The robot at msg's pose (PoseWithCovarianceStamped in map_frame); its x, y, yaw covariance when given,
        else map/initial_sigma_*. Returns the error message, or None."""
        if msg.header.frame_id.lstrip("/") != self.config.map_frame:
            return "%s: the pose must be in %s, not %r" % (where, self.config.map_frame, msg.header.frame_id)
        pose = conversions.pose2_from_pose(msg.pose.pose)
        full = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        covariance = full[np.ix_([0, 1, 5], [0, 1, 5])]
        try:
            with self.locked(where):
                self.pipeline.set_pose(pose, covariance if np.any(covariance) else None)
        except (ValueError, rospy.ServiceException) as err:
            return "%s: %s" % (where, err)
        rospy.loginfo("ekf_rgbd_slam: %s: robot at (%.3f, %.3f, %.3f) from the next scan", where, *pose)
        return None

    def handle_set_pose(self, request):
        if request.map.data or request.map.info.width:
            return SetMapResponse(success=False)  # the map is the loaded one; only initial_pose is read
        error = self.set_pose(request.initial_pose, "~set_pose")
        if error is not None:
            self.warn("set_pose", error)
        return SetMapResponse(success=error is None)

    def handle_initial_pose(self, msg):
        error = self.set_pose(msg, "/initialpose")
        if error is not None:
            self.warn("initialpose", error)

    def handle_reset(self, _request):
        with self.locked("~reset"):
            self.pipeline.reset()
            self.map_msg = None
            self.last_map_stamp = None
            del self.path.poses[:]
        rospy.loginfo("ekf_rgbd_slam: reset on request")
        return EmptyResponse()


def save_path(name, map_dir, allow_absolute):
    """Where ~save_map writes `name`: under map_dir; absolute only when allowed; no `..`; the folder must exist."""
    if "\0" in name:
        raise ValueError("file name contains a NUL byte")
    if os.pardir in name.replace("\\", "/").split("/"):
        raise ValueError("%r: '..' is not allowed in a map name" % name)
    if os.path.isabs(name) and not allow_absolute:
        raise ValueError(
            "%r: absolute paths are refused (set output/allow_absolute_paths to allow them); relative "
            "names go under output/map_dir = %s" % (name, map_dir)
        )
    prefix = os.path.normpath(os.path.join(map_dir, name))
    folder = os.path.dirname(prefix)
    if not os.path.isdir(folder):
        raise ValueError("folder %s does not exist (it is not created)" % folder)
    if not os.path.basename(prefix):
        raise ValueError("%r names a folder, not a map" % name)
    return prefix


def main():
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    rospy.init_node("ekf_rgbd_slam")
    SlamNode()
    rospy.spin()
