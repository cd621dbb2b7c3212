"""Message <-> numpy conversions with real ROS message classes (no master)."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import Quaternion, Transform, Vector3
from sensor_msgs.msg import LaserScan

import rospy
from ekf_rgbd_slam import conversions
from ekf_rgbd_slam.odometry_buffer import OdometryBuffer, SampleTimes
from conftest import array_equal_nan
from slam_core import LineExtractor


def quaternion_rpy(roll, pitch, yaw):
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quaternion(
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def test_scan_from_msg_keeps_invalid_values():
    msg = LaserScan(
        angle_min=-1.0, angle_increment=0.5, range_min=0.1, range_max=5.0, ranges=[1.0, float("nan"), float("inf"), 7.0]
    )
    msg.header.stamp = rospy.Time(12, 500000000)
    scan = conversions.scan_from_msg(msg)
    assert scan.stamp == 12.5 and scan.ranges.dtype == np.float32
    assert np.isnan(scan.ranges[1]) and np.isinf(scan.ranges[2])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.9, math.pi])
def test_level_mount(yaw):
    mount, tilt = conversions.mount_from_transform(Transform(Vector3(0.1, -0.2, 0.3), quaternion_rpy(0, 0, yaw)))
    assert not mount.upside_down and tilt == pytest.approx(0.0, abs=1e-9)
    assert (mount.x, mount.y) == (0.1, -0.2)
    assert math.cos(mount.theta - yaw) == pytest.approx(1.0)


def test_upside_down_mount_mirrors_beams():
    """A sensor rolled by pi sees a wall on the robot's left (y = +1) at negative beam angles."""
    mount, tilt = conversions.mount_from_transform(Transform(Vector3(0, 0, 0), quaternion_rpy(math.pi, 0, 0)))
    assert mount.upside_down and tilt == pytest.approx(0.0, abs=1e-9)
    angles = -math.pi / 2 + math.radians(1.0) * np.arange(181)
    with np.errstate(divide="ignore"):
        ranges = np.where(np.sin(-angles) > 0.05, 1.0 / np.sin(-angles), np.inf)  # wall y = +1 in the base frame
    lines = LineExtractor().extract(
        ranges,
        -math.pi / 2,
        math.radians(1.0),
        0.05,
        30.0,
        sensor_pose=(mount.x, mount.y, mount.theta),
        upside_down=mount.upside_down,
    )
    assert len(lines) == 1
    assert lines.rho[0] == pytest.approx(1.0, abs=1e-6)
    assert lines.alpha[0] == pytest.approx(math.pi / 2, abs=1e-6)


def test_tilt_is_reported():
    _, tilt = conversions.mount_from_transform(Transform(Vector3(0, 0, 0), quaternion_rpy(0, 0.3, 0)))
    assert tilt == pytest.approx(0.3)


def test_covariance_ellipse_axes():
    a, b, angle = conversions.covariance_ellipse(np.diag([4.0, 1.0]), n_sigma=2.0)
    assert (a, b) == pytest.approx((4.0, 2.0))
    assert math.sin(angle) == pytest.approx(0.0, abs=1e-12)
    rot = np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]])
    a, b, angle = conversions.covariance_ellipse(rot @ np.diag([9.0, 1.0]) @ rot.T, n_sigma=1.0)
    assert (a, b) == pytest.approx((3.0, 1.0))
    assert math.tan(angle) == pytest.approx(math.tan(0.5))


def test_pose_with_covariance_layout():
    cov = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    msg = conversions.pose_with_covariance_msg((1.0, 2.0, 0.5), cov, "map", rospy.Time(1))
    cov6 = np.array(msg.pose.covariance).reshape(6, 6)
    assert cov6[0, 0] == 1.0 and cov6[1, 1] == 2.0 and cov6[5, 5] == 3.0 and cov6[0, 5] == 0.2 and cov6[2, 2] == 0.0
    assert conversions.yaw_from_quaternion_msg(msg.pose.pose.orientation) == pytest.approx(0.5)


def test_odometry_buffer_interpolates_on_se2():
    buf = OdometryBuffer()
    buf.add(1.0, (0.0, 0.0, 0.0))
    buf.add(2.0, (1.0, 0.0, math.pi / 2))
    mid = buf.interpolate(1.5)
    assert mid[2] == pytest.approx(math.pi / 4)
    assert buf.interpolate(0.5) is None
    assert buf.interpolate(2.02)[0] == pytest.approx(1.0)
    assert buf.interpolate(3.0) is None
    buf.add(0.1, (5.0, 5.0, 0.0))  # time moved backwards by more than 1 s: a new run
    assert buf.interpolate(2.0) is None and buf.interpolate(0.1)[0] == 5.0


