# Fig. 5: keep both ends, lift the middle sample by 2.
# Only the ends drive the alignment, so the reference stays where it is.
constraints:
  - index: 0
    position: [0.0, 0.0]
  - index: 20
    offset: [0.0, 2.0]
  - index: -1
    position: [10.0, 0.0]
align: [0, -1]
