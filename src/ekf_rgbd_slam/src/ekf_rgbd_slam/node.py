"""ekf_rgbd_slam_node: the rospy bridge. Each scan callback reads: convert -> SlamPipeline -> publish.

A drop-in for slam_gmapping: same topics (scan, map, map_metadata, ~entropy), same dynamic_map service, same
map -> odom broadcast from its own thread every transform_publish_period, stamped now + tf_delay, and the same
parameter names where they apply. See README.md for every topic, service, frame and parameter.
"""
import os
import sys
import threading
import time
import warnings

import rospy
import tf2_ros
from geometry_msgs.msg import PoseWithCovarianceStamped
from map_msgs.srv import SaveMap, SaveMapResponse
from nav_msgs.msg import MapMetaData, Odometry, Path
from nav_msgs.srv import GetMap, GetMapResponse
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64
from std_srvs.srv import Empty, EmptyResponse
from visualization_msgs.msg import MarkerArray

from ekf_rgbd_slam import conversions, mapio
from ekf_rgbd_slam.config import load_config
from ekf_rgbd_slam.frontend import RateLimitedLog, ScanFrontend
from ekf_rgbd_slam.odometry_buffer import OdometryBuffer
from ekf_rgbd_slam.typed_config import ConfigError

WARN_PERIOD = 5.0  # [s] at most one message per problem kind per this period
TF_POLL_PERIOD = 0.0001  # [s] wall-clock polling while a scan waits for its transforms
# [s] Python's GIL hand-over period (default 5 ms). A thread that becomes ready (a scan arriving, a queued message to
# write) waits up to this long while another thread of the node runs Python code; 1 ms bounds that wait.
GIL_SWITCH_INTERVAL = 0.001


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
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(60.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.tf_broadcaster = tf2_ros.TransformBroadcaster()
        self.odometry_buffer = OdometryBuffer() if c.input.odometry == "topic" else None
        warn = RateLimitedLog(lambda message: rospy.logwarn("ekf_rgbd_slam: " + message), WARN_PERIOD)
        self.warn = warn
        # The back end's solves and grid renders run on a worker thread (GIL released), off the scan callback.
        self.frontend = ScanFrontend(c, self.tf_buffer, warn, self.odometry_buffer, on_time_jump=self.after_time_jump,
                                     background=True)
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
        self.entropy_pubs = [rospy.Publisher("~entropy", Float64, queue_size=10, latch=True),
                             rospy.Publisher("entropy", Float64, queue_size=10, latch=True)]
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
        if self.odometry_buffer is not None:
            rospy.Subscriber("odom", Odometry, self.handle_odometry, queue_size=100)
        # queue_size=1: scans that arrive while one is processed are dropped, never queued up.
        if c.input.source == "depth":
            import message_filters
            from sensor_msgs.msg import CameraInfo, Image
            image_sub = message_filters.Subscriber("depth/image", Image, queue_size=1, buff_size=1 << 24,
                                                   tcp_nodelay=True)
            info_sub = message_filters.Subscriber("depth/camera_info", CameraInfo, queue_size=1)
            self.depth_sync = message_filters.TimeSynchronizer([image_sub, info_sub], 5)
            self.depth_sync.registerCallback(self.handle_depth)
        else:
            rospy.Subscriber("scan", LaserScan, self.handle_scan, queue_size=1, buff_size=1 << 24, tcp_nodelay=True)
        if c.transform_publish_period > 0.0:
            threading.Thread(target=self.publish_transform_loop, name="map_to_odom", daemon=True).start()
        rospy.loginfo("ekf_rgbd_slam: waiting for scans on %s (frames %s -> %s -> %s, odometry from %s)",
                      rospy.resolve_name("scan"), c.map_frame, c.odom_frame, c.base_frame, c.input.odometry)

    # -- inputs ----------------------------------------------------------------------------------------------------
    def handle_odometry(self, msg):
        self.odometry_buffer.add(msg.header.stamp.to_sec(), conversions.pose2_from_pose(msg.pose.pose))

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
        self.wait_for_tf(msg.header.frame_id, msg.header.stamp)
        with self.lock:
            result = self.frontend.process(msg, defer=True)
            if result is not None and result.status == "processed":
                self.publish_outputs(msg.header.stamp, result)

    def handle_depth(self, image_msg, info_msg):
        self.wait_for_tf(image_msg.header.frame_id, image_msg.header.stamp)
        with self.lock:
            result = self.frontend.process_depth(image_msg, info_msg, defer=True)
            if result is not None and result.status == "processed":
                self.publish_outputs(image_msg.header.stamp, result)

    def after_time_jump(self, stamp):
        """A bag restarted or looped: keep what was mapped (saved to files), then start afresh."""
        prefix = self.backup_prefix()
        try:
            self.save_files(prefix)
            saved = "saved to %s.pgm/.yaml/.ekf.npz" % prefix
        except (OSError, ValueError) as err:
            saved = "not saved (%s)" % err
        rospy.logwarn("ekf_rgbd_slam: time moved backwards (scan at %.3f, previous %.3f): the map so far is %s; "
                      "filter, map and tf buffer reset" % (stamp, self.pipeline.last_stamp, saved))
        self.tf_buffer.clear()
        if self.odometry_buffer is not None:
            self.odometry_buffer.clear()
        self.map_msg = None
        self.last_map_stamp = None
        del self.path.poses[:]

    def backup_prefix(self):
        return os.path.join(ros_home(), "ekf_rgbd_slam_before_reset")

    # -- outputs ---------------------------------------------------------------------------------------------------
    def publish_outputs(self, stamp, result):
        c = self.config
        slam = self.pipeline.slam
        # The estimate first: it is what the latency is about (map -> odom is already updated under the lock). The
        # step was deferred after the EKF's mean update; its covariance update, map management and grid come after.
        self.pose_pub.publish(conversions.pose_with_covariance_msg(result.pose, slam.pose_covariance, c.map_frame,
                                                                   stamp))
        finish_start = time.perf_counter()
        finished = self.pipeline.finish_step()
        result = result._replace(observation=finished.observation,
                                 seconds=result.seconds + time.perf_counter() - finish_start)
        while self.pipeline.backend_events:
            rospy.loginfo("ekf_rgbd_slam: %s" % self.pipeline.backend_events.popleft()[1])
        while self.pipeline.backend_errors:
            self.warn("backend", self.pipeline.backend_errors.popleft())
        entropy = Float64(slam.entropy)
        for pub in self.entropy_pubs:
            pub.publish(entropy)
        self.processing_time_pub.publish(Float64(result.seconds))
        if self.last_map_stamp is None or (stamp - self.last_map_stamp).to_sec() >= c.map_update_interval:
            self.publish_map(stamp)
        wall = rospy.get_time()
        if c.output.marker_publish_period > 0 and abs(wall - self.last_marker_wall) >= c.output.marker_publish_period:
            self.last_marker_wall = wall
            self.marker_pub.publish(conversions.slam_markers(
                slam.features(), slam.tentative_features(), result.lines, result.pose, slam.pose_covariance,
                c.map_frame, c.base_frame, stamp))
        self.path.poses.append(conversions.pose_stamped_msg(result.pose, c.map_frame, stamp))
        if len(self.path.poses) > c.output.path_max_poses:
            del self.path.poses[:len(self.path.poses) - c.output.path_max_poses]
        if c.output.path_publish_period > 0 and abs(wall - self.last_path_wall) >= c.output.path_publish_period:
            self.last_path_wall = wall
            self.path.header.stamp = stamp
            self.path_pub.publish(self.path)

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
            with self.lock:
                map_to_odom = self.pipeline.map_to_odom.copy()
            now = rospy.Time.now()
            if not now.is_zero():  # sim time before the first /clock
                self.tf_broadcaster.sendTransform(conversions.transform_msg(
                    c.map_frame, c.odom_frame, map_to_odom, now + rospy.Duration(c.effective_tf_delay)))
            try:
                rospy.sleep(rate_period)
            except rospy.exceptions.ROSTimeMovedBackwardsException:
                rospy.logwarn_throttle(WARN_PERIOD, "ekf_rgbd_slam: ROS time moved backwards (bag restarted?)")
            except rospy.exceptions.ROSInterruptException:
                return

    # -- services --------------------------------------------------------------------------------------------------
    def handle_dynamic_map(self, _request):
        with self.lock:
            if self.map_msg is None:
                self.publish_map(rospy.Time.now())
            if self.map_msg is None:
                raise rospy.ServiceException("no map yet: no scan has been processed")
            return GetMapResponse(self.map_msg)

    def handle_save_map(self, request):
        prefix = request.filename.data or self.config.output.map_file_prefix
        if not os.path.isabs(prefix):
            prefix = os.path.join(ros_home(), prefix)
        with self.lock:
            try:
                written = self.save_files(prefix)
            except (OSError, ValueError) as err:
                raise rospy.ServiceException("could not save the map to %s: %s" % (prefix, err))
        rospy.loginfo("ekf_rgbd_slam: map saved: %s", ", ".join(written))
        return SaveMapResponse()

    def save_files(self, prefix):
        occupancy = self.pipeline.occupancy()
        if occupancy is None:
            raise ValueError("no map yet: no scan has been processed")
        data, info = occupancy
        written = list(mapio.save_map(prefix, data, info.width, info.height, info.resolution, info.origin_x,
                                      info.origin_y))
        self.pipeline.slam.save(prefix + ".ekf.npz")
        written.append(prefix + ".ekf.npz")
        return written

    def handle_reset(self, _request):
        with self.lock:
            self.pipeline.reset()
            self.map_msg = None
            self.last_map_stamp = None
            del self.path.poses[:]
        rospy.loginfo("ekf_rgbd_slam: reset on request")
        return EmptyResponse()


def ros_home():
    """Where ROS keeps per-user files ($ROS_HOME, default ~/.ros): relative map paths go there."""
    return os.environ.get("ROS_HOME", os.path.expanduser("~/.ros"))


def main():
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    rospy.init_node("ekf_rgbd_slam")
    SlamNode()
    rospy.spin()
