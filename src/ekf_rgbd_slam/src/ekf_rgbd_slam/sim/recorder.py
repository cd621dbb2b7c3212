"""Record a simulator run offline into a ROS 1 bag (rosbags, no ROS needed) and a TUM ground-truth file.

Topics: /scan (sensor_msgs/LaserScan, at the sensor rate), /odom (nav_msgs/Odometry odom -> base_footprint,
every step), /tf (odom -> base_footprint, every step), /tf_static (latched, once: base_footprint -> base_link ->
sensor frame), /ground_truth (nav_msgs/Odometry map -> base_footprint, every step; `map` is the start pose's frame).
With depth_camera.enabled (and record_bag(..., depth=True), the default then) also the camera's static tf and,
with depth_camera.images, /camera/depth/image_raw (sensor_msgs/Image 16UC1 [mm]) and /camera/depth/camera_info with
the same stamps (about 0.6 MB per 640x480 image: 6 MB per simulated second at 10 Hz); with depth_camera.points,
/camera/depth/points (sensor_msgs/PointCloud2 of the same frames: organized, optical frame, x y z float32 in 16 bytes
per point, about 4.9 MB per 640x480 cloud).
The bag is a pure function of the SimConfig (byte-identical for the same seed) and is written to a temporary
file next to the target, then moved into place.
"""
import argparse
import dataclasses
import math
import os
from typing import Dict

import numpy as np
from rosbags.rosbag1 import Writer

from ekf_rgbd_slam.bagio import ros1_typestore
from ekf_rgbd_slam.typed_config import ConfigError

from .sensors import POINT_FIELDS, POINT_STEP, depth_points, depth_to_mm
from .simulator import (BASE_FRAME, MAP_FRAME, ODOM_FRAME, Simulator, load_sim_config, stamp_ns,
                        static_transform_specs)
from .world import World, load_world

CALLER_ID = "/ekf_rgbd_slam_sim"
TOPICS = {
    "/scan": "sensor_msgs/msg/LaserScan",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ground_truth": "nav_msgs/msg/Odometry",
}
DEPTH_TOPICS = {
    "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
}
POINTS_TOPICS = {"/camera/depth/points": "sensor_msgs/msg/PointCloud2"}
FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


@dataclasses.dataclass(frozen=True)
class RecordSummary:
    path: str
    tum_path: str  # "" when no TUM file was written
    duration: float  # sim time covered [s]
    distance: float  # true path length [m]
    counts: Dict[str, int]  # messages per topic