def test_sample_times_bracket_a_stamp_between_samples():
    times = SampleTimes(max_age=10.0)
    for t in (1.0, 1.1, 1.2, 5.0):
        times.add(t)
    assert times.bracket(1.15) == (1.1, 1.2)
    assert times.bracket(3.0) == (1.2, 5.0)  # inside an outage: the caller sees 3.8 s without odometry
    assert times.bracket(1.1) is None and times.bracket(0.5) is None and times.bracket(5.5) is None
    times.add(4.5)  # older than the newest by less than 1 s: ignored
    times.add(14.0)  # 1.x are now older than max_age
    assert times.bracket(3.0) is None and times.bracket(9.0) == (5.0, 14.0)
    times.add(0.5)  # time moved backwards by more than 1 s: a new run
    assert times.bracket(9.0) is None


def _image(array, encoding, big_endian=False, pad=0):
    from sensor_msgs.msg import Image

    dt = array.dtype.newbyteorder(">" if big_endian else "<")
    rows = [np.ascontiguousarray(row.astype(dt)).tobytes() + b"\0" * pad for row in array]
    return Image(
        height=array.shape[0],
        width=array.shape[1],
        encoding=encoding,
        is_bigendian=int(big_endian),
        step=array.shape[1] * array.dtype.itemsize + pad,
        data=b"".join(rows),
    )


@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize("pad", [0, 6])
def test_depth_image_to_array_16uc1_and_32fc1(big_endian, pad):
    mm = np.arange(12, dtype=np.uint16).reshape(3, 4) * 500
    out = conversions.depth_image_to_array(_image(mm, "16UC1", big_endian, pad))
    assert out.dtype == np.uint16 and np.array_equal(out, mm)
    metres = (mm / 1000.0).astype(np.float32)
    metres[1, 2] = np.nan
    out = conversions.depth_image_to_array(_image(metres, "32FC1", big_endian, pad))
    assert out.dtype == np.float32 and array_equal_nan(out, metres)


def test_depth_image_rejects_bad_input():
    with pytest.raises(ValueError, match="rgb8"):
        conversions.depth_image_to_array(_image(np.zeros((2, 2), np.uint16), "rgb8"))
    short = _image(np.zeros((2, 2), np.uint16), "16UC1")
    short.data = short.data[:-1]
    with pytest.raises(ValueError, match="does not hold"):
        conversions.depth_image_to_array(short)


