"""The install space alone runs everything: `catkin_make install` into a fresh folder, moved away from the
workspace and used with a clean environment that sources only its setup.bash (no devel, build or src on any
path). From there: the simulator + SLAM node (sim.launch, headless) and the tools via rosrun.

The PyPI-only modules (rosbags, tqdm, evo: rosdep's *-pip keys on a robot) come from the workspace venv's
site-packages, the one thing taken from outside the install space.
"""

import json
import os
import shutil
import signal
import subprocess
import sysconfig

import pytest

from conftest import REPO
from ekf_rgbd_slam.rosprocess import free_port

pytestmark = pytest.mark.ros  # the install space's sim.launch, in real time


class InstallSpace:
    def __init__(self, root, work):
        self.root = root
        self.work = work
        self.env = dict(clean_environment(work), PIP_SITE=sysconfig.get_paths()["purelib"])

    def command(self, script, pip=True):
        """bash -c SCRIPT after sourcing the install space only (and with pip, the venv's PyPI modules: the
        tools need them, the nodes do not)."""
        pip_path = ' && export PYTHONPATH="$PYTHONPATH:$PIP_SITE"' if pip else ""
        return ["bash", "-c", 'source "%s/setup.bash"%s && %s' % (self.root, pip_path, script)]

    def run(self, script, timeout=300):
        result = subprocess.run(
            self.command(script),
            env=self.env,
            cwd=str(self.work),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            universal_newlines=True,
            timeout=timeout,
        )
        assert result.returncode == 0, "%s failed:\n%s" % (script, result.stdout[-4000:])
        return result.stdout


def clean_environment(work):
    """What a fresh login on the robot has: no workspace sourced (on Noetic: /opt/ros/noetic/setup.bash)."""
    return {
        "PATH": "/usr/local/bin:/usr/bin:/bin",
        "HOME": str(work),
        "ROS_HOME": str(work / "ros"),
        "LANG": "C.UTF-8",
        "PYTHONUNBUFFERED": "1",
    }


@pytest.fixture(scope="module")
def install_space(tmp_path_factory):
    """catkin_make install from a clean environment into its own build folder (build_install/, kept for fast
    reruns), so that nothing of the devel space is configured in; DESTDIR gives a fresh tree every time."""
    work = tmp_path_factory.mktemp("install_space")
    build = REPO / "build_install"
    staging = work / "staging"
    underlay = "source /opt/ros/noetic/setup.bash && " if os.path.exists("/opt/ros/noetic/setup.bash") else ""
    # The compiler cache of scripts/setup.sh: same sources, same flags, so the core's objects are cache hits.
    ccache = {"CCACHE_DIR": os.environ.get("CCACHE_DIR", str(REPO / "build_ccache"))} if shutil.which("ccache") else {}
    launcher = " -DCMAKE_CXX_COMPILER_LAUNCHER=ccache" if ccache else ""
    result = subprocess.run(
        [
            "bash",
            "-c",
            underlay + 'exec catkin_make install --build "$1" -DCATKIN_DEVEL_PREFIX="$1/devel" '
            '-DCMAKE_INSTALL_PREFIX="$1/install" -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 -j2'
            + launcher,
            "catkin_make",
            str(build),
        ],
        cwd=str(REPO),
        env=dict(clean_environment(work), DESTDIR=str(staging), **ccache),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
        timeout=1200,
    )
    assert result.returncode == 0, result.stdout[-6000:]
    root = work / "install"
    shutil.move(str(staging) + str(build / "install"), str(root))
    shutil.rmtree(str(staging))
    return InstallSpace(root, work)


