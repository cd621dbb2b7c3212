"""Shared fixtures: paths to the repo and to the real data in ../shared/data."""
import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = pathlib.Path(os.environ.get("EKF_RGBD_SLAM_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.fail("real data not found at %s (set EKF_RGBD_SLAM_DATA)" % SHARED_DATA)
    return SHARED_DATA
