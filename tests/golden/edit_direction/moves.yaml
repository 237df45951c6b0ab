constraints:
  - {index: 0, position: [0, 0], direction: [0, 1]}
  - {index: -1, position: [10, -1.5]}
