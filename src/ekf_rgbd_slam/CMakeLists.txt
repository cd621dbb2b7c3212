cmake_minimum_required(VERSION 3.10)
project(ekf_rgbd_slam)

find_package(catkin REQUIRED)
catkin_python_setup()
catkin_package()

# The nodes and the user-facing tools (slam_offline, carmen_to_bag, ...): `rosrun ekf_rgbd_slam <name>`.
file(GLOB EKF_RGBD_SLAM_PROGRAMS ${CMAKE_CURRENT_SOURCE_DIR}/nodes/* ${CMAKE_CURRENT_SOURCE_DIR}/scripts/*)
catkin_install_python(PROGRAMS ${EKF_RGBD_SLAM_PROGRAMS} DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

install(DIRECTORY launch config rviz worlds DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
