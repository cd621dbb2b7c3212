# A 60 m x 2 m corridor: long parallel walls with only shallow door recesses every few metres, the classic
# case where a line-feature SLAM cannot observe motion along the corridor. The route drives to the far end,
# turns around and comes back (about 115 m).
name: corridor
start: [1.0, 0.0, 0.0]
walls:
  - [[0.0, -1.0], [0.0, 1.0]]  # west end
  - [[60.0, -1.0], [60.0, 1.0]]  # east end
  # north wall with door recesses (0.15 m deep, 1 m wide)
  - [[0.0, 1.0], [9.0, 1.0], [9.0, 1.15], [10.0, 1.15], [10.0, 1.0], [23.0, 1.0], [23.0, 1.15], [24.0, 1.15],
     [24.0, 1.0], [41.0, 1.0], [41.0, 1.15], [42.0, 1.15], [42.0, 1.0], [60.0, 1.0]]
  # south wall with door recesses
  - [[0.0, -1.0], [15.0, -1.0], [15.0, -1.15], [16.0, -1.15], [16.0, -1.0], [33.0, -1.0], [33.0, -1.15],
     [34.0, -1.15], [34.0, -1.0], [52.0, -1.0], [52.0, -1.15], [53.0, -1.15], [53.0, -1.0], [60.0, -1.0]]
route:
  - [1.0, 0.0]
  - [58.5, 0.0]