class _Messages:
    """rosbags message constructors for one typestore."""

    def __init__(self, store):
        self.t = store.types

    def time(self, ns):
        return self.t["builtin_interfaces/msg/Time"](sec=ns // 1000000000, nanosec=ns % 1000000000)

    def header(self, ns, frame_id):
        return self.t["std_msgs/msg/Header"](seq=0, stamp=self.time(ns), frame_id=frame_id)

    def transform(self, ns, parent, child, x, y, z, yaw, quaternion=None):
        t = self.t
        rotation = self.quaternion(yaw) if quaternion is None else t["geometry_msgs/msg/Quaternion"](*quaternion)
        return t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z), rotation=rotation))

    def quaternion(self, yaw):
        return self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))

    def tf(self, transforms):
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def odometry(self, ns, parent, child, pose, twist):
        t = self.t
        zeros = np.zeros(36, dtype=np.float64)
        return t["nav_msgs/msg/Odometry"](
            header=self.header(ns, parent), child_frame_id=child,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=pose[0], y=pose[1], z=0.0),
                                                 orientation=self.quaternion(pose[2])),
                covariance=zeros),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=twist[0], y=0.0, z=0.0),
                                                   angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=twist[1])),
                covariance=zeros))

    def laser_scan(self, ns, scan):
        return self.t["sensor_msgs/msg/LaserScan"](
            header=self.header(ns, scan.frame_id), angle_min=scan.angle_min, angle_max=scan.angle_max,
            angle_increment=scan.angle_increment, time_increment=0.0, scan_time=scan.scan_time,
            range_min=scan.range_min, range_max=scan.range_max, ranges=scan.ranges.astype(np.float32),
            intensities=np.zeros(0, dtype=np.float32))


    def depth_image(self, ns, image):
        t = self.t
        mm = depth_to_mm(image.depth)
        header = self.header(ns, image.frame_id)
        height, width = mm.shape
        msg = t["sensor_msgs/msg/Image"](header=header, height=height, width=width, encoding="16UC1", is_bigendian=0,
                                         step=2 * width, data=np.frombuffer(mm.astype("<u2").tobytes(), np.uint8))
        info = t["sensor_msgs/msg/CameraInfo"](
            header=header, height=height, width=width, distortion_model="plumb_bob", D=np.zeros(5),
            K=np.array([image.fx, 0.0, image.cx, 0.0, image.fy, image.cy, 0.0, 0.0, 1.0]), R=np.eye(3).ravel(),
            P=np.array([image.fx, 0.0, image.cx, 0.0, 0.0, image.fy, image.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
            binning_x=0, binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        return msg, info

    def point_cloud(self, ns, image):
        """sensor_msgs/PointCloud2 of a DepthImage (sensors.depth_points), in the image's optical frame."""
        t = self.t
        cloud = depth_points(image)
        height, width = cloud.shape[:2]
        fields = [t["sensor_msgs/msg/PointField"](name=name, offset=offset, datatype=FLOAT32, count=1)
                  for name, offset in POINT_FIELDS]
        return t["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, image.frame_id), height=height, width=width, fields=fields, is_bigendian=False,
            point_step=POINT_STEP, row_step=POINT_STEP * width,
            data=np.frombuffer(cloud.astype("<f4").tobytes(), np.uint8), is_dense=False)


def static_transforms(msgs, ns, config):
    """base_footprint -> base_link -> sensor frame (and the depth camera's frames): the mounts the data come from."""
    return [msgs.transform(ns, *spec) for spec in static_transform_specs(config)]


def record_bag(config, bag_path, tum_path=None, world=None, depth=None):
    """Run Simulator(config, world) to the end and write the bag (and a TUM file of /ground_truth); the depth
    camera's images and/or points (as config.depth_camera says) are written when depth (default: True) and the camera
    is enabled."""
    topics = dict(TOPICS)
    cam = config.depth_camera
    if cam.enabled and depth is not False:
        topics.update(DEPTH_TOPICS if cam.images else {})
        topics.update(POINTS_TOPICS if cam.points else {})
    store = ros1_typestore()
    msgs = _Messages(store)
    sim = Simulator(config, world)
    directory = os.path.dirname(os.path.abspath(bag_path))
    tmp_bag = os.path.join(directory, ".%s.tmp%d" % (os.path.basename(bag_path), os.getpid()))
    tmp_tum = tum_path + ".tmp%d" % os.getpid() if tum_path else None
    if os.path.exists(tmp_bag):
        os.remove(tmp_bag)
    counts = {topic: 0 for topic in topics}
    distance = 0.0
    last = None
    writer = Writer(tmp_bag)
    tum = open(tmp_tum, "w") if tmp_tum else None
    try:
        writer.open()
        conns = {topic: writer.add_connection(topic, msgtype, typestore=store, callerid=CALLER_ID,
                                              latching=1 if topic == "/tf_static" else None)
                 for topic, msgtype in topics.items()}

        def write(topic, ns, msg):
            writer.write(conns[topic], ns, store.serialize_ros1(msg, topics[topic]))
            counts[topic] += 1

        for frame in sim.run():
            ns = stamp_ns(frame.stamp)
            if last is None:
                write("/tf_static", ns, msgs.tf(static_transforms(msgs, ns, config)))
            else:
                distance += math.hypot(frame.true_pose[0] - last[0], frame.true_pose[1] - last[1])
            last = frame.true_pose
            x, y, th = frame.odom_pose
            write("/tf", ns, msgs.tf([msgs.transform(ns, ODOM_FRAME, BASE_FRAME, x, y, 0.0, th)]))
            write("/odom", ns, msgs.odometry(ns, ODOM_FRAME, BASE_FRAME, frame.odom_pose, frame.odom_twist))
            write("/ground_truth", ns, msgs.odometry(ns, MAP_FRAME, BASE_FRAME, frame.ground_truth,
                                                     frame.true_twist))
            if frame.scan is not None:
                write("/scan", ns, msgs.laser_scan(ns, frame.scan))
            if frame.depth is not None and "/camera/depth/image_raw" in topics:
                image, info = msgs.depth_image(ns, frame.depth)
                write("/camera/depth/image_raw", ns, image)
                write("/camera/depth/camera_info", ns, info)
            if frame.depth is not None and "/camera/depth/points" in topics:
                write("/camera/depth/points", ns, msgs.point_cloud(ns, frame.depth))
            if tum is not None:
                gx, gy, gth = frame.ground_truth
                tum.write("%.9f %.9f %.9f 0 0 0 %.9f %.9f\n" % (
                    ns * 1e-9, gx, gy, math.sin(0.5 * gth), math.cos(0.5 * gth)))
        writer.close()
    except BaseException:
        if writer.bio:
            writer.close()
        os.remove(tmp_bag)
        if tum is not None:
            tum.close()
            os.remove(tmp_tum)
        raise
    if tum is not None:
        tum.close()
        os.replace(tmp_tum, tum_path)
    os.replace(tmp_bag, bag_path)
    return RecordSummary(path=bag_path, tum_path=tum_path or "", duration=sim.time - config.start_time,
                         distance=distance, counts=counts)


def main(argv=None):
    """The sim_record tool: sim_record -o BAG [--sensor kinect] [--world office] [--seed 0] [--tum GT.tum]."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", required=True, help="bag path to write (replaced atomically)")
    parser.add_argument("--config", help="a sim_*.yaml (default: the shipped config of --sensor)")
    parser.add_argument("--sensor", default="kinect",
                        help="kinect | kinect_depth (+ depth images) | kinect_points (+ PointCloud2) | lds | lidar270 "
                             "(default kinect)")
    parser.add_argument("--world", help="world name (office, corridor, loop, campus) or YAML path")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--laps", type=int)
    parser.add_argument("--duration", type=float, help="[s] sim time; 0 = until the route ends")
    parser.add_argument("--tum", help="also write the ground truth (map frame) as a TUM trajectory")
    parser.add_argument("--no-floors", action="store_true",
                        help="ignore the world's floor patches (e.g. the loop world's carpet): robot errors only")
    args = parser.parse_args(argv)
    try:
        config = load_sim_config(args.config or args.sensor)
        overrides = {k: v for k, v in (("world", args.world), ("seed", args.seed), ("laps", args.laps),
                                       ("duration", args.duration)) if v is not None}
        config = dataclasses.replace(config, **overrides)
        world = None
        if args.no_floors:
            world = load_world(config.world)
            world = World(dataclasses.replace(world.config, floors=()))
        summary = record_bag(config, args.output, args.tum, world=world)
    except (ConfigError, ValueError) as err:
        parser.error(str(err))
    print("wrote %s: %.1f s, %.1f m, %s" % (summary.path, summary.duration, summary.distance,
                                           ", ".join("%s %d" % kv for kv in sorted(summary.counts.items()))))
    if summary.tum_path:
        print("wrote %s" % summary.tum_path)
    return 0
