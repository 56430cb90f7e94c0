links:
  - {robot: tb3_1, start: 37.5, end: 49.5}
  - {robot: tb3_2, start: 67.5, end: 76.5}
failures:
  - {robot: tb3_0, at: 90.0}
  - {robot: tb3_2, at: 127.5}
joins: []
