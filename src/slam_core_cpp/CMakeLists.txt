cmake_minimum_required(VERSION 3.10)
project(slam_core_cpp LANGUAGES CXX)

# The core library knows nothing of ROS: catkin is only used, when present, to place the Python module in the
# devel/install space. Without catkin this is a plain CMake project (module in <build>/python/slam_core).
option(SLAM_CORE_STANDALONE "Build without catkin even where catkin is installed" OFF)
if(NOT SLAM_CORE_STANDALONE)
  find_package(catkin QUIET)
endif()

# C++17 (gcc 9 on Noetic has it): its aligned operator new keeps Eigen's fixed-size vectorizable members aligned
# in std::vector and on the heap without Eigen::aligned_allocator (undefined behaviour under C++14 with AVX).
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

find_package(Eigen3 REQUIRED NO_MODULE)
find_package(PCL REQUIRED COMPONENTS common sample_consensus filters)
find_package(pybind11 CONFIG REQUIRED)
# Ceres: the API shared by 1.14 (Ubuntu 20.04) and 2.x (Debian 12).
find_package(Ceres REQUIRED)

if(catkin_FOUND)
  catkin_python_setup()
  catkin_package(INCLUDE_DIRS include LIBRARIES slam_core DEPENDS EIGEN3 PCL CERES)
  set(SLAM_CORE_PY_DIR ${CATKIN_DEVEL_PREFIX}/${CATKIN_GLOBAL_PYTHON_DESTINATION}/slam_core)
else()
  set(SLAM_CORE_PY_DIR ${CMAKE_BINARY_DIR}/python/slam_core)
endif()

file(GLOB SLAM_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(slam_core STATIC ${SLAM_CORE_SOURCES})
target_include_directories(slam_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>)
target_include_directories(slam_core SYSTEM PRIVATE ${PCL_INCLUDE_DIRS} ${CERES_INCLUDE_DIRS})
target_compile_definitions(slam_core PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(slam_core PUBLIC Eigen3::Eigen PRIVATE ${PCL_LIBRARIES} ${CERES_LIBRARIES})
target_compile_options(slam_core PRIVATE -Wall -Wextra)

file(GLOB SLAM_CORE_BINDINGS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bindings/*.cpp)
# NO_EXTRAS: no link-time optimization of the bindings. They are thin wrappers over the static core (compiled
# without LTO, so there is nothing to inline across), and the serial LTO link took 30-45 s of every build.
pybind11_add_module(_core NO_EXTRAS ${SLAM_CORE_BINDINGS})
target_link_libraries(_core PRIVATE slam_core)
target_compile_options(_core PRIVATE -Wall -Wextra)
set_target_properties(_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${SLAM_CORE_PY_DIR})

if(catkin_FOUND)
  install(TARGETS slam_core ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION})
  install(DIRECTORY include/slam_core/ DESTINATION ${CATKIN_GLOBAL_INCLUDE_DESTINATION}/slam_core)
  install(TARGETS _core LIBRARY DESTINATION ${CATKIN_GLOBAL_PYTHON_DESTINATION}/slam_core)
endif()
