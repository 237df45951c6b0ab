# Keep the recorded start, end within 0.5 mm of the recorded end, and go
# around a disc on the straight stroke and a box on the hook (both lie
# across the recorded path), keeping 0.5 mm from each.
constraints:
  - index: 0
    position: [19.62962963, 24.44444444]
  - index: -1
    position: [0.0, 0.0]
    tolerance: 0.5
obstacles:
  - sphere: {center: [20.4, 6.2], radius: 2.0}
  - box: {min: [6.0, -20.5], max: [9.5, -17.0]}
clearance: 0.5
