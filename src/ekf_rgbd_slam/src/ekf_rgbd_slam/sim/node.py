"""rospy bridge of the simulator: publishes sim time and the robot's sensor streams.

Published: /clock (rosgraph_msgs/Clock; set /use_sim_time true for the other nodes), `odom` (nav_msgs/Odometry,
odom -> base_footprint, every step), tf odom -> base_footprint, static tf base_footprint -> base_link -> sensor
frame, `scan` (sensor_msgs/LaserScan at the sensor rate), `ground_truth` (nav_msgs/Odometry of the TRUE pose in
`map` = the start pose's frame; not on tf), `~done` (std_msgs/Bool, latched, true once the route/duration ends).
With depth_camera.enabled: `camera/depth/image_raw` (sensor_msgs/Image 16UC1 [mm], 0 = no return, like a Kinect's
openni driver) and `camera/depth/camera_info` (K, P, plumb_bob with zero distortion) with identical stamps, and
static tf base_link -> camera frame -> camera_depth_optical_frame (REP 103 optical rotation); with
depth_camera.points also (or instead, without depth_camera.images) `camera/depth/points` (sensor_msgs/PointCloud2 of
the same frames, organized, x y z float32 in the optical frame, as depth_image_proc's point_cloud_xyz makes it).
Subscribed: `cmd_vel` (geometry_msgs/Twist): the first one switches the route off for good.
Private params: ~config (sim YAML path; default config/sim_<~sensor>.yaml), ~sensor (kinect | kinect_depth |
kinect_points | lds | lidar270 | sick_lms),
~world, ~seed, ~use_route, ~laps, ~duration (override the YAML), ~speed (real-time factor, 0 = as fast as
possible: only for consumers that keep up), ~exit_when_done (shut down when done; else keep running standing still).
"""

import threading
import time

import rospy
import tf2_ros
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, LaserScan, PointCloud2
from std_msgs.msg import Bool

from ekf_rgbd_slam import conversions
from ekf_rgbd_slam.conversions import laser_scan_msg, odometry_msg, time_from_ns, transform_msg
from ekf_rgbd_slam.typed_config import from_dict, merge, to_dict

from .sensors import POINT_FIELDS, POINT_STEP, depth_points, depth_to_mm
from .simulator import (
    BASE_FRAME,
    MAP_FRAME,
    ODOM_FRAME,
    SimConfig,
    Simulator,
    load_sim_config,
    stamp_ns,
    static_transform_specs,
)

OVERRIDABLE = ("world", "seed", "use_route", "laps", "duration")


def static_transform_msgs(stamp, config):
    """The simulator's static transforms (simulator.static_transform_specs) as TransformStamped."""
    return [
        transform_msg(parent, child, (x, y, yaw), stamp, z, quaternion)
        for parent, child, x, y, z, yaw, quaternion in static_transform_specs(config)
    ]


def depth_image_msgs(stamp, image):
    """(sensor_msgs/Image 16UC1 [mm], sensor_msgs/CameraInfo) of a DepthImage, same header."""
    return conversions.depth_image_msgs(
        image.frame_id, stamp, depth_to_mm(image.depth), image.fx, image.fy, image.cx, image.cy
    )


def point_cloud_msg(stamp, image):
    """sensor_msgs/PointCloud2 of a DepthImage (sensors.depth_points), in the image's optical frame."""
    return conversions.point_cloud_msg(image.frame_id, stamp, depth_points(image), POINT_FIELDS, POINT_STEP)


def config_from_params():
    """SimConfig from ~config / ~sensor, then the overridable private params (strictly typed)."""
    path = rospy.get_param("~config", "") or rospy.get_param("~sensor", "kinect")
    config = load_sim_config(path)
    overrides = {name: rospy.get_param("~" + name) for name in OVERRIDABLE if rospy.has_param("~" + name)}
    return from_dict(SimConfig, merge(to_dict(config), overrides))


