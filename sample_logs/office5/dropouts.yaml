links:
  - {robot: tb3_1, start: 45.0, end: 59.4}
  - {robot: tb3_2, start: 81.0, end: 91.8}
  - {robot: tb3_3, start: 126.0, end: 140.4}
failures:
  - {robot: tb3_0, at: 108.0}
  - {robot: tb3_3, at: 144.0}
joins:
  - {robot: tb3_4, at: 27.0}
