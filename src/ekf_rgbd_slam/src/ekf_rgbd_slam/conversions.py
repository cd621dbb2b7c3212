"""ROS message <-> numpy conversions: free functions, no master needed (unit-tested with real message classes).

Planar poses are (x, y, theta) [m, m, rad]; a 3x3 pose covariance is over (x, y, theta).
"""

import math

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, PoseWithCovarianceStamped, Quaternion, TransformStamped
from nav_msgs.msg import MapMetaData, OccupancyGrid, Odometry
from nav_msgs.srv import GetMapResponse
from rospy.numpy_msg import numpy_msg
from sensor_msgs.msg import CameraInfo, Image, LaserScan, PointCloud2, PointField
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ekf_rgbd_slam.pipeline import ScanInput, SensorMount
from ekf_rgbd_slam.yaw_quaternion import quaternion_from_yaw, yaw_from_quaternion

# A sensor whose z axis is within this of vertical counts as planar; beyond it the scan is not a horizontal slice.
PLANAR_TOLERANCE = math.radians(10.0)


def scan_from_msg(msg):
    """sensor_msgs/LaserScan -> ScanInput (ranges float32; NaN/inf stay as they are: the core treats them as no-return)."""
    return ScanInput(
        msg.header.stamp.to_sec(),
        np.asarray(msg.ranges, dtype=np.float32),
        msg.angle_min,
        msg.angle_increment,
        msg.range_min,
        msg.range_max,
    )


def time_from_ns(stamp_ns):
    """Integer nanoseconds -> rospy/genpy Time (exact)."""
    import rospy

    secs, nsecs = divmod(int(stamp_ns), 1000000000)
    return rospy.Time(secs, nsecs)


def yaw_from_quaternion_msg(q):
    """geometry_msgs/Quaternion -> yaw [rad] (yaw_quaternion.yaw_from_quaternion)."""
    return yaw_from_quaternion(q.x, q.y, q.z, q.w)


def quaternion_msg(yaw):
    """geometry_msgs/Quaternion of a rotation by yaw [rad] about z."""
    return Quaternion(*quaternion_from_yaw(yaw))


