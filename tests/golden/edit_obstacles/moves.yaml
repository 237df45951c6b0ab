constraints:
  - {index: 0, position: [0, 0]}
  - {index: -1, position: [10, -1.5]}
obstacles:
  - sphere: {center: [3, 1.9], radius: 0.5}
  - box: {min: [6, 1.0], max: [7, 2.5]}
clearance: 0.1
