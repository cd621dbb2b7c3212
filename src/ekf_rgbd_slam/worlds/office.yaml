# A 20 m x 15 m office floor: four rooms south of a 2 m wide east-west corridor, three rooms north of it,
# 1.2 m doors, wall pillars in the corridor and furniture (desks, cabinets, columns) in the rooms.
# The route leaves the corridor into every room, circles the room's furniture and comes back out, so the
# corridor is driven twice (east, then west) and every room is a small loop: about 160 m per lap.
# Walls, polygons and boxes are 2.5 m high. Tables, a bench and a low box are NOT at the Kinect scan's height
# (0.31 m): the planar scan sees only table and bench legs and misses the box; the depth camera sees them all.
name: office
start: [1.5, 7.5, 0.0]
walls:
  - [[0.0, 0.0], [20.0, 0.0], [20.0, 15.0], [0.0, 15.0], [0.0, 0.0]]  # outer walls
  # corridor, south side (doors at x = 2.5, 7.5, 12.5, 17.5)
  - [[0.0, 6.5], [1.9, 6.5]]
  - [[3.1, 6.5], [6.9, 6.5]]
  - [[8.1, 6.5], [11.9, 6.5]]
  - [[13.1, 6.5], [16.9, 6.5]]
  - [[18.1, 6.5], [20.0, 6.5]]
  # corridor, north side (doors at x = 4, 11, 17)
  - [[0.0, 8.5], [3.4, 8.5]]
  - [[4.6, 8.5], [10.4, 8.5]]
  - [[11.6, 8.5], [16.4, 8.5]]
  - [[17.6, 8.5], [20.0, 8.5]]
  # partitions between rooms
  - [[5.0, 0.0], [5.0, 6.5]]
  - [[10.0, 0.0], [10.0, 6.5]]
  - [[15.0, 0.0], [15.0, 6.5]]
  - [[8.0, 8.5], [8.0, 15.0]]
  - [[14.0, 8.5], [14.0, 15.0]]
polygons:
  # L-shaped counter in the south-east room
  - [[18.8, 0.1], [19.9, 0.1], [19.9, 3.0], [19.5, 3.0], [19.5, 0.5], [18.8, 0.5]]
  # round column in the north-east room (octagon, r = 0.35 m)
  - [[17.323, 12.134], [17.134, 12.323], [16.866, 12.323], [16.677, 12.134],
     [16.677, 11.866], [16.866, 11.677], [17.134, 11.677], [17.323, 11.866]]
boxes:
  # corridor wall pillars
  - [5.8, 6.5, 6.1, 6.75]
  - [9.0, 8.25, 9.3, 8.5]
  - [14.5, 6.5, 14.8, 6.75]
  - [15.8, 8.25, 16.1, 8.5]
  # room S1
  - [2.1, 2.4, 2.9, 3.4]
  - [4.4, 0.1, 4.9, 1.0]
  - [0.1, 5.0, 0.5, 6.3]
  # room S2
  - [7.3, 2.7, 7.7, 3.1]
  - [9.2, 4.8, 9.9, 6.0]
  # room S3
  - [11.9, 2.2, 13.1, 2.8]
  - [10.1, 0.1, 10.7, 0.7]
  # room S4
  - [17.1, 2.5, 17.9, 3.3]
  # room NW
  - [3.0, 11.0, 5.0, 12.5]
  - [7.4, 9.0, 7.9, 10.5]
  - [0.1, 11.0, 0.5, 13.0]
  # room N (middle)
  - [10.8, 11.3, 11.2, 11.7]
  - [10.8, 12.8, 11.2, 13.2]
  - [8.1, 14.3, 9.0, 14.9]
  # room NE
  - [19.3, 13.5, 19.9, 14.9]
  - [14.1, 10.5, 14.6, 11.5]
wall_height: 2.5
tables:
  # room S1: desk against the south wall, straight ahead when the route runs south along x = 1.2
  - {box: [0.3, 0.15, 2.0, 0.9], top: [0.70, 0.75], leg: 0.05}
  # room S1: bench along the east partition
  - {box: [4.55, 2.0, 4.95, 3.6], top: [0.40, 0.45], leg: 0.05}
  # room S2: free-standing table south of the column
  - {box: [6.6, 1.65, 8.4, 2.3], top: [0.70, 0.75], leg: 0.05}
  # room N (middle): table west of the two columns
  - {box: [9.9, 11.9, 10.5, 13.0], top: [0.70, 0.75], leg: 0.05}
obstacles:
  # room S1: a low box on the floor by the west wall
  - {footprint: [[0.15, 3.6], [0.6, 3.6], [0.6, 4.1], [0.15, 4.1]], z: [0.0, 0.15]}
route:
  - [1.5, 7.5]
  # S1
  - [2.5, 7.5]
  - [2.5, 5.5]
  - [1.2, 4.5]
  - [1.2, 1.3]
  - [3.8, 1.3]
  - [3.8, 4.5]
  - [2.5, 5.5]
  - [2.5, 7.5]
  # S2
  - [7.5, 7.5]
  - [7.5, 5.5]
  - [6.2, 4.5]
  - [6.2, 1.3]
  - [8.8, 1.3]
  - [8.8, 4.5]
  - [7.5, 5.5]
  - [7.5, 7.5]
  # S3
  - [12.5, 7.5]
  - [12.5, 5.5]
  - [11.2, 4.5]
  - [11.2, 1.3]
  - [13.8, 1.3]
  - [13.8, 4.5]
  - [12.5, 5.5]
  - [12.5, 7.5]
  # S4
  - [17.5, 7.5]
  - [17.5, 5.5]
  - [16.2, 4.5]
  - [16.2, 1.3]
  - [18.4, 1.3]
  - [18.4, 4.5]
  - [17.5, 5.5]
  - [17.5, 7.5]
  # east end of the corridor, then back west
  - [19.0, 7.5]
  # NE
  - [17.0, 7.5]
  - [17.0, 9.5]
  - [15.3, 10.0]
  - [15.3, 13.8]
  - [18.7, 13.8]
  - [18.7, 10.0]
  - [17.0, 9.5]
  - [17.0, 7.5]
  # N (middle)
  - [11.0, 7.5]
  - [11.0, 9.5]
  - [9.3, 10.0]
  - [9.3, 13.8]
  - [12.7, 13.8]
  - [12.7, 10.0]
  - [11.0, 9.5]
  - [11.0, 7.5]
  # NW
  - [4.0, 7.5]
  - [4.0, 9.5]
  - [1.5, 10.0]
  - [1.5, 13.5]
  - [6.5, 13.5]
  - [6.5, 10.0]
  - [4.0, 9.5]
  - [4.0, 7.5]
