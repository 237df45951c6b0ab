# LASA Angle demo 0, every 5th sample (tests/lasa.py); two obstacles across the recorded path
constraints:
  - {index: 0, position: [-43.79310345, -3.10344828]}
  - {index: -1, position: [2.0, 1.0], tolerance: 0.5}
obstacles:
  - sphere: {center: [-32.0, 27.9], radius: 2.0}
  - box: {min: [-13.7, 22.4], max: [-11.7, 24.4]}
clearance: 0.2