class SimNode:
    def __init__(self, config, speed, exit_when_done):
        self.sim = Simulator(config)
        self.speed = speed
        self.exit_when_done = exit_when_done
        self._lock = threading.Lock()
        self.clock_pub = rospy.Publisher("/clock", Clock, queue_size=10)
        self.odom_pub = rospy.Publisher("odom", Odometry, queue_size=50)
        self.scan_pub = rospy.Publisher("scan", LaserScan, queue_size=10)
        self.truth_pub = rospy.Publisher("ground_truth", Odometry, queue_size=50)
        self.done_pub = rospy.Publisher("~done", Bool, queue_size=1, latch=True)
        cam = config.depth_camera
        self.depth_pub = self.depth_info_pub = self.points_pub = None
        if cam.enabled and cam.images:
            self.depth_pub = rospy.Publisher("camera/depth/image_raw", Image, queue_size=2)
            self.depth_info_pub = rospy.Publisher("camera/depth/camera_info", CameraInfo, queue_size=2)
        if cam.enabled and cam.points:
            self.points_pub = rospy.Publisher("camera/depth/points", PointCloud2, queue_size=2)
        self.tf = tf2_ros.TransformBroadcaster()
        self.static_tf = tf2_ros.StaticTransformBroadcaster()
        rospy.Subscriber("cmd_vel", Twist, self._on_cmd_vel, queue_size=10)

    def _on_cmd_vel(self, msg):
        with self._lock:
            self.sim.set_cmd_vel(msg.linear.x, msg.angular.z)

    def _publish(self, frame):
        stamp = time_from_ns(stamp_ns(frame.stamp))
        self.clock_pub.publish(Clock(clock=stamp))
        self.tf.sendTransform(transform_msg(ODOM_FRAME, BASE_FRAME, frame.odom_pose, stamp))
        self.odom_pub.publish(odometry_msg(ODOM_FRAME, BASE_FRAME, frame.odom_pose, frame.odom_twist, stamp))
        self.truth_pub.publish(odometry_msg(MAP_FRAME, BASE_FRAME, frame.ground_truth, frame.true_twist, stamp))
        scan = frame.scan
        if scan is not None:
            self.scan_pub.publish(
                laser_scan_msg(
                    scan.frame_id,
                    stamp,
                    scan.angle_min,
                    scan.angle_increment,
                    scan.ranges.astype("float32").tolist(),
                    scan.range_min,
                    scan.range_max,
                    scan.angle_max,
                    scan.scan_time,
                )
            )
        if frame.depth is not None and self.depth_pub is not None:
            image, info = depth_image_msgs(stamp, frame.depth)
            self.depth_pub.publish(image)
            self.depth_info_pub.publish(info)
        if frame.depth is not None and self.points_pub is not None:
            self.points_pub.publish(point_cloud_msg(stamp, frame.depth))

    def spin(self):
        c = self.sim.config
        first = self.sim.first_frame()
        stamp = time_from_ns(stamp_ns(first.stamp))
        self.static_tf.sendTransform(static_transform_msgs(stamp, c))
        self.done_pub.publish(Bool(data=False))
        self._publish(first)
        wall_start = time.time()
        done = False
        while not rospy.is_shutdown():
            with self._lock:
                frame = self.sim.step()
                finished = self.sim.finished
            self._publish(frame)
            if finished and not done:
                done = True
                self.done_pub.publish(Bool(data=True))
                rospy.loginfo("simulation finished at sim time %.2f s", frame.stamp)
                if self.exit_when_done:
                    rospy.signal_shutdown("simulation finished")
                    break
            if self.speed > 0.0:
                ahead = wall_start + (frame.stamp - c.start_time) / self.speed - time.time()
                if ahead > 0.0:
                    time.sleep(ahead)


def main():
    rospy.init_node("ekf_rgbd_slam_sim")
    config = config_from_params()
    speed = float(rospy.get_param("~speed", 1.0))
    if speed <= 0.0:
        rospy.logwarn("~speed 0: running as fast as possible; slow consumers will drop messages")
    rospy.loginfo(
        "simulating world %s with sensor frame %s, seed %d", config.world, config.sensor.frame_id, config.seed
    )
    SimNode(config, speed, bool(rospy.get_param("~exit_when_done", True))).spin()
