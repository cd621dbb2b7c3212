# rosdep keys this workspace uses that rosdistro's rosdep database lacks. Add once per machine:
#   echo "yaml file://$PWD/rosdep/ekf_rgbd_slam.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-ekf-rgbd-slam.list
#   rosdep update
python3-evo-pip:
  debian:
    pip:
      packages: [evo]
  ubuntu:
    pip:
      packages: [evo]
