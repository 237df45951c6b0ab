constraints:
  - {index: 0, position: [0, 0]}
  - {index: -1, position: [10, -1.5]}
  - index: 15
    region: {min: [4, 2.2], max: [6, 3]}
