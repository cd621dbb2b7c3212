"""The fixed-step simulator core (no ROS): world + robot + route follower (or cmd_vel) + one range sensor
(+ an optional depth camera).

Every step of dt [s] yields a Frame (odometry rate = 1/dt); every round(1/(rate*dt)) steps the Frame carries a
Scan taken at the step's true pose, and likewise a DepthImage at the depth camera's rate when it is enabled.
Sim time is start_time + k*dt (k integer, no drift). Randomness comes from streams spawned from `seed`
(odometry, sensor, depth camera), so a run is a pure function of its config.
"""

import dataclasses
import math
from typing import Optional, Tuple

import numpy as np
from slam_core.geometry import between

from ekf_rgbd_slam.typed_config import ConfigError, load_yaml

from .robot import DiffDriveRobot, OdometryNoiseConfig, RobotConfig
from .route import FollowerConfig, WaypointFollower
from .sensors import Q_BODY_OPTICAL, DepthCamera, DepthCameraConfig, DepthImage, RangeSensor, Scan, SensorConfig
from .world import load_world, package_path

# frame and topic names shared by the node and the recorder
MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_footprint"
BASE_LINK_FRAME = "base_link"


@dataclasses.dataclass(frozen=True)
class SimConfig:
    world: str = "office"  # shipped world name (worlds/NAME.yaml) or a path to a world YAML
    seed: int = 0
    dt: float = 0.02  # physics and odometry step [s] (50 Hz, like a Kobuki)
    start_time: float = 100.0  # sim time of the first frame [s]; > 0 so that time 0 never means "unset"
    use_route: bool = True  # follow the world's route; False = stand still until a cmd_vel arrives
    laps: int = 1  # route laps
    duration: float = 0.0  # stop after this much sim time [s]; 0 = when the route is finished
    cmd_vel_timeout: float = 0.5  # a manual command older than this stops the robot [s]
    robot: RobotConfig = RobotConfig()
    odometry_noise: OdometryNoiseConfig = OdometryNoiseConfig()
    follower: FollowerConfig = FollowerConfig()
    sensor: SensorConfig = SensorConfig()
    depth_camera: DepthCameraConfig = DepthCameraConfig()

    def __post_init__(self):
        if self.dt <= 0.0 or self.laps < 1 or self.duration < 0.0 or self.start_time < 0.0:
            raise ValueError("need dt > 0, laps >= 1, duration >= 0, start_time >= 0")
        for name, rate in (("sensor", self.sensor.rate), ("depth_camera", self.depth_camera.rate)):
            steps = 1.0 / (rate * self.dt)
            if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
                raise ValueError("%s.rate (%g Hz) must divide the step rate 1/dt (%g Hz)" % (name, rate, 1.0 / self.dt))
        cam = self.depth_camera
        if cam.enabled and cam.frame_id == self.sensor.frame_id and cam.mount != self.sensor.mount:
            raise ValueError("sensor and depth_camera share frame %s but not their mount" % cam.frame_id)


def static_transform_specs(config):
    """(parent, child, x, y, z, yaw, quaternion or None) of every static transform, shared with the recorder."""
    mx, my, mz, myaw = config.sensor.mount
    specs = [
        (BASE_FRAME, BASE_LINK_FRAME, 0.0, 0.0, config.robot.base_link_z, 0.0, None),
        (BASE_LINK_FRAME, config.sensor.frame_id, mx, my, mz, myaw, None),
    ]
    cam = config.depth_camera
    if cam.enabled:
        cx, cy, cz, cyaw = cam.mount
        if cam.frame_id != config.sensor.frame_id:
            specs.append((BASE_LINK_FRAME, cam.frame_id, cx, cy, cz, cyaw, None))
        specs.append((cam.frame_id, cam.optical_frame_id, 0.0, 0.0, 0.0, 0.0, Q_BODY_OPTICAL))
    return specs


def sim_config_path(sensor):
    """The shipped config/sim_SENSOR.yaml (kinect, lds, lidar270, sick_lms, ...)."""
    return package_path("config", "sim_%s.yaml" % sensor)


def load_sim_config(path_or_sensor="kinect"):
    """A SimConfig from a YAML path or a shipped sensor name; unknown keys raise ConfigError."""
    path = path_or_sensor if path_or_sensor.endswith(".yaml") else sim_config_path(path_or_sensor)
    try:
        return load_yaml(SimConfig, path)
    except (IOError, OSError) as err:
        raise ConfigError("cannot read sim config %s: %s" % (path, err))


