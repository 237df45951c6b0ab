# A wavy loop of 150 samples (radius 10 +- 1, five waves); a disc across its closing
# segment (sample 149 to sample 0) and a box across it a third of the way round
constraints:
  - {index: 18, position: [7.4767, 7.1138]}
  - {index: 75, position: [-10.5, 1.0], tolerance: 0.4}
  - {index: 112, region: {min: [-1, -12], max: [1, -10.8]}}
obstacles:
  - sphere: {center: [9.89175, -0.205025], radius: 2.0}
  - box: {min: [-5.85, 6.64], max: [-3.85, 8.64]}
clearance: 0.1
closed: true
