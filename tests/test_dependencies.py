"""Every dependency declared exactly: what the code imports (Python), finds (CMake find_package) and starts or
includes (launch files) is in the package's package.xml, and package.xml declares nothing beyond that.

Run dependencies (exec_depend / depend) come from the package's own code and launch files, so an optional tool
is a dependency of the package that uses it (rviz: slam_launch). The tests in tests/ are the ekf_rgbd_slam
package's (registered with catkin there): what they import beyond the run dependencies is a test_depend.
"""

import ast
import importlib.util
import os
import re
import sys
import sysconfig
import xml.etree.ElementTree as ET

import pytest

from conftest import REPO

SRC = REPO / "src"

# Python module -> rosdep key, for what is not a ROS package of the same name.
MODULE_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "rospkg": "python3-rospkg",
    "rosbags": "python3-rosbags-pip",
    "tqdm": "python3-tqdm",
    "evo": "python3-evo-pip",  # not in rosdistro's rosdep: rosdep/ekf_rgbd_slam.yaml defines it
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "catkin_pkg": "python3-catkin-pkg",
    "slam_core": "slam_core_cpp",
}
# CMake package -> (build keys, exec keys). PCL: only the libraries linked (no VTK/Qt of libpcl-all).
CMAKE_KEYS = {
    "catkin": ({"catkin"}, set()),
    "Eigen3": ({"eigen"}, set()),
    "pybind11": ({"pybind11-dev"}, set()),
    "Ceres": ({"libceres-dev"}, {"libceres-dev"}),
    "PCL": ({"libpcl-all-dev"}, set()),
}
PCL_COMPONENT_KEYS = {
    "common": "libpcl-common",
    "filters": "libpcl-filters",
    "sample_consensus": "libpcl-sample-consensus",
}
# Declared though no import, find_package or launch file shows it; each with the reason.
DECLARED_WITHOUT_IMPORT = {
    "ekf_rgbd_slam": {
        "python3-setuptools": "catkin_python_setup runs setup.py",
        "rostest": "the ROS-level tests are registered with catkin (add_rostest)",
        "python3-pytest-timeout": "--timeout of scripts/test.sh",
        "xvfb": "rosprocess.Xvfb: the rviz test and the demo run rviz on a virtual display",
        "imagemagick": "rosprocess.Xvfb.screenshot (`import`)",
        "rosbash": "rosrun in the install-space test",
        "rviz": "the rviz test runs the shipped config",
    },
    "slam_core_cpp": {},
    "slam_launch": {},
}
# Started or included by a launch file only on request and not available on Noetic: not declared.
OPTIONAL_LAUNCH_PACKAGES = {"turtlebot_bringup": "gmapping_demo.launch bringup:=true (TurtleBot 2, not on Noetic)"}
PACKAGES = ("ekf_rgbd_slam", "slam_core_cpp", "slam_launch")


def manifest(package):
    root = ET.parse(str(SRC / package / "package.xml")).getroot()
    deps = {}
    for tag in ("depend", "build_depend", "build_export_depend", "exec_depend", "test_depend", "buildtool_depend"):
        deps[tag] = {e.text.strip() for e in root.findall(tag)}
    run = deps["depend"] | deps["exec_depend"]
    build = deps["depend"] | deps["build_depend"] | deps["buildtool_depend"]
    return run, build, deps["test_depend"], deps


def python_sources(package):
    folders = {"ekf_rgbd_slam": ["src", "nodes", "scripts"], "slam_core_cpp": ["python"], "slam_launch": []}
    for folder in folders[package]:
        for dirpath, _dirs, files in os.walk(str(SRC / package / folder)):
            for name in files:
                if name.endswith(".py") or "." not in name:
                    yield os.path.join(dirpath, name)


def imported_modules(paths):
    """Top-level names of every import, module level or inside functions (lazy imports count too)."""
    names = set()
    for path in paths:
        with open(path) as f:
            tree = ast.parse(f.read(), path)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split(".")[0])
    return names


def is_stdlib(module):
    if module in sys.builtin_module_names:
        return True
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:  # not found, or a namespace package (rosbags): not the stdlib's
        return False
    if spec.origin == "frozen":
        return True
    stdlib = sysconfig.get_paths()["stdlib"]
    return spec.origin.startswith(stdlib) and "-packages" not in spec.origin


