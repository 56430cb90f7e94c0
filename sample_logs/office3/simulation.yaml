# written by msotool simulate: the truth behind the recordings
scenario: office3
world: office
seed: 3
duration_s: 180.0
format: mcap
start_ns: 1700000000000000000
robots:
  tb3_0:
    recording:
      start_s: 0.0
      end_s: 108.0
    odometry_error:
      scale: 0.02
      yaw_bias_deg_per_s: 0.5
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 12.558
      - 13.437
    - - 59.494
      - 60.612
    - - 88.204
      - 89.085
  tb3_1:
    recording:
      start_s: 0.0
      end_s: 180.0
    odometry_error:
      scale: 0.0
      yaw_bias_deg_per_s: 0.0
      slip_rate_per_min: 0.0
      drift_free: true
    slips_s: []
  tb3_2:
    recording:
      start_s: 0.0
      end_s: 153.0
    odometry_error:
      scale: -0.04
      yaw_bias_deg_per_s: -0.9
      slip_rate_per_min: 2.0
      drift_free: false
    slips_s:
    - - 1.052
      - 1.647
    - - 20.896
      - 22.285
    - - 35.03
      - 35.651
    - - 55.163
      - 56.334
    - - 68.349
      - 68.896
    - - 69.432
      - 70.703
    - - 76.006
      - 77.014
