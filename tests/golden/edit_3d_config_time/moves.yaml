constraints:
  - {index: start, offset: [0.0, 0.0, 0.0]}
  - {time: 1.0, offset: [0.0, 0.0, 0.3]}
  - {index: end, position: [0.0, 0.2, 1.2], weight: 2.0}
align: [0, -1]
