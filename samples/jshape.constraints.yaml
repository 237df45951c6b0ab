# Move the start of the J to the right, push the bottom of the hook down,
# and end 5 mm higher than recorded.
constraints:
  - index: 0
    position: [24.0, 24.0]
  - index: 600
    offset: [0.0, -4.0]
  - index: -1
    position: [0.0, 5.0]
