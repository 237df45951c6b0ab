constraints:
  - {index: 0, offset: [0.5, 0.5]}
  - {index: 12, offset: [0, 0]}
closed: true
