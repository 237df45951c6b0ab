# Fig. 6: compress the wave from 10 to 6 units and raise its first crest.
# Only the start drives the alignment (a translation): the methods, not a
# uniform scale, have to absorb the compression.
constraints:
  - index: 0
    position: [0.0, 0.0]
  - index: 20
    position: [2.0, 3.0]
  - index: -1
    position: [6.0, 0.0]
align: [0]
