# A ring building for loop closure (the keyframe back end): a 2 m wide corridor ring around an inner block
# (64 m x 40 m outside), rooms on both sides behind 1 m doors, wall pillars, cabinets and a bench in the
# corridor. The corridor centre line is the rectangle (6, 6)-(58, 34): the route starts in the west corridor
# heading south, drives once around the ring (160 m, closing the loop when it passes the start again), goes on
# 12 m along the first corridor over the walls it mapped at the start, then turns and drives back (184 m in all).
# With a 3.5 m lidar (sim_lds.yaml) most of the corridor shows only its two long walls, so motion along it is
# dead-reckoned. The carpet of the north corridor (floors) makes the odometry over-read by 10 % there: 5.2 m of
# drift along x when the loop closes (plus the robot's own errors), far outside the filter's gate
# (sqrt(motion_k_d * 160 m) = 1.3 m at most), so the filter cannot re-identify the walls of the start and only a
# loop-closing back end can: the filter maps the west corridor a second time, 5 m west of the first.
name: loop
start: [6.0, 20.0, -1.5707963267948966]
wall_height: 2.5
wall_thickness: 0.1  # [m] walls have two faces (lds.yaml sets ekf/line_sides: a line is seen from one side)
walls:
  - [[0, 0], [64, 0], [64, 40], [0, 40], [0, 0]]  # outside walls
  - [[13, 13], [51, 13], [51, 27], [13, 27], [13, 13]]  # courtyard of the inner block (closed)
  # corridor, outer side (doors into the outer rooms)
  - [[5, 5], [9, 5]]
  - [[10, 5], [16.5, 5]]
  - [[17.5, 5], [24.5, 5]]
  - [[25.5, 5], [33, 5]]
  - [[34, 5], [40.5, 5]]
  - [[41.5, 5], [48.5, 5]]
  - [[49.5, 5], [56, 5]]
  - [[57, 5], [59, 5]]
  - [[59, 5], [59, 9]]
  - [[59, 10], [59, 16]]
  - [[59, 17], [59, 23]]
  - [[59, 24], [59, 30.5]]
  - [[59, 31.5], [59, 35]]
  - [[5, 35], [8.5, 35]]
  - [[9.5, 35], [16, 35]]
  - [[17, 35], [25, 35]]
  - [[26, 35], [32.5, 35]]
  - [[33.5, 35], [41, 35]]
  - [[42, 35], [48, 35]]
  - [[49, 35], [55, 35]]
  - [[56, 35], [59, 35]]
  - [[5, 5], [5, 9.5]]
  - [[5, 10.5], [5, 16.5]]
  - [[5, 17.5], [5, 23.5]]
  - [[5, 24.5], [5, 29.5]]
  - [[5, 30.5], [5, 35]]
  # corridor, inner side (doors into the inner rooms)
  - [[7, 7], [10.5, 7]]
  - [[11.5, 7], [20.5, 7]]
  - [[21.5, 7], [31, 7]]
  - [[32, 7], [42.5, 7]]
  - [[43.5, 7], [52.5, 7]]
  - [[53.5, 7], [57, 7]]
  - [[57, 7], [57, 14.5]]
  - [[57, 15.5], [57, 25.5]]
  - [[57, 26.5], [57, 33]]
  - [[7, 33], [11.5, 33]]
  - [[12.5, 33], [22, 33]]
  - [[23, 33], [31.5, 33]]
  - [[32.5, 33], [42, 33]]
  - [[43, 33], [52, 33]]
  - [[53, 33], [57, 33]]
  - [[7, 7], [7, 11.5]]
  - [[7, 12.5], [7, 27.5]]
  - [[7, 28.5], [7, 33]]
  # partitions of the outer rooms
  - [[13, 0], [13, 5]]
  - [[21, 0], [21, 5]]
  - [[29, 0], [29, 5]]
  - [[37, 0], [37, 5]]
  - [[45, 0], [45, 5]]
  - [[53, 0], [53, 5]]
  - [[11, 35], [11, 40]]
  - [[19, 35], [19, 40]]
  - [[29, 35], [29, 40]]
  - [[37, 35], [37, 40]]
  - [[45, 35], [45, 40]]
  - [[52, 35], [52, 40]]
  - [[0, 13], [5, 13]]
  - [[59, 13], [64, 13]]
  - [[0, 20], [5, 20]]
  - [[59, 20], [64, 20]]
  - [[0, 27], [5, 27]]
  - [[59, 27], [64, 27]]
  - [[5, 5], [0, 5]]
  - [[59, 5], [64, 5]]
  - [[59, 35], [64, 35]]
  - [[5, 35], [0, 35]]
  # partitions of the inner rooms
  - [[16, 7], [16, 13]]
  - [[26, 7], [26, 13]]
  - [[37, 7], [37, 13]]
  - [[48, 7], [48, 13]]
  - [[17, 27], [17, 33]]
  - [[27, 27], [27, 33]]
  - [[38, 27], [38, 33]]
  - [[47, 27], [47, 33]]
  - [[7, 20], [13, 20]]
  - [[51, 20], [57, 20]]
  - [[7, 13], [13, 13]]
  - [[57, 13], [51, 13]]
  - [[57, 27], [51, 27]]
  - [[7, 27], [13, 27]]
boxes:
  # wall pillars in the corridor (0.3 m wide, 0.25 m deep)
  - [14.0, 5.0, 14.3, 5.25]
  - [27.0, 6.75, 27.3, 7.0]
  - [38.0, 5.0, 38.3, 5.25]
  - [50.5, 6.75, 50.8, 7.0]
  - [58.75, 12.0, 59.0, 12.3]
  - [57.0, 21.0, 57.25, 21.3]
  - [44.0, 34.75, 44.3, 35.0]
  - [30.0, 33.0, 30.3, 33.25]
  - [14.0, 34.75, 14.3, 35.0]
  - [5.0, 21.0, 5.25, 21.3]
  - [6.75, 16.0, 7.0, 16.3]
  # cabinets against the corridor walls
  - [19.0, 5.0, 20.2, 5.4]
  - [57.0, 29.0, 57.4, 30.0]
  - [35.0, 34.6, 36.5, 35.0]
  - [5.0, 26.0, 5.4, 27.2]
  # room furniture seen through the doors
  - [10.5, 2.0, 11.5, 3.0]
  - [31.0, 1.0, 33.0, 2.0]
  - [60.5, 15.0, 62.5, 16.0]
  - [20.0, 37.0, 22.0, 38.0]
  - [1.5, 22.0, 3.0, 24.0]
  - [20.0, 9.0, 22.0, 10.0]
  - [41.0, 29.5, 42.0, 30.5]
tables:
  # a bench in the north corridor (the lidar sees its legs)
  - {box: [23.0, 34.5, 24.6, 34.9], top: [0.40, 0.45], leg: 0.05}
floors:
  # thick carpet in the north corridor: the wheels sink in and the odometry over-reads them by 10 %
  - {box: [5.0, 33.0, 59.0, 35.0], scale_error: 0.10}
route:
  - [6.0, 20.0]
  - [6.0, 6.0]
  - [58.0, 6.0]
  - [58.0, 34.0]
  - [6.0, 34.0]
  - [6.0, 20.0]  # the loop closes here
  - [6.0, 8.0]