def test_nothing_comes_from_the_workspace(install_space):
    out = install_space.run(
        'python3 -c "import sys, ekf_rgbd_slam.sim, slam_core._core, rospkg; '
        'print(ekf_rgbd_slam.sim.__file__); print(slam_core._core.__file__); '
        'print(rospkg.RosPack().get_path(\'slam_launch\')); print(sys.path)" && '
        'echo "$ROS_PACKAGE_PATH" && rospack find ekf_rgbd_slam'
    )
    lines = out.splitlines()
    root = str(install_space.root)
    assert all(line.startswith(root) for line in lines[:3] + lines[-1:]), out
    for hidden in ("src", "devel", "build"):
        assert str(REPO / hidden) not in out, out
    programs = sorted(os.listdir(str(install_space.root / "lib" / "ekf_rgbd_slam")))
    assert {
        "ekf_rgbd_slam_node",
        "ekf_rgbd_slam_sim",
        "slam_offline",
        "carmen_to_bag",
        "score_trajectory",
        "score_map",
        "sim_record",
        "calibrate_odometry",
    } <= set(programs)
    share = install_space.root / "share"
    for folder in (
        "ekf_rgbd_slam/launch",
        "ekf_rgbd_slam/config",
        "ekf_rgbd_slam/rviz",
        "ekf_rgbd_slam/worlds",
        "slam_launch/launch",
    ):
        assert any((share / folder).iterdir()), folder


def test_tools_by_rosrun(install_space):
    out = install_space.run(
        "rosrun ekf_rgbd_slam sim_record --world office --sensor kinect --duration 20 -o small.bag --tum gt.tum && "
        "rosrun ekf_rgbd_slam slam_offline small.bag --out run --ground-truth-tum gt.tum --no-progress && "
        "rosrun ekf_rgbd_slam score_trajectory run/trajectory_estimate.tum --reference gt.tum --json score.json && "
        "rosrun ekf_rgbd_slam score_map run/map.yaml run/trajectory_estimate.tum --world office --reference gt.tum "
        "--no-reference-row --no-progress --json map_score.json"
    )
    work = install_space.work
    metrics = json.loads((work / "run" / "metrics.json").read_text())
    assert metrics["scans_processed"] > 150, out
    assert metrics["ate_rmse_estimate"] < 0.2, out
    score = json.loads((work / "score.json").read_text())
    assert score["ate"]["rmse"] == pytest.approx(metrics["ate_rmse_estimate"], abs=0.05), out
    (row,) = json.loads((work / "map_score.json").read_text())["rows"]
    assert row["occupied"] > 500 and row["mean"] < 0.2, out  # 20 s of the office: walls drawn where they are


def test_carmen_to_bag_by_rosrun(install_space, shared_data):
    head = install_space.work / "orebro_head.log"
    with open(str(shared_data / "carmen" / "orebro.log")) as log:
        head.write_text("".join(line for _, line in zip(range(60), log)))
    out = install_space.run(
        "rosrun ekf_rgbd_slam carmen_to_bag --flaser-max-range 32.7 --no-progress "
        "orebro_head.log orebro_head.bag && rosbag info orebro_head.bag"
    )
    assert "/scan" in out and "sensor_msgs/LaserScan" in out


def test_sim_launch_headless(install_space):
    port = free_port()
    env = dict(install_space.env, ROS_MASTER_URI="http://127.0.0.1:%d" % port, ROS_HOSTNAME="127.0.0.1")
    log_path = install_space.work / "sim_launch.log"
    with open(str(log_path), "w") as log:
        launch = subprocess.Popen(
            install_space.command("exec roslaunch -p %d slam_launch sim.launch rviz:=false speed:=2" % port, pip=False),
            env=env,
            cwd=str(install_space.work),
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            probe = subprocess.run(
                install_space.command(
                    "until rosservice list >/dev/null 2>&1; do sleep 0.5; done && "
                    "rostopic echo -n 1 /ekf_rgbd_slam/pose/pose/pose/position && "
                    "rostopic echo -n 1 /map_metadata && rosservice call /dynamic_map | head -c 2000",
                    pip=False,
                ),
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                universal_newlines=True,
                timeout=120,
            )
        finally:
            os.killpg(launch.pid, signal.SIGINT)
            launch.wait(30)
    output = log_path.read_text()
    assert probe.returncode == 0, probe.stdout + output[-4000:]
    assert "resolution: 0.05" in probe.stdout and "width:" in probe.stdout
    assert "Traceback" not in output and "process has died" not in output, output[-4000:]
