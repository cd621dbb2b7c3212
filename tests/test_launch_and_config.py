"""Every shipped launch file resolves (roslaunch --nodes, roslaunch-check), every shipped YAML loads strictly, an
unknown key fails naming it, and the rviz config is portable (no absolute paths, only relative topics)."""

import glob
import os
import subprocess

import pytest
import yaml

from conftest import REPO, edited_yaml

roslaunch = pytest.importorskip("roslaunch")
from roslaunch.config import ROSLaunchConfig  # noqa: E402
from roslaunch.xmlloader import XmlLoader  # noqa: E402

from ekf_rgbd_slam.config import config_dir, load_config  # noqa: E402
from ekf_rgbd_slam.sim.simulator import load_sim_config  # noqa: E402
from ekf_rgbd_slam.sim.world import load_world  # noqa: E402
from ekf_rgbd_slam.typed_config import ConfigError  # noqa: E402

PKG = REPO / "src" / "ekf_rgbd_slam"
LAUNCH = REPO / "src" / "slam_launch" / "launch"
RVIZ = PKG / "rviz" / "ekf_rgbd_slam.rviz"
ROSLAUNCH_CHECK = "/usr/share/roslaunch/scripts/roslaunch-check"

# launch file -> (args it needs, nodes it starts, the SLAM node's name)
LAUNCH_FILES = {
    PKG / "launch" / "ekf_rgbd_slam.launch": ([], ["/ekf_rgbd_slam"], "/ekf_rgbd_slam"),
    PKG / "launch" / "includes" / "gmapping.launch.xml": ([], ["/slam_gmapping"], "/slam_gmapping"),
    LAUNCH / "robot.launch": ([], ["/ekf_rgbd_slam"], "/ekf_rgbd_slam"),
    LAUNCH / "bag.launch": (["bag:=/tmp/x.bag"], ["/player", "/ekf_rgbd_slam"], "/ekf_rgbd_slam"),
    LAUNCH / "sim.launch": (["rviz:=false"], ["/simulator", "/ekf_rgbd_slam"], "/ekf_rgbd_slam"),
    LAUNCH / "gmapping_demo.launch": ([], ["/slam_gmapping"], "/slam_gmapping"),
    LAUNCH / "offboard_workstation.launch": (["rviz:=false"], ["/ekf_rgbd_slam"], "/ekf_rgbd_slam"),
}
OFFBOARD_ROBOT = LAUNCH / "offboard_robot.launch"  # the robot side: no SLAM node, checked on its own
RVIZ_INCLUDE = LAUNCH / "includes" / "rviz.launch.xml"  # rviz only, no SLAM node: checked on its own
SLAM_CONFIGS = sorted(
    p for p in glob.glob(os.path.join(config_dir(), "*.yaml")) if not os.path.basename(p).startswith("sim_")
)
SIM_CONFIGS = sorted(glob.glob(os.path.join(config_dir(), "sim_*.yaml")))
WORLDS = sorted(glob.glob(str(PKG / "worlds" / "*.yaml")))


def test_every_launch_file_is_listed():
    shipped = set(
        glob.glob(str(REPO / "src" / "*" / "launch" / "**" / "*.launch"), recursive=True)
        + glob.glob(str(REPO / "src" / "*" / "launch" / "**" / "*.launch.xml"), recursive=True)
    )
    assert shipped == {str(p) for p in LAUNCH_FILES} | {str(RVIZ_INCLUDE), str(OFFBOARD_ROBOT)}


@pytest.mark.parametrize("args, node", [([], "/simulator"), (["bag:=/tmp/x.bag"], "/player")])
def test_offboard_robot_side_starts_the_stand_in(args, node):
    config = load_launch(OFFBOARD_ROBOT, args)
    assert [n.namespace + n.name for n in config.nodes] == [node]
    assert config.params["/use_sim_time"].value is True


