"""The main job (`make demo`): the office world in the built-in simulator, mapped live by the ROS node.

Starts its own roscore (free port), `roslaunch slam_launch sim.launch rviz:=false` faster than real time, records
the node's ~pose, the odometry and the simulator's ground truth from their topics, asks the node to save its map
(~save_map), and writes the result folder (see outputs.py): map.pgm/map.yaml, lines.yaml, TUM trajectories, map.png,
metrics.json. Prints a summary.

    python3 -m ekf_rgbd_slam.demo [--sensor kinect] [--world office] [--speed 4] [--seed 0] [--out output/demo]
"""

import argparse
import os
import signal
import sys
import tempfile
import time

from ekf_rgbd_slam import outputs
from ekf_rgbd_slam.rosprocess import RosMaster, init_test_node, wait_for


class TopicRecorder:
    """(stamp, x, y, yaw) rows of the estimate, odometry and ground truth, and the node's step times."""

    def __init__(self, rospy, node_ns):
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from std_msgs.msg import Bool, Float64
        from ekf_rgbd_slam.conversions import pose2_from_pose

        self.estimate, self.odometry, self.ground_truth, self.step_seconds = [], [], [], []
        self.done = False

        def row(store):
            return lambda msg: store.append((msg.header.stamp.to_sec(),) + tuple(pose2_from_pose(msg.pose.pose)))

        self.subscribers = [
            rospy.Subscriber(node_ns + "/pose", PoseWithCovarianceStamped, row(self.estimate), queue_size=1000),
            rospy.Subscriber("/odom", Odometry, row(self.odometry), queue_size=1000),
            rospy.Subscriber("/ground_truth", Odometry, row(self.ground_truth), queue_size=1000),
            rospy.Subscriber(
                node_ns + "/processing_time", Float64, lambda m: self.step_seconds.append(m.data), queue_size=1000
            ),
            rospy.Subscriber("/simulator/done", Bool, self._on_done, queue_size=1),
        ]

    def _on_done(self, msg):
        self.done = self.done or msg.data


def run_demo(sensor="kinect", world="office", speed=4.0, seed=0, out_dir="output/demo", timeout=900.0):
    master = RosMaster()
    try:
        launch = master.spawn(
            [
                "roslaunch",
                "slam_launch",
                "sim.launch",
                "rviz:=false",
                "sensor:=" + sensor,
                "world:=" + world,
                "speed:=%g" % speed,
                "seed:=%d" % seed,
            ],
            "sim_launch",
        )
        rospy = init_test_node(master, "demo_recorder")
        recorder = TopicRecorder(rospy, "/ekf_rgbd_slam")
        wall0 = time.time()
        print(
            "demo: simulating the %s world with the %s sensor at %gx real time (logs: %s)"
            % (world, sensor, speed, master.home)
        )
        last_report = wall0
        while not recorder.done:
            if launch.poll() is not None:
                raise RuntimeError("sim.launch exited early; see %s" % launch.log_path)
            if time.time() - wall0 > timeout:
                raise RuntimeError("the route did not finish within %.0f s; see %s" % (timeout, launch.log_path))
            if time.time() - last_report > 15.0 and recorder.ground_truth:
                last_report = time.time()
                print(
                    "demo: sim time %.0f s, %d poses estimated"
                    % (recorder.ground_truth[-1][0] - recorder.ground_truth[0][0], len(recorder.estimate))
                )
            time.sleep(0.5)
        time.sleep(1.0)  # let the last messages arrive
        wall = time.time() - wall0
        return finish(rospy, recorder, out_dir, world, sensor, wall)
    finally:
        master.close()


def finish(rospy, recorder, out_dir, world, sensor, wall):
    from map_msgs.srv import SaveMap
    from std_msgs.msg import String
    from slam_core.ekf import EkfSlam
    from ekf_rgbd_slam import mapio
    from slam_core.grid import GridInfo

    # Under the node's ROS_HOME (the demo master's): ~save_map writes nowhere else by default.
    staging = tempfile.mkdtemp(prefix="demo_map_", dir=os.environ["ROS_HOME"])
    rospy.wait_for_service("/ekf_rgbd_slam/save_map", timeout=30)
    rospy.ServiceProxy("/ekf_rgbd_slam/save_map", SaveMap)(String(os.path.join(os.path.basename(staging), "map")))
    data, width, height, resolution, origin = mapio.load_map_as_map_server(os.path.join(staging, "map.yaml"))
    occupancy = (data, GridInfo(width, height, resolution, origin[0], origin[1]))
    slam = EkfSlam.load(os.path.join(staging, "map.ekf.npz"))
    estimate = outputs.trajectory_of(recorder.estimate)
    odometry = outputs.trajectory_of(recorder.odometry)
    ground_truth = outputs.trajectory_of(recorder.ground_truth)
    steps = sorted(recorder.step_seconds)
    metrics = {
        "world": world,
        "sensor": sensor,
        "wall_time_s": wall,
        "sim_time_s": ground_truth.stamps[-1] - ground_truth.stamps[0],
        "scans_processed": len(recorder.estimate),
        "mean_step_ms": 1e3 * sum(steps) / len(steps) if steps else float("nan"),
        "p99_step_ms": 1e3 * steps[int(0.99 * (len(steps) - 1))] if steps else float("nan"),
    }
    result = outputs.write_results(
        out_dir,
        occupancy,
        slam,
        estimate,
        odometry,
        ground_truth,
        metrics,
        "ekf_rgbd_slam demo: %s world, %s sensor" % (world, sensor),
    )
    return result


def print_summary(result):
    m = result["metrics"]
    print("")
    print(
        "ekf_rgbd_slam demo: %s world, %s sensor, %.0f s simulated in %.0f s"
        % (m["world"], m["sensor"], m["sim_time_s"], m["wall_time_s"])
    )
    print("  route            %.1f m" % m["ground_truth_length"])
    print(
        "  ATE RMSE         estimate %.3f m   odometry %.3f m   (ratio %.2f)"
        % (m["ate_rmse_estimate"], m["ate_rmse_odometry"], m["ate_ratio"])
    )
    print(
        "  map              %d line features (+%d tentative), final entropy %.2f"
        % (m["features"], m["tentative_features"], m["final_entropy"])
    )
    print(
        "  per scan         %.2f ms mean, %.2f ms p99 (%d scans)"
        % (m["mean_step_ms"], m["p99_step_ms"], m["scans_processed"])
    )
    print("  files in %s: %s" % (os.path.abspath(result["out_dir"]), ", ".join(result["files"])))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sensor", default="kinect", help="kinect | lds | lidar270 | sick_lms")
    parser.add_argument("--world", default="office", help="office | corridor | a world YAML")
    parser.add_argument("--speed", type=float, default=4.0, help="simulated seconds per wall-clock second")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="output/demo")
    args = parser.parse_args(argv)
    # SIGTERM (kill, a CI timeout) must run the cleanup too: roscore and roslaunch live in their own sessions.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        result = run_demo(args.sensor, args.world, args.speed, args.seed, args.out)
    except RuntimeError as err:
        print("demo failed: %s" % err, file=sys.stderr)
        return 1
    print_summary(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
