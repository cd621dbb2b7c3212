"""Noetic is the oldest target: Python 3.8, numpy 1.17, scipy 1.3, pybind11 2.4.

The core is built against pybind11 2.4.3 for pyenv's Python 3.8 and the ROS-free tests run there
(scripts/noetic_check.sh); vermin checks that no Python file of the repo needs a newer Python than 3.8.
"""

import os
import re
import subprocess
import sys

import pytest

from conftest import REPO

NOETIC_PYTHON = (3, 8)
VENV_PYTHON = REPO / "build_noetic" / "venv38" / "bin" / "python3"


def python_files():
    """Every tracked Python file: *.py and the extension-less executables with a python shebang."""
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=str(REPO), check=True, stdout=subprocess.PIPE, universal_newlines=True
    ).stdout.split()
    out = []
    for name in tracked:
        path = REPO / name
        if name.endswith(".py"):
            out.append(str(path))
        elif "." not in path.name and path.is_file():
            with open(str(path), "rb") as f:
                if re.match(rb"#!.*python", f.readline()):
                    out.append(str(path))
    return out


def vermin(paths):
    return subprocess.run(
        [
            os.path.join(os.path.dirname(sys.executable), "vermin"),
            "--target=%d.%d-" % NOETIC_PYTHON,
            "--violations",
            "--no-tips",
            "--no-parse-comments",
        ]
        + list(paths),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
        timeout=300,
    )


def test_no_python_file_needs_more_than_python_3_8():
    files = python_files()
    assert any(f.endswith("nodes/ekf_rgbd_slam_node") for f in files) and any(f.endswith("sim_record") for f in files)
    result = vermin(files)
    assert result.returncode == 0, result.stdout


def test_vermin_flags_a_python_3_9_call(tmp_path):
    newer = tmp_path / "newer.py"
    newer.write_text('print("ab".removeprefix("a"))\n')
    result = vermin([str(newer)])
    assert result.returncode != 0 and "removeprefix" in result.stdout


@pytest.mark.skipif(
    not VENV_PYTHON.exists(), reason="no build_noetic/venv38 (scripts/setup.sh makes it from " "pyenv's Python 3.8)"
)
def test_core_builds_with_pybind11_2_4_and_ros_free_tests_pass_on_python_3_8():
    result = subprocess.run(
        ["bash", str(REPO / "scripts" / "noetic_check.sh")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        universal_newlines=True,
        timeout=900,
        env=dict(os.environ, PYTHONDONTWRITEBYTECODE="1"),
    )
    assert result.returncode == 0, result.stdout[-6000:]
    assert re.search(r"Python 3\.8\.\d+, numpy 1\.17\.\d+, scipy 1\.3\.\d+, pybind11 2\.4\.3", result.stdout)
    summary = re.search(r"(\d+) passed", result.stdout.splitlines()[-1])
    assert summary and int(summary.group(1)) > 200 and "failed" not in result.stdout.splitlines()[-1]