def _cloud(xyz, big_endian=False, pad_row=0, order=("x", "y", "z"), step=16):
    """An organized PointCloud2 of (H, W, 3) points: fields in `order` at 4-byte offsets, then padding (rgb, ...)."""
    from sensor_msgs.msg import PointCloud2, PointField

    height, width, _ = xyz.shape
    f4 = ">f4" if big_endian else "<f4"
    record = np.zeros((height, width, step // 4), dtype=f4)
    for i, name in enumerate(order):
        record[..., i] = xyz[..., "xyz".index(name)]
    rows = [row.tobytes() + b"\xff" * pad_row for row in record]
    fields = [PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, name in enumerate(order)]
    return PointCloud2(
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big_endian,
        point_step=step,
        row_step=width * step + pad_row,
        data=b"".join(rows),
        is_dense=False,
    )


@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize("pad_row", [0, 12])
@pytest.mark.parametrize("order, step", [(("x", "y", "z"), 16), (("z", "x", "y"), 32), (("x", "y", "z"), 12)])
def test_cloud_points_honours_offsets_steps_and_byte_order(big_endian, pad_row, order, step):
    xyz = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3) * 0.25
    xyz[1, 1] = np.nan
    out = conversions.cloud_points(_cloud(xyz, big_endian, pad_row, order, step))
    assert out.dtype == np.float32 and out.shape == (6, 3)
    assert array_equal_nan(out, xyz.reshape(-1, 3))


def test_cloud_points_rejects_bad_layouts():
    from sensor_msgs.msg import PointField

    xyz = np.zeros((2, 2, 3), np.float32)
    for edit, match in [
        (lambda m: m.fields.pop(), "no z field"),
        (lambda m: setattr(m.fields[0], "datatype", PointField.FLOAT64), "field x has datatype 8"),
        (lambda m: setattr(m.fields[1], "count", 3), "field y has datatype 7 and count 3"),
        (lambda m: setattr(m, "point_step", 10), "field z at byte 8 does not fit in point_step 10"),
        (lambda m: setattr(m, "row_step", 16), "row_step 16"),
        (lambda m: setattr(m, "data", m.data[:-1]), "does not hold 2x2 points"),
    ]:
        msg = _cloud(xyz)
        edit(msg)
        with pytest.raises(ValueError, match=match):
            conversions.cloud_points(msg)
    empty = _cloud(np.zeros((0, 0, 3), np.float32))
    assert conversions.cloud_points(empty).shape == (0, 3)


def test_camera_intrinsics_and_transform_matrix():
    from sensor_msgs.msg import CameraInfo

    info = CameraInfo(K=[525.0, 0, 319.5, 0, 526.0, 239.5, 0, 0, 1])
    assert conversions.camera_intrinsics(info) == (525.0, 526.0, 319.5, 239.5)
    with pytest.raises(ValueError, match="intrinsics"):
        conversions.camera_intrinsics(CameraInfo())
    m = conversions.transform_matrix(Transform(Vector3(1, 2, 3), quaternion_rpy(0, 0, math.pi / 2)))
    np.testing.assert_allclose(m @ [1, 0, 0, 1], [1, 3, 3, 1], atol=1e-12)


def test_occupancy_grid_msg_is_byte_identical_to_the_plain_message():
    import io
    from nav_msgs.msg import OccupancyGrid
    from slam_core.grid import GridInfo

    data = np.array([-1, 0, 100, 0, -1, 100], dtype=np.int8)
    msg = conversions.occupancy_grid_msg(data, GridInfo(3, 2, 0.05, -1.0, 2.0), "map", rospy.Time(7))
    plain = OccupancyGrid(header=msg.header, info=msg.info, data=data.tolist())
    fast, slow = io.BytesIO(), io.BytesIO()
    msg.serialize(fast)
    plain.serialize(slow)
    assert fast.getvalue() == slow.getvalue()
    back = OccupancyGrid()
    back.deserialize(fast.getvalue())
    assert list(back.data) == data.tolist() and back.info.origin.position.y == 2.0


def test_one_yaw_quaternion_pair_and_one_angle_convention():
    from ekf_rgbd_slam.yaw_quaternion import quaternion_from_yaw, yaw_from_quaternion
    from slam_core.geometry import between, wrap_angle

    for yaw in (0.0, 0.3, -2.0, math.pi, 3.0 * math.pi):
        assert yaw_from_quaternion(*quaternion_from_yaw(yaw)) == pytest.approx(wrap_angle(yaw), abs=1e-12)
    yaws = np.array([0.3, -2.0, 3.0])
    np.testing.assert_array_equal(np.array(quaternion_from_yaw(yaws)).T, [quaternion_from_yaw(y) for y in yaws])
    # (-pi, pi]: +pi stays, -pi becomes +pi; arrays get the core's function element by element
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi
    angles = np.array([[-math.pi, 0.5], [7.0, -7.0]])
    np.testing.assert_array_equal(wrap_angle(angles), [[wrap_angle(a) for a in row] for row in angles])
    a, b = np.array([[1.0, 2.0, 0.5], [0.0, -1.0, 3.0]]), np.array([[2.0, 2.0, -0.5], [1.0, 1.0, -3.0]])
    np.testing.assert_array_equal(between(a, b), [between(p, q) for p, q in zip(a, b)])


def test_message_builders():
    stamp = rospy.Time(3, 5)
    tf = conversions.transform_msg(
        "base_link", "camera", (0.1, 0.2, 0.0), stamp, z=0.3, quaternion=(-0.5, 0.5, -0.5, 0.5)
    )
    assert (tf.header.frame_id, tf.child_frame_id, tf.header.stamp) == ("base_link", "camera", stamp)
    assert (tf.transform.translation.z, tf.transform.rotation.w) == (0.3, 0.5)
    planar = conversions.transform_msg("odom", "base", (1.0, 2.0, 0.7), stamp)
    np.testing.assert_allclose(conversions.pose2_from_transform(planar.transform), (1.0, 2.0, 0.7))
    odom = conversions.odometry_msg("odom", "base", (1.0, 2.0, -0.7), (0.4, 0.1), stamp)
    np.testing.assert_allclose(conversions.pose2_from_pose(odom.pose.pose), (1.0, 2.0, -0.7))
    assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) == (0.4, 0.1)
    scan = conversions.laser_scan_msg("laser", stamp, -1.0, 0.5, [1.0, 2.0, 3.0], 0.1, 5.0)
    assert scan.angle_max == 0.0 and conversions.scan_from_msg(scan).ranges.tolist() == [1.0, 2.0, 3.0]
