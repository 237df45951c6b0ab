# Fig. 7: keep both ends, move the corner at (6, 2) up by 2 and right by 1.
# Only the ends drive the alignment, so the reference stays where it is.
constraints:
  - index: 0
    position: [0.0, 0.0]
  - index: 9
    offset: [1.0, 2.0]
  - index: -1
    position: [10.0, 2.0]
align: [0, -1]
