"""ROS 1 messages as rosbags objects (no ROS needed), for the bags we write: the CARMEN converter (carmen.py) and
the simulator's recorder (sim/recorder.py). The genpy twins, for nodes and tf2, are in conversions.py.

Stamps are integer nanoseconds; poses are (x [m], y [m], theta [rad]); twists (v [m/s], omega [rad/s]).
"""

import numpy as np

from ekf_rgbd_slam.yaw_quaternion import quaternion_from_yaw

G = "geometry_msgs/msg/"


class BagMessages:
    """Message constructors of one rosbags type store (bagio.ros1_typestore())."""

    def __init__(self, store):
        self.t = store.types

    def time(self, ns):
        return self.t["builtin_interfaces/msg/Time"](sec=ns // 1000000000, nanosec=ns % 1000000000)

    def header(self, ns, frame_id, seq=0):
        return self.t["std_msgs/msg/Header"](seq=seq, stamp=self.time(ns), frame_id=frame_id)

    def quaternion(self, yaw):
        qx, qy, qz, qw = quaternion_from_yaw(yaw)
        return self.t[G + "Quaternion"](x=qx, y=qy, z=qz, w=qw)

    def pose(self, pose):
        return self.t[G + "Pose"](
            position=self.t[G + "Point"](x=pose[0], y=pose[1], z=0.0), orientation=self.quaternion(pose[2])
        )

    def transform(self, ns, parent, child, pose, z=0.0, quaternion=None, seq=0):
        """TransformStamped parent -> child: translation (pose x, pose y, z), rotation by pose theta about z or by
        `quaternion` (x, y, z, w) when given."""
        t = self.t
        rotation = self.quaternion(pose[2]) if quaternion is None else t[G + "Quaternion"](*quaternion)
        return t[G + "TransformStamped"](
            header=self.header(ns, parent, seq),
            child_frame_id=child,
            transform=t[G + "Transform"](translation=t[G + "Vector3"](x=pose[0], y=pose[1], z=z), rotation=rotation),
        )

    def tf(self, transforms):
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def odometry(self, ns, parent, child, pose, twist, seq=0):
        """nav_msgs/Odometry with zero (unknown) covariances."""
        t = self.t
        zeros = np.zeros(36, dtype=np.float64)
        v3 = t[G + "Vector3"]
        motion = t[G + "Twist"](linear=v3(x=twist[0], y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=twist[1]))
        return t["nav_msgs/msg/Odometry"](
            header=self.header(ns, parent, seq),
            child_frame_id=child,
            pose=t[G + "PoseWithCovariance"](pose=self.pose(pose), covariance=zeros),
            twist=t[G + "TwistWithCovariance"](twist=motion, covariance=zeros.copy()),
        )

    def laser_scan(
        self,
        ns,
        frame_id,
        angle_min,
        angle_max,
        angle_increment,
        range_min,
        range_max,
        ranges,
        intensities=(),
        scan_time=0.0,
        seq=0,
    ):
        return self.t["sensor_msgs/msg/LaserScan"](
            header=self.header(ns, frame_id, seq),
            angle_min=angle_min,
            angle_max=angle_max,
            angle_increment=angle_increment,
            time_increment=0.0,
            scan_time=scan_time,
            range_min=range_min,
            range_max=range_max,
            ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.asarray(intensities, dtype=np.float32),
        )

    def time_reference(self, ns, frame_id, reference_ns, source, seq=0):
        return self.t["sensor_msgs/msg/TimeReference"](
            header=self.header(ns, frame_id, seq), time_ref=self.time(reference_ns), source=source
        )

    def depth_image(self, ns, frame_id, depth_mm, fx, fy, cx, cy):
        """(sensor_msgs/Image 16UC1, sensor_msgs/CameraInfo) with one header: (H, W) depth [mm] (0 = no return) of
        a pinhole camera fx, fy, cx, cy [px] without distortion (plumb_bob, zero D)."""
        t = self.t
        header = self.header(ns, frame_id)
        height, width = depth_mm.shape
        data = np.frombuffer(np.asarray(depth_mm).astype("<u2").tobytes(), np.uint8)
        msg = t["sensor_msgs/msg/Image"](
            header=header, height=height, width=width, encoding="16UC1", is_bigendian=0, step=2 * width, data=data
        )
        info = t["sensor_msgs/msg/CameraInfo"](
            header=header,
            height=height,
            width=width,
            distortion_model="plumb_bob",
            D=np.zeros(5),
            K=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
            R=np.eye(3).ravel(),
            P=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
            binning_x=0,
            binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        return msg, info

    def point_cloud(self, ns, frame_id, points, fields, point_step):
        """sensor_msgs/PointCloud2, organized: `points` (H, W, point_step / 4) float32, fields ((name, byte
        offset), ...) each one FLOAT32."""
        t = self.t
        height, width = points.shape[:2]
        float32 = 7  # sensor_msgs/PointField.FLOAT32
        msg_fields = [
            t["sensor_msgs/msg/PointField"](name=name, offset=offset, datatype=float32, count=1)
            for name, offset in fields
        ]
        return t["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, frame_id),
            height=height,
            width=width,
            fields=msg_fields,
            is_bigendian=False,
            point_step=point_step,
            row_step=point_step * width,
            data=np.frombuffer(np.asarray(points, dtype=np.float32).astype("<f4").tobytes(), np.uint8),
            is_dense=False,
        )