@dataclasses.dataclass(frozen=True)
class Frame:
    stamp: float  # sim time [s]
    true_pose: Tuple[float, float, float]  # base_footprint in the world file's frame [m, m, rad]
    ground_truth: Tuple[float, float, float]  # base_footprint in `map` (the start pose's frame) [m, m, rad]
    odom_pose: Tuple[float, float, float]  # base_footprint in `odom` from wheel odometry [m, m, rad]
    odom_twist: Tuple[float, float]  # measured (v [m/s], omega [rad/s]) in base_footprint
    true_twist: Tuple[float, float]  # applied (v, omega)
    scan: Optional[Scan]  # None between sensor ticks
    depth: Optional[DepthImage] = None  # None between depth camera ticks or when it is disabled


def stamp_ns(stamp):
    """Sim time [s] -> integer nanoseconds (message stamps)."""
    return int(round(stamp * 1e9))


class Simulator:
    def __init__(self, config=SimConfig(), world=None):
        self.config = config
        self.world = world if world is not None else load_world(config.world)
        # spawn(3)[:2] == spawn(2): adding the camera's stream left the odometry and scan streams unchanged
        odom_seed, sensor_seed, depth_seed = np.random.SeedSequence(config.seed).spawn(3)
        self.robot = DiffDriveRobot(
            config.robot, config.odometry_noise, self.world.start, np.random.default_rng(odom_seed)
        )
        self.sensor = RangeSensor(config.sensor, np.random.default_rng(sensor_seed))
        self.follower = WaypointFollower(self.world.route, config.follower, config.laps)
        self.scan_every = int(round(1.0 / (config.sensor.rate * config.dt)))
        self.scan_segments = self.world.segments_at_height(config.robot.base_link_z + config.sensor.mount[2])
        self.depth_camera = None
        if config.depth_camera.enabled:
            self.depth_camera = DepthCamera(
                config.depth_camera, config.robot.base_link_z, np.random.default_rng(depth_seed)
            )
            self.depth_every = int(round(1.0 / (config.depth_camera.rate * config.dt)))
        self.step_index = 0
        self._manual = None  # (v, omega, stamp) of the last cmd_vel
        self._start = tuple(float(v) for v in self.world.start)

    @property
    def time(self):
        """Sim time of the latest frame [s]."""
        return self.config.start_time + self.step_index * self.config.dt

    @property
    def finished(self):
        c = self.config
        if c.duration > 0.0:
            return self.step_index * c.dt >= c.duration - 1e-9
        if self._manual is not None or not c.use_route:
            return False
        return self.follower.done and self.robot.velocity == (0.0, 0.0)

    def set_cmd_vel(self, v, omega):
        """A manual command [m/s, rad/s]; from now on it overrides the route."""
        self._manual = (float(v), float(omega), self.time)

    def _command(self):
        if self._manual is not None:
            v, w, stamp = self._manual
            return (v, w) if self.time - stamp <= self.config.cmd_vel_timeout else (0.0, 0.0)
        if self.config.use_route:
            return self.follower.command(self.robot.true_pose)
        return 0.0, 0.0

    def first_frame(self):
        """The frame at start_time before any motion (with a scan)."""
        return self._frame(with_scan=True, with_depth=True)

    def step(self):
        """Advance one dt and return the new Frame."""
        v, w = self._command()
        x, y, _ = self.robot.true_pose
        self.robot.step(v, w, self.config.dt, self.world.floor_scale_error(x, y))
        self.step_index += 1
        return self._frame(
            with_scan=self.step_index % self.scan_every == 0,
            with_depth=self.depth_camera is not None and self.step_index % self.depth_every == 0,
        )

    def run(self):
        """first_frame(), then step() until finished."""
        yield self.first_frame()
        while not self.finished:
            yield self.step()

    def _frame(self, with_scan, with_depth):
        r = self.robot
        scan = self.sensor.measure(r.true_pose, self.scan_segments) if with_scan else None
        depth = self.depth_camera.measure(r.true_pose, self.world) if with_depth and self.depth_camera else None
        return Frame(
            stamp=self.time,
            true_pose=r.true_pose,
            ground_truth=tuple(between(self._start, r.true_pose)),
            odom_pose=r.odom_pose,
            odom_twist=r.odom_twist,
            true_twist=r.velocity,
            scan=scan,
            depth=depth,
        )
