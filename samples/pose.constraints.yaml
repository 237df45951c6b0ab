# A new goal pose for the synthetic pose path (samples/pose.csv): the end moves
# 5 cm along x, 3 cm back along y and 2 cm up, and the tool turns 50 degrees
# about the vertical; the start pose is held.
constraints:
  - index: 0
    offset: [0.0, 0.0, 0.0]
    orientation: keep
  - index: -1
    offset: [0.05, -0.03, 0.02]
    rotate: {axis: [0, 0, 1], angle: 0.8726646}
