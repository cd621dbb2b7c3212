from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import find_packages, setup

# Every subpackage (ekf_rgbd_slam.sim, ...): the install space must hold the whole tree.
setup(**generate_distutils_setup(packages=find_packages("src"), package_dir={"": "src"}))