@pytest.mark.parametrize(
    "front_end", ["robot.launch", "sim.launch", "gmapping_demo.launch", "offboard_workstation.launch"]
)
def test_front_ends_start_rviz_on_request(front_end):
    def packages(flag):
        return {n.package for n in load_launch(LAUNCH / front_end, ["rviz:=" + flag]).nodes}

    assert "rviz" in packages("true") and "rviz" not in packages("false")


@pytest.mark.parametrize("node_name", ["ekf_rgbd_slam", "slam_gmapping"])
def test_rviz_follows_the_slam_node_name(node_name):
    """The config's topics of the node (ekf_rgbd_slam/pose, ...) are remapped to the node actually running."""
    with open(str(RVIZ)) as f:
        private = {
            v for k, v in rviz_values(yaml.safe_load(f)) if k.endswith("Topic") and str(v).startswith("ekf_rgbd_slam/")
        }
    assert {"ekf_rgbd_slam/pose", "ekf_rgbd_slam/path", "ekf_rgbd_slam/markers"} <= private
    (rviz,) = [n for n in load_launch(RVIZ_INCLUDE, ["node_name:=" + node_name]).nodes if n.package == "rviz"]
    remaps = dict(rviz.remap_args)
    assert {remaps[t] for t in private} == {node_name + t[len("ekf_rgbd_slam") :] for t in private}


def load_launch(path, args):
    config = ROSLaunchConfig()
    XmlLoader().load(str(path), config, argv=["roslaunch"] + args, verbose=False)
    return config


