# Installs the typed Python wrappers (package slam_core); the compiled _core module is built by CMake.
from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import setup

setup(**generate_distutils_setup(packages=["slam_core"], package_dir={"": "python"}))
