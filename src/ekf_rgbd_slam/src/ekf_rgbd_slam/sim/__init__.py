"""A light 2D simulator (no ROS in the core): a world of wall segments, a differential-drive robot with noisy
wheel odometry following a scripted route, and range sensors by vectorized ray casting.

Frames (REP 105, TurtleBot 2 style): `odom -> base_footprint` (wheel odometry), `base_footprint -> base_link`
(static z offset), `base_link -> <sensor frame>` (static mount). Ground truth is given in `map`, the frame of the
robot's start pose (where a SLAM node's map frame starts); `world` poses are the world file's coordinates.
`node` is the rospy bridge and `recorder` writes ROS 1 bags; neither is imported here.
"""

from .robot import DiffDriveRobot, OdometryNoiseConfig, RobotConfig
from .route import FollowerConfig, WaypointFollower, route_length
from .sensors import (
    DepthCamera,
    DepthCameraConfig,
    DepthImage,
    RangeSensor,
    Scan,
    SensorConfig,
    cast_rays,
    depth_points,
    depth_to_mm,
)
from .simulator import Frame, SimConfig, Simulator, load_sim_config, sim_config_path
from .world import FloorConfig, PrismConfig, TableConfig, World, WorldConfig, load_world, world_path