def rotation_matrix(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose2_from_transform(transform):
    """geometry_msgs/Transform -> (x, y, yaw) (the planar part)."""
    t = transform.translation
    return np.array([t.x, t.y, yaw_from_quaternion_msg(transform.rotation)])


def pose2_from_pose(pose):
    """geometry_msgs/Pose -> (x, y, yaw)."""
    return np.array([pose.position.x, pose.position.y, yaw_from_quaternion_msg(pose.orientation)])


def mount_from_transform(transform):
    """Scan frame -> base frame transform as a SensorMount; returns (mount, tilt [rad]).

    A sensor rolled by pi (z axis down) mirrors its beams: upside_down=True, theta = the heading of its x axis.
    tilt is the angle between the sensor's z axis and the vertical (0 for a level sensor, upright or inverted).
    """
    r = rotation_matrix(transform.rotation)
    upside_down = r[2, 2] < 0.0
    theta = math.atan2(r[1, 0], r[0, 0])
    tilt = math.acos(min(1.0, abs(r[2, 2])))
    t = transform.translation
    return SensorMount(t.x, t.y, theta, bool(upside_down)), tilt


def transform_matrix(transform):
    """geometry_msgs/Transform -> 4x4 homogeneous matrix."""
    m = np.eye(4)
    m[:3, :3] = rotation_matrix(transform.rotation)
    m[:3, 3] = (transform.translation.x, transform.translation.y, transform.translation.z)
    return m


_DEPTH_ENCODINGS = {"16UC1": np.uint16, "mono16": np.uint16, "32FC1": np.float32}


def depth_image_to_array(msg):
    """sensor_msgs/Image of a depth camera -> (H, W) uint16 [mm] (16UC1) or float32 [m] (32FC1), honouring
    step (row padding) and is_bigendian; ValueError for other encodings or a data size that does not fit."""
    dtype = _DEPTH_ENCODINGS.get(msg.encoding)
    if dtype is None:
        raise ValueError("unsupported depth encoding %r (need 16UC1 or 32FC1)" % msg.encoding)
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = msg.width * dt.itemsize
    if msg.step < row_bytes or len(msg.data) < msg.step * msg.height:
        raise ValueError(
            "image data (%d bytes, step %d) does not hold %dx%d %s pixels"
            % (len(msg.data), msg.step, msg.width, msg.height, msg.encoding)
        )
    raw = np.frombuffer(msg.data, dtype=np.uint8, count=msg.step * msg.height).reshape(msg.height, msg.step)
    return np.ascontiguousarray(raw[:, :row_bytes]).view(dt).reshape(msg.height, msg.width).astype(dtype)


_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


def cloud_points(msg):
    """sensor_msgs/PointCloud2 -> (height * width, 3) float32 x, y, z [m] in the cloud's frame (NaN = no return),
    honouring each field's offset, point_step (padding), row_step and is_bigendian; ValueError naming what does not
    fit: no x, y or z field, one that is not a single FLOAT32, or a point_step, row_step or data size that does not
    hold the points."""
    fields = {f.name: f for f in msg.fields}
    offsets = []
    for name in ("x", "y", "z"):
        field = fields.get(name)
        if field is None:
            raise ValueError("no %s field (fields: %s)" % (name, ", ".join(sorted(fields)) or "none"))
        if field.datatype != _FLOAT32 or field.count != 1:
            raise ValueError(
                "field %s has datatype %d and count %d; need one FLOAT32 (datatype 7)"
                % (name, field.datatype, field.count)
            )
        if field.offset + 4 > msg.point_step:
            raise ValueError("field %s at byte %d does not fit in point_step %d" % (name, field.offset, msg.point_step))
        offsets.append(field.offset)
    row_bytes = msg.width * msg.point_step
    if msg.row_step < row_bytes or len(msg.data) < msg.row_step * msg.height:
        raise ValueError(
            "cloud data (%d bytes, row_step %d) does not hold %dx%d points of %d bytes"
            % (len(msg.data), msg.row_step, msg.width, msg.height, msg.point_step)
        )
    f4 = ">f4" if msg.is_bigendian else "<f4"
    point = np.dtype({"names": ["x", "y", "z"], "formats": [f4] * 3, "offsets": offsets, "itemsize": msg.point_step})
    raw = np.frombuffer(msg.data, dtype=np.uint8, count=msg.row_step * msg.height).reshape(msg.height, msg.row_step)
    records = np.ascontiguousarray(raw[:, :row_bytes]).view(point).reshape(-1)
    out = np.empty((len(records), 3), dtype=np.float32)
    for i, name in enumerate(("x", "y", "z")):
        out[:, i] = records[name]
    return out


def camera_intrinsics(info_msg):
    """(fx, fy, cx, cy) [px] from sensor_msgs/CameraInfo's K; ValueError if K is unset."""
    k = info_msg.K
    if len(k) != 9 or k[0] <= 0.0 or k[4] <= 0.0:
        raise ValueError("camera_info has no intrinsics (K = %s)" % (list(k),))
    return float(k[0]), float(k[4]), float(k[2]), float(k[5])


def pose_msg(pose):
    x, y, theta = pose
    return Pose(position=Point(x, y, 0.0), orientation=quaternion_msg(theta))


def transform_msg(parent, child, pose, stamp, z=0.0, quaternion=None):
    """TransformStamped parent -> child: translation (pose x, pose y, z) [m], rotation by pose theta [rad] about z,
    or by `quaternion` (x, y, z, w) when given (then pose theta is not used)."""
    msg = TransformStamped()
    msg.header.frame_id, msg.header.stamp, msg.child_frame_id = parent, stamp, child
    t = msg.transform.translation
    t.x, t.y, t.z = pose[0], pose[1], z
    msg.transform.rotation = quaternion_msg(pose[2]) if quaternion is None else Quaternion(*quaternion)
    return msg


def odometry_msg(parent, child, pose, twist, stamp):
    """nav_msgs/Odometry parent -> child at pose (x, y, theta), twist (v [m/s], omega [rad/s]); no covariance."""
    msg = Odometry()
    msg.header.frame_id, msg.header.stamp, msg.child_frame_id = parent, stamp, child
    msg.pose.pose = pose_msg(pose)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = twist
    return msg


def laser_scan_msg(
    frame_id, stamp, angle_min, angle_increment, ranges, range_min, range_max, angle_max=None, scan_time=0.0
):
    """sensor_msgs/LaserScan; angle_max defaults to the last beam's bearing. `ranges` is stored as given."""
    msg = LaserScan()
    msg.header.frame_id, msg.header.stamp = frame_id, stamp
    msg.angle_min, msg.angle_increment = angle_min, angle_increment
    msg.angle_max = angle_min + angle_increment * max(len(ranges) - 1, 0) if angle_max is None else angle_max
    msg.range_min, msg.range_max, msg.scan_time = range_min, range_max, scan_time
    msg.ranges = ranges
    return msg


def depth_image_msgs(frame_id, stamp, depth_mm, fx, fy, cx, cy):
    """(sensor_msgs/Image 16UC1, sensor_msgs/CameraInfo) with one header: (H, W) depth [mm] (0 = no return) of a
    pinhole camera fx, fy, cx, cy [px] without distortion (plumb_bob, zero D)."""
    msg = Image()
    msg.header.frame_id, msg.header.stamp = frame_id, stamp
    msg.height, msg.width = depth_mm.shape
    msg.encoding = "16UC1"
    msg.is_bigendian = 0
    msg.step = 2 * msg.width
    msg.data = np.asarray(depth_mm).astype("<u2").tobytes()
    info = CameraInfo()
    info.header = msg.header
    info.height, info.width = msg.height, msg.width
    info.distortion_model = "plumb_bob"
    info.D = [0.0] * 5
    info.K = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    info.R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg, info


def point_cloud_msg(frame_id, stamp, points, fields, point_step):
    """sensor_msgs/PointCloud2, organized: `points` (H, W, point_step / 4) float32, fields ((name, byte offset), ...)
    each one FLOAT32."""
    msg = PointCloud2()
    msg.header.frame_id, msg.header.stamp = frame_id, stamp
    msg.height, msg.width = points.shape[:2]
    msg.fields = [PointField(name=name, offset=offset, datatype=PointField.FLOAT32, count=1) for name, offset in fields]
    msg.is_bigendian = False
    msg.point_step = point_step
    msg.row_step = point_step * msg.width
    msg.data = np.asarray(points, dtype=np.float32).astype("<f4").tobytes()
    msg.is_dense = False
    return msg


def pose_with_covariance_msg(pose, covariance3, frame, stamp):
    """PoseWithCovarianceStamped: the 6x6 covariance over (x, y, z, roll, pitch, yaw) gets the (x, y, yaw) block."""
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id, msg.header.stamp = frame, stamp
    msg.pose.pose = pose_msg(pose)
    cov6 = np.zeros((6, 6))
    idx = [0, 1, 5]
    cov6[np.ix_(idx, idx)] = covariance3
    msg.pose.covariance = cov6.ravel().tolist()
    return msg


def map_metadata_msg(info, stamp):
    meta = MapMetaData()
    meta.map_load_time = stamp
    meta.resolution = info.resolution
    meta.width, meta.height = info.width, info.height
    meta.origin.position.x, meta.origin.position.y = info.origin_x, info.origin_y
    meta.origin.orientation.w = 1.0
    return meta


# The grid's int8[] is serialized straight from the numpy array (rospy's numpy_msg): packing it element by element
# took ~20 ms for an 800k-cell map, inside the scan callback. Same bytes on the wire; subscribers see a plain message.
OccupancyGridNumpy = numpy_msg(OccupancyGrid)
# The same for dynamic_map's reply: GetMapResponse packs its nested map element by element (16 M cells: seconds with
# the GIL held, so tf and every other thread of the node stalled while a client fetched the map).
GetMapResponseNumpy = numpy_msg(GetMapResponse)


def occupancy_grid_msg(data, info, frame, stamp):
    """nav_msgs/OccupancyGrid as GMapping publishes it: row-major, -1/0/100, origin = lower-left corner."""
    msg = OccupancyGridNumpy()
    msg.header.frame_id, msg.header.stamp = frame, stamp
    msg.info = map_metadata_msg(info, stamp)
    msg.data = np.asarray(data, dtype=np.int8)
    return msg


def pose_stamped_msg(pose, frame, stamp):
    msg = PoseStamped()
    msg.header.frame_id, msg.header.stamp = frame, stamp
    msg.pose = pose_msg(pose)
    return msg


def _color(r, g, b, a=1.0):
    return ColorRGBA(r, g, b, a)


def _marker(ns, marker_id, marker_type, frame, stamp, width, color):
    m = Marker()
    m.header.frame_id, m.header.stamp = frame, stamp
    m.ns, m.id, m.type, m.action = ns, marker_id, marker_type, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = width
    m.color = color
    return m


def segments_marker(ns, endpoints, frame, stamp, width, color, marker_id=0):
    """LINE_LIST from (n, 2, 2) endpoints; with none, a DELETE (rviz rejects an empty LINE_LIST, and the
    previous one must not linger)."""
    m = _marker(ns, marker_id, Marker.LINE_LIST, frame, stamp, width, color)
    for (x0, y0), (x1, y1) in np.asarray(endpoints, dtype=float).reshape(-1, 2, 2):
        m.points.append(Point(x0, y0, 0.0))
        m.points.append(Point(x1, y1, 0.0))
    if not m.points:
        m.action = Marker.DELETE
    return m


def covariance_ellipse(covariance2, n_sigma=2.0):
    """(semi-axis a, semi-axis b, angle of a [rad]) of the n-sigma ellipse of a 2x2 covariance (eigen-decomposition)."""
    values, vectors = np.linalg.eigh(0.5 * (covariance2 + covariance2.T))
    values = np.clip(values, 0.0, None)
    major = vectors[:, 1]
    return n_sigma * math.sqrt(values[1]), n_sigma * math.sqrt(values[0]), math.atan2(major[1], major[0])


def pose_ellipse_marker(pose, covariance3, frame, stamp, n_sigma=2.0):
    """A flat cylinder: the n-sigma ellipse of the (x, y) covariance, centred on the pose."""
    a, b, angle = covariance_ellipse(np.asarray(covariance3)[:2, :2], n_sigma)
    m = _marker("pose_uncertainty", 0, Marker.CYLINDER, frame, stamp, max(2 * a, 1e-3), _color(0.9, 0.2, 0.9, 0.5))
    m.pose.position.x, m.pose.position.y = pose[0], pose[1]
    m.pose.orientation = quaternion_msg(angle)
    m.scale.y, m.scale.z = max(2 * b, 1e-3), 0.01
    return m


def feature_band_endpoints(features, n_sigma=2.0):
    """Each feature's extent shifted by +-n_sigma * sigma_rho along its normal: a band showing its uncertainty."""
    out = []
    for rho_var, alpha, ends in zip(features.covariance[:, 0, 0], features.alpha, features.extents):
        offset = n_sigma * math.sqrt(max(rho_var, 0.0)) * np.array([math.cos(alpha), math.sin(alpha)])
        out.append(ends + offset)
        out.append(ends - offset)
    return np.asarray(out).reshape(-1, 2, 2)


def slam_markers(features, tentative, scan_lines, pose, pose_covariance, map_frame, base_frame, stamp):
    """MarkerArray: line map (features along their extents), tentative features, this scan's lines (base frame),
    the pose uncertainty ellipse and the features' 2-sigma bands."""
    arr = MarkerArray()
    arr.markers.append(segments_marker("line_map", features.extents, map_frame, stamp, 0.05, _color(0.1, 0.4, 1.0)))
    arr.markers.append(
        segments_marker("tentative_features", tentative.extents, map_frame, stamp, 0.02, _color(0.6, 0.6, 0.6, 0.8))
    )
    if scan_lines is not None:
        arr.markers.append(
            segments_marker("scan_lines", scan_lines.endpoints, base_frame, stamp, 0.03, _color(1.0, 0.5, 0.0))
        )
    arr.markers.append(pose_ellipse_marker(pose, pose_covariance, map_frame, stamp))
    arr.markers.append(
        segments_marker(
            "feature_uncertainty", feature_band_endpoints(features), map_frame, stamp, 0.01, _color(0.1, 0.8, 0.9, 0.7)
        )
    )
    return arr
