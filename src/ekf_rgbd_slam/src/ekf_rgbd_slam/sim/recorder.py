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
from typing import Dict

import numpy as np
from rosbags.rosbag1 import Writer

from ekf_rgbd_slam.bagio import ros1_typestore
from ekf_rgbd_slam.mapio import atomic_path
from ekf_rgbd_slam.rosbags_msgs import BagMessages
from ekf_rgbd_slam.trajectory import Trajectory2D, write_tum
from ekf_rgbd_slam.typed_config import ConfigError

from .sensors import POINT_FIELDS, POINT_STEP, depth_points, depth_to_mm
from .simulator import BASE_FRAME, MAP_FRAME, ODOM_FRAME, Simulator, load_sim_config, stamp_ns, static_transform_specs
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


@dataclasses.dataclass(frozen=True)
class RecordSummary:
    path: str
    tum_path: str  # "" when no TUM file was written
    duration: float  # sim time covered [s]
    distance: float  # true path length [m]
    counts: Dict[str, int]  # messages per topic


def static_transforms(msgs, ns, config):
    """base_footprint -> base_link -> sensor frame (and the depth camera's frames): the mounts the data come from."""
    return [
        msgs.transform(ns, parent, child, (x, y, yaw), z, quaternion)
        for parent, child, x, y, z, yaw, quaternion in static_transform_specs(config)
    ]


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
    msgs = BagMessages(store)
    sim = Simulator(config, world)
    counts = {topic: 0 for topic in topics}
    distance = 0.0
    last = None
    truth = []  # (stamp [s], x, y, theta) of /ground_truth, for the TUM file
    with atomic_path(bag_path, reserve=False) as tmp_bag, Writer(tmp_bag) as writer:
        conns = {
            topic: writer.add_connection(
                topic, msgtype, typestore=store, callerid=CALLER_ID, latching=1 if topic == "/tf_static" else None
            )
            for topic, msgtype in topics.items()
        }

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
            write("/tf", ns, msgs.tf([msgs.transform(ns, ODOM_FRAME, BASE_FRAME, frame.odom_pose)]))
            write("/odom", ns, msgs.odometry(ns, ODOM_FRAME, BASE_FRAME, frame.odom_pose, frame.odom_twist))
            write("/ground_truth", ns, msgs.odometry(ns, MAP_FRAME, BASE_FRAME, frame.ground_truth, frame.true_twist))
            truth.append((ns * 1e-9,) + tuple(frame.ground_truth))
            scan = frame.scan
            if scan is not None:
                write(
                    "/scan",
                    ns,
                    msgs.laser_scan(
                        ns,
                        scan.frame_id,
                        scan.angle_min,
                        scan.angle_max,
                        scan.angle_increment,
                        scan.range_min,
                        scan.range_max,
                        scan.ranges,
                        scan_time=scan.scan_time,
                    ),
                )
            d = frame.depth
            if d is not None and "/camera/depth/image_raw" in topics:
                image, info = msgs.depth_image(ns, d.frame_id, depth_to_mm(d.depth), d.fx, d.fy, d.cx, d.cy)
                write("/camera/depth/image_raw", ns, image)
                write("/camera/depth/camera_info", ns, info)
            if d is not None and "/camera/depth/points" in topics:
                write(
                    "/camera/depth/points",
                    ns,
                    msgs.point_cloud(ns, d.frame_id, depth_points(d), POINT_FIELDS, POINT_STEP),
                )
    if tum_path:
        truth = np.array(truth).reshape(-1, 4)
        write_tum(tum_path, Trajectory2D(truth[:, 0], truth[:, 1:]))
    return RecordSummary(
        path=bag_path, tum_path=tum_path or "", duration=sim.time - config.start_time, distance=distance, counts=counts
    )


def main(argv=None):
    """The sim_record tool: sim_record -o BAG [--sensor kinect] [--world office] [--seed 0] [--tum GT.tum]."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", required=True, help="bag path to write (replaced atomically)")
    parser.add_argument("--config", help="a sim_*.yaml (default: the shipped config of --sensor)")
    parser.add_argument(
        "--sensor",
        default="kinect",
        help="kinect | kinect_depth (+ depth images) | kinect_points (+ PointCloud2) | lds | lidar270 | "
        "sick_lms (default kinect)",
    )
    parser.add_argument("--world", help="world name (office, corridor, loop, campus) or YAML path")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--laps", type=int)
    parser.add_argument("--duration", type=float, help="[s] sim time; 0 = until the route ends")
    parser.add_argument("--tum", help="also write the ground truth (map frame) as a TUM trajectory")
    parser.add_argument(
        "--no-floors",
        action="store_true",
        help="ignore the world's floor patches (e.g. the loop world's carpet): robot errors only",
    )
    parser.add_argument(
        "--wall-thickness",
        type=float,
        metavar="M",
        help="[m] the world's walls this thick (each face a line; 0: infinitely thin), overriding its wall_thickness",
    )
    args = parser.parse_args(argv)
    try:
        config = load_sim_config(args.config or args.sensor)
        overrides = {
            k: v
            for k, v in (("world", args.world), ("seed", args.seed), ("laps", args.laps), ("duration", args.duration))
            if v is not None
        }
        config = dataclasses.replace(config, **overrides)
        world = None
        if args.no_floors or args.wall_thickness is not None:
            world = load_world(config.world, wall_thickness=args.wall_thickness)
            if args.no_floors:
                world = World(dataclasses.replace(world.config, floors=()))
        summary = record_bag(config, args.output, args.tum, world=world)
    except (ConfigError, ValueError) as err:
        parser.error(str(err))
    print(
        "wrote %s: %.1f s, %.1f m, %s"
        % (
            summary.path,
            summary.duration,
            summary.distance,
            ", ".join("%s %d" % kv for kv in sorted(summary.counts.items())),
        )
    )
    if summary.tum_path:
        print("wrote %s" % summary.tum_path)
    return 0
