constraints:
  - {index: 0, position: [-25.0, 0.0]}
  - {index: 50, offset: [3.0, -2.0]}
  - {index: -1, position: [0.0, 0.0]}