@pytest.mark.parametrize("path", sorted(LAUNCH_FILES), ids=lambda p: p.name)
def test_roslaunch_nodes(path):
    args, nodes, _ = LAUNCH_FILES[path]
    out = subprocess.run(
        ["roslaunch", "--nodes", str(path)] + args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stdout
    assert sorted(out.stdout.split()) == sorted(nodes)


@pytest.mark.parametrize("path", sorted(LAUNCH_FILES), ids=lambda p: p.name)
def test_roslaunch_check(path, tmp_path):
    args = LAUNCH_FILES[path][0]
    # roslaunch-check takes no launch args: files that need one are checked with -i (ignore unset args).
    cmd = ["/usr/bin/python3", ROSLAUNCH_CHECK, "-o", str(tmp_path / "result.xml")] + (["-i"] if args else [])
    out = subprocess.run(
        cmd + [str(path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, universal_newlines=True, timeout=60
    )
    assert out.returncode == 0 and "passed" in out.stdout, out.stdout


def test_bag_launch_needs_its_bag():
    out = subprocess.run(
        ["roslaunch", "--nodes", str(LAUNCH / "bag.launch")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
        timeout=60,
    )
    assert out.returncode != 0 and "bag" in out.stdout


def node_params(config, node):
    """The node's private parameters as the nested dict rospy.get_param('~') would return."""
    params = {}
    for name, param in config.params.items():
        if name.startswith(node + "/"):
            d = params
            keys = name[len(node) + 1 :].split("/")
            for key in keys[:-1]:
                d = d.setdefault(key, {})
            d[keys[-1]] = param.value
    return params


@pytest.mark.parametrize("path", sorted(LAUNCH_FILES), ids=lambda p: p.name)
def test_launch_parameters_load_strictly(path):
    """What each launch file hands the node loads with the node's own strict loader; frames are the usual ones."""
    args, _, node = LAUNCH_FILES[path]
    config = load_launch(path, args)
    params = node_params(config, node)
    slam, _ignored = load_config(params)
    assert (slam.map_frame, slam.odom_frame) == ("map", "odom")
    # Every front-end's default config is kinect.yaml (base_footprint); empty frame args leave the YAML's frames.
    assert slam.base_frame == "base_footprint"
    if path.name in ("bag.launch", "sim.launch"):
        assert config.params["/use_sim_time"].value is True
    slam_nodes = [n for n in config.nodes if n.type == "ekf_rgbd_slam_node"]
    assert len(slam_nodes) == 1
    remaps = dict(slam_nodes[0].remap_args)
    assert remaps.get("scan") in ("scan", "/scan")


@pytest.mark.parametrize("path", SLAM_CONFIGS, ids=os.path.basename)
def test_slam_config_loads(path):
    config, ignored = load_config(yaml_path=path)
    assert ignored == []
    assert config.base_frame in ("base_link", "base_footprint")


@pytest.mark.parametrize("path", SIM_CONFIGS, ids=os.path.basename)
def test_sim_config_loads(path):
    config = load_sim_config(path)
    assert config.sensor.num_beams > 0 and config.dt > 0
    assert os.path.basename(path)[len("sim_") : -len(".yaml")] + ".yaml" in map(os.path.basename, SLAM_CONFIGS)


@pytest.mark.parametrize("path", WORLDS, ids=os.path.basename)
def test_world_loads(path):
    assert load_world(path) is not None


def test_shipped_files_found():
    assert len(SLAM_CONFIGS) >= 4 and len(SIM_CONFIGS) >= 3 and len(WORLDS) >= 2


def with_extra_key(path, tmp_path, keys):
    def add_key(data):
        for key in keys[:-1]:
            data = data.setdefault(key, {})
        data[keys[-1]] = 1

    return str(edited_yaml(path, tmp_path / os.path.basename(path), add_key))


@pytest.mark.parametrize(
    "keys", [["no_such_param"], ["ekf", "no_such_ekf_param"], ["grid", "no_such_grid_param"]], ids=".".join
)
@pytest.mark.parametrize("path", SLAM_CONFIGS, ids=os.path.basename)
def test_unknown_key_in_slam_config_is_named(path, keys, tmp_path):
    with pytest.raises(ConfigError) as err:
        load_config(yaml_path=with_extra_key(path, tmp_path, keys))
    assert ".".join(keys) in str(err.value)


@pytest.mark.parametrize("keys", [["no_such_param"], ["sensor", "no_such_sensor_param"]], ids=".".join)
@pytest.mark.parametrize("path", SIM_CONFIGS, ids=os.path.basename)
def test_unknown_key_in_sim_config_is_named(path, keys, tmp_path):
    with pytest.raises(ConfigError) as err:
        load_sim_config(with_extra_key(path, tmp_path, keys))
    assert ".".join(keys) in str(err.value)


@pytest.mark.parametrize("path", WORLDS, ids=os.path.basename)
def test_unknown_key_in_world_is_named(path, tmp_path):
    with pytest.raises(ConfigError) as err:
        load_world(with_extra_key(path, tmp_path, ["no_such_world_key"]))
    assert "no_such_world_key" in str(err.value)


def test_unknown_node_parameter_is_named():
    """A typo in a <param> (not only in a YAML) is caught the same way."""
    with pytest.raises(ConfigError) as err:
        load_config({"map_update_interval": 2.0, "ekf": {"no_such_ekf_param": 1}})
    assert "ekf.no_such_ekf_param" in str(err.value)


def rviz_values(node, key=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from rviz_values(v, str(k))
    elif isinstance(node, list):
        for v in node:
            yield from rviz_values(v, key)
    else:
        yield key, node


def test_rviz_config_portable_and_relative():
    with open(RVIZ) as f:
        config = yaml.safe_load(f)
    values = list(rviz_values(config))
    topics = {v for k, v in values if k.endswith("Topic")}
    assert {"map", "scan", "ekf_rgbd_slam/markers", "ekf_rgbd_slam/path", "ekf_rgbd_slam/pose"} <= topics
    assert not [t for t in topics if str(t).startswith("/")]  # relative: they follow the namespace rviz runs in
    strings = [str(v) for _, v in values if isinstance(v, str)]
    assert not [s for s in strings if s.startswith(("/", "~", "file:", "package:")) or "/home/" in s or "/work/" in s]
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == "map"
    classes = {v for k, v in values if k == "Class"}
    assert {
        "rviz/Map",
        "rviz/LaserScan",
        "rviz/MarkerArray",
        "rviz/Path",
        "rviz/PoseWithCovariance",
        "rviz/TF",
    } <= classes
