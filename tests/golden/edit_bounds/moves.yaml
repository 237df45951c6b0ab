constraints:
  - {index: 0, position: [0, 0]}
  - {index: -1, position: [10, 0]}
bounds: {min: [-1, -1], max: [11, 1.2]}
