# The loop world's character at a test's size (the ROS-level loop-closure test): a 2 m wide corridor ring around
# an inner block (36 m x 22 m outside), rooms on both sides behind 1 m doors, wall pillars and cabinets. The
# corridor centre line is the rectangle (6, 6)-(30, 16): the route starts in the west corridor heading south,
# drives once around the ring (68 m, closing the loop when it passes the start again), goes on 5 m along the first
# corridor over the walls it mapped at the start, and drives back (78 m in all). With a 3.5 m lidar (sim_lds.yaml)
# most of the corridor shows only its two long walls, so motion along it is dead-reckoned. The carpet of the north
# corridor (floors) makes the odometry over-read by 14 % there: 3.4 m of drift along x when the loop closes (plus
# the robot's own errors), outside the filter's gate (sqrt(motion_k_d * 68 m) = 0.8 m at most), so only a
# loop-closing back end can re-identify the walls of the start.
name: loop_short
start: [6.0, 12.0, -1.5707963267948966]
wall_height: 2.5
wall_thickness: 0.1  # [m] walls have two faces (lds.yaml sets ekf/line_sides: a line is seen from one side)
walls:
  - [[0, 0], [36, 0], [36, 22], [0, 22], [0, 0]]  # outside walls
  - [[11, 9], [25, 9], [25, 13], [11, 13], [11, 9]]  # courtyard of the inner block (closed)
  # corridor, outer side (doors into the outer rooms)
  - [[5, 5], [9.5, 5]]
  - [[10.5, 5], [17.5, 5]]
  - [[18.5, 5], [25, 5]]
  - [[26, 5], [31, 5]]
  - [[31, 5], [31, 9.5]]
  - [[31, 10.5], [31, 17]]
  - [[5, 17], [8.5, 17]]
  - [[9.5, 17], [16, 17]]
  - [[17, 17], [24.5, 17]]
  - [[25.5, 17], [31, 17]]
  - [[5, 5], [5, 8.5]]
  - [[5, 9.5], [5, 14.5]]
  - [[5, 15.5], [5, 17]]
  # corridor, inner side (doors into the inner rooms)
  - [[7, 7], [12.5, 7]]
  - [[13.5, 7], [21.5, 7]]
  - [[22.5, 7], [29, 7]]
  - [[29, 7], [29, 11.5]]
  - [[29, 12.5], [29, 15]]
  - [[7, 15], [10.5, 15]]
  - [[11.5, 15], [20, 15]]
  - [[21, 15], [29, 15]]
  - [[7, 7], [7, 10.5]]
  - [[7, 11.5], [7, 15]]
  # partitions of the outer rooms
  - [[14, 0], [14, 5]]
  - [[22, 0], [22, 5]]
  - [[13, 17], [13, 22]]
  - [[21, 17], [21, 22]]
  - [[0, 11], [5, 11]]
  - [[31, 11], [36, 11]]
  - [[5, 5], [0, 5]]
  - [[31, 5], [36, 5]]
  - [[31, 17], [36, 17]]
  - [[5, 17], [0, 17]]
  # partitions of the inner rooms
  - [[18, 7], [18, 9]]
  - [[18, 13], [18, 15]]
  - [[7, 11], [11, 11]]
  - [[25, 11], [29, 11]]
boxes:
  # wall pillars in the corridor (0.3 m wide, 0.25 m deep)
  - [15.0, 5.0, 15.3, 5.25]
  - [24.0, 6.75, 24.3, 7.0]
  - [30.75, 8.0, 31.0, 8.3]
  - [28.75, 13.0, 29.0, 13.3]
  - [19.0, 16.75, 19.3, 17.0]
  - [12.0, 15.0, 12.3, 15.25]
  - [5.0, 12.5, 5.25, 12.8]
  - [6.75, 9.0, 7.0, 9.3]
  # cabinets against the corridor walls
  - [20.0, 5.0, 21.2, 5.4]
  - [30.6, 14.0, 31.0, 15.0]
  - [26.5, 16.6, 28.0, 17.0]
  - [5.0, 13.5, 5.4, 14.2]
  # room furniture seen through the doors
  - [9.5, 2.0, 10.5, 3.0]
  - [32.5, 9.0, 34.0, 10.0]
  - [8.0, 19.0, 10.0, 20.0]
  - [1.5, 8.0, 3.0, 9.5]
  - [14.0, 7.5, 15.5, 8.5]
floors:
  # thick carpet in the north corridor: the wheels sink in and the odometry over-reads them by 14 %
  - {box: [5.0, 15.0, 31.0, 17.0], scale_error: 0.14}
route:
  - [6.0, 12.0]
  - [6.0, 6.0]
  - [30.0, 6.0]
  - [30.0, 16.0]
  - [6.0, 16.0]
  - [6.0, 12.0]  # the loop closes here
  - [6.0, 7.0]
