cmake_minimum_required(VERSION 3.10)
project(ekf_rgbd_slam)

find_package(catkin REQUIRED)
catkin_python_setup()
catkin_package()

# The nodes and the user-facing tools (slam_offline, carmen_to_bag, ...): `rosrun ekf_rgbd_slam <name>`.
file(GLOB EKF_RGBD_SLAM_PROGRAMS ${CMAKE_CURRENT_SOURCE_DIR}/nodes/* ${CMAKE_CURRENT_SOURCE_DIR}/scripts/*)
catkin_install_python(PROGRAMS ${EKF_RGBD_SLAM_PROGRAMS} DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

install(DIRECTORY launch config rviz worlds DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})

# The ROS-level tests (pytest, each module against its own roscore) also run under `catkin_make run_tests` / ctest;
# `make test` (scripts/test.sh) runs them and all the others. They live in the workspace's tests/ folder and run on
# the `python3` of PATH (ROS's, or the workspace venv after `source scripts/env.sh`).
set(EKF_RGBD_SLAM_TESTS ${CMAKE_CURRENT_SOURCE_DIR}/../../tests)
if(CATKIN_ENABLE_TESTING AND EXISTS ${EKF_RGBD_SLAM_TESTS}/conftest.py)
  file(GLOB EKF_RGBD_SLAM_ROS_TESTS CONFIGURE_DEPENDS ${EKF_RGBD_SLAM_TESTS}/test_ros_*.py)
  foreach(test_file ${EKF_RGBD_SLAM_ROS_TESTS})
    get_filename_component(test_name ${test_file} NAME_WE)
    set(results ${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/pytest-${test_name}.xml)
    catkin_run_tests_target("pytest" ${test_name} "pytest-${test_name}.xml"
      COMMAND "python3 -m pytest -p no:cacheprovider ${test_file} --junitxml=${results}"
      WORKING_DIRECTORY ${EKF_RGBD_SLAM_TESTS})
  endforeach()
endif()
