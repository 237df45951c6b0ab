# The goal moved 5 mm up and 3 mm right while the robot was at sample 400.
constraints:
  - index: -1
    position: [3.0, 5.0]
hold: {until: 400}
