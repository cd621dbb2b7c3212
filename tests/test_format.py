"""The tree is formatted: C++ by clang-format (.clang-format, 100 columns), Python by ruff format (ruff.toml,
120 columns), both pinned in requirements.txt. `make format` applies them."""

import os
import subprocess
import sys

import pytest

from conftest import REPO
from test_noetic_compat import python_files

BIN = os.path.dirname(sys.executable)


def tool(name):
    path = os.path.join(BIN, name)
    if not os.path.exists(path):
        pytest.fail("%s is not installed in the venv: run `make setup` (requirements.txt pins it)" % name)
    return path


def cxx_files():
    tracked = subprocess.run(
        ["git", "ls-files", "*.cpp", "*.hpp", "*.h"],
        cwd=str(REPO),
        check=True,
        stdout=subprocess.PIPE,
        universal_newlines=True,
    ).stdout.split()
    return [str(REPO / name) for name in tracked]


def check_formatted(argv, files, at_least):
    """The formatter's check mode over `files` (at least `at_least` of them) finds nothing to change."""
    assert len(files) >= at_least, files
    result = subprocess.run(
        argv + files, cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, universal_newlines=True
    )
    assert result.returncode == 0, "run `make format`:\n" + result.stdout[-3000:]


def test_cxx_is_clang_formatted():
    check_formatted([tool("clang-format"), "--dry-run", "-Werror", "--style=file"], cxx_files(), 20)


def test_python_is_ruff_formatted():
    check_formatted([tool("ruff"), "format", "--check", "--diff"], python_files(), 50)


if __name__ == "__main__":  # `make format`: the Python files this test checks, one per line
    if sys.argv[1:] == ["--list-python"]:
        print("\n".join(python_files()))
