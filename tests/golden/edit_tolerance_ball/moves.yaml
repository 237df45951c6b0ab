constraints:
  - {index: 0, position: [0, 0]}
  - index: -1
    position: [11, 1]
    tolerance: 0.3
