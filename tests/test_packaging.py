"""Release hygiene: one version across the packages, a CHANGELOG.rst (bloom's format) per package whose newest
entry is that version, and the ROS-level tests registered with catkin (`catkin_make run_tests` / ctest)."""

import subprocess
import xml.etree.ElementTree as ET

import pytest

from catkin_pkg.changelog import get_changelog_from_path

from conftest import REPO

PACKAGES = ("ekf_rgbd_slam", "slam_core_cpp", "slam_launch")
BUILD = REPO / "build"


def version(package):
    return ET.parse(str(REPO / "src" / package / "package.xml")).getroot().find("version").text.strip()


def test_one_version_and_a_changelog_per_package():
    versions = {version(p) for p in PACKAGES}
    assert len(versions) == 1
    for package in PACKAGES:
        changelog = get_changelog_from_path(str(REPO / "src" / package / "CHANGELOG.rst"), package)
        released = [v for v, _date, _changes in changelog.foreach_version()]
        assert released and released[0] == version(package), package


def test_every_ros_level_test_is_registered_with_catkin():
    listed = subprocess.run(
        ["ctest", "-N"], cwd=str(BUILD), stdout=subprocess.PIPE, universal_newlines=True, check=True, timeout=60
    ).stdout
    registered = {line.split("_pytest_", 1)[1].strip() for line in listed.splitlines() if "_pytest_" in line}
    assert registered == {p.stem for p in (REPO / "tests").glob("test_ros_*.py")}


@pytest.mark.ros  # ctest runs a ROS-level test file
def test_ctest_runs_a_registered_test():
    result = subprocess.run(
        ["ctest", "-R", "pytest_test_ros_global_localization$", "--output-on-failure"],
        cwd=str(BUILD),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
        timeout=600,
    )
    assert result.returncode == 0 and "0 tests failed out of 1" in result.stdout, result.stdout[-4000:]
    summary = subprocess.run(
        ["catkin_test_results", str(BUILD / "test_results" / "ekf_rgbd_slam")],
        stdout=subprocess.PIPE,
        universal_newlines=True,
        timeout=60,
    ).stdout
    assert "0 errors, 0 failures" in summary and "Summary: 0 tests" not in summary, summary
