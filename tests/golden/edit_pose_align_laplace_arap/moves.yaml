constraints:
  - index: 0
    offset: [0.0, 0.0, 0.0]
    orientation: keep
  - index: 50
    offset: [0.0, 0.02, 0.0]
  - index: -1
    position: [0.45, -0.03, 0.32]
    orientation: [0.0, 0.7071068, 0.0, 0.7071068]
