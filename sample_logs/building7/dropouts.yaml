links:
  - {robot: tb3_1, start: 75.0, end: 99.0}
  - {robot: tb3_2, start: 135.0, end: 153.0}
  - {robot: tb3_3, start: 210.0, end: 234.0}
failures:
  - {robot: tb3_0, at: 180.0}
  - {robot: tb3_5, at: 240.0}
joins:
  - {robot: tb3_6, at: 45.0}