def module_keys(modules, own=("ekf_rgbd_slam", "conftest", "line_oracle", "fuzz_hostile")):
    """rosdep keys of the imported modules, leaving out the standard library and the modules in `own`."""
    import rospkg

    keys = set()
    for module in sorted(modules):
        if module in own or module.startswith("test_") or is_stdlib(module):
            continue
        if module in MODULE_KEYS:
            keys.add(MODULE_KEYS[module])
            continue
        try:
            rospkg.RosPack().get_path(module)  # a ROS package: its name is the key
        except rospkg.ResourceNotFound:
            # Debian ships some message packages' Python modules without their share/ manifest.
            if not re.search(r"_(msgs|srvs)$", module):
                pytest.fail("import %s: not a ROS package and no rosdep key in MODULE_KEYS" % module)
        keys.add(module)
    return keys


def launch_packages(package):
    found = set()
    for dirpath, _dirs, files in os.walk(str(SRC / package / "launch")):
        for name in files:
            with open(os.path.join(dirpath, name)) as f:
                text = f.read()
            found.update(re.findall(r'\bpkg="([^"$]+)"', text))
            found.update(re.findall(r"\$\(find ([^)\s]+)\)", text))
    return found - {package} - set(OPTIONAL_LAUNCH_PACKAGES)


def cmake_packages(package):
    text = (SRC / package / "CMakeLists.txt").read_text()
    build, run = set(), set()
    for name, args in re.findall(r"find_package\((\w+)([^)]*)\)", text):
        build_keys, run_keys = CMAKE_KEYS[name]
        build |= build_keys
        run |= run_keys
        if name == "PCL":
            run |= {PCL_COMPONENT_KEYS[c] for c in args.split() if c in PCL_COMPONENT_KEYS}
    return build, run


@pytest.mark.parametrize("package", PACKAGES)
def test_run_dependencies_match_the_code(package):
    run, _build, _test, _deps = manifest(package)
    _cmake_build, cmake_run = cmake_packages(package)
    own = {"ekf_rgbd_slam": ("ekf_rgbd_slam",), "slam_core_cpp": ("slam_core",), "slam_launch": ()}[package]
    needed = module_keys(imported_modules(python_sources(package)), own) | launch_packages(package) | cmake_run
    allowed_extra = set(DECLARED_WITHOUT_IMPORT[package])
    assert needed - run == set(), "used but not declared as exec_depend"
    assert run - needed - allowed_extra == set(), "declared as exec_depend but not used"


@pytest.mark.parametrize("package", PACKAGES)
def test_build_dependencies_match_cmake(package):
    _run, build, _test, deps = manifest(package)
    cmake_build, _cmake_run = cmake_packages(package)
    if (SRC / package / "setup.py").exists():
        cmake_build.add("python3-setuptools")
    assert build - set(DECLARED_WITHOUT_IMPORT[package]) == cmake_build - set(DECLARED_WITHOUT_IMPORT[package])
    assert cmake_build <= build
    # What users of the exported CMake targets need to build against them.
    if package == "slam_core_cpp":
        assert deps["build_export_depend"] == {"eigen", "libpcl-all-dev"}


def test_test_dependencies_match_the_tests():
    run, _build, test, _deps = manifest("ekf_rgbd_slam")
    core_run = manifest("slam_core_cpp")[0]
    tests = [str(p) for p in (REPO / "tests").glob("*.py")]
    needed = module_keys(imported_modules(tests)) - run - core_run - {"slam_core_cpp"}
    assert needed - test == set(), "imported by tests/ but not declared as test_depend of ekf_rgbd_slam"
    assert test - needed - set(DECLARED_WITHOUT_IMPORT["ekf_rgbd_slam"]) == set(), "test_depend not used"


def test_the_robot_needs_no_gui():
    """The node's package pulls neither rviz nor all of PCL (VTK, Qt) onto a headless robot."""
    for package in ("ekf_rgbd_slam", "slam_core_cpp"):
        run = manifest(package)[0]
        assert not {"rviz", "libpcl-all"} & run, package
    assert "rviz" in manifest("slam_launch")[0]


def test_the_check_catches_an_undeclared_import(tmp_path):
    module = tmp_path / "uses_tqdm.py"
    module.write_text("def f():\n    import tqdm\n    from nav_msgs.msg import Odometry\n")
    assert module_keys(imported_modules([str(module)])) == {"python3-tqdm", "nav_msgs"}
