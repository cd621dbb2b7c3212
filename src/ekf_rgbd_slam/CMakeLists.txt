cmake_minimum_required(VERSION 3.10)
project(ekf_rgbd_slam)

find_package(catkin REQUIRED)
catkin_python_setup()
catkin_package()

file(GLOB EKF_RGBD_SLAM_NODES ${CMAKE_CURRENT_SOURCE_DIR}/nodes/*)
catkin_install_python(PROGRAMS ${EKF_RGBD_SLAM_NODES} DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

install(DIRECTORY launch config rviz worlds DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
