links:
  - {robot: tb3_1, start: 45.0, end: 59.4}
  - {robot: tb3_2, start: 81.0, end: 91.8}
failures:
  - {robot: tb3_0, at: 108.0}
  - {robot: tb3_2, at: 153.0}
joins: []
