# written by msotool simulate: the truth behind the recordings
scenario: office5
world: office
seed: 5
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
    - - 31.874
      - 33.127
    - - 36.488
      - 37.009
    - - 62.577
      - 63.642
    - - 71.903
      - 72.706
    - - 101.098
      - 101.724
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
      end_s: 180.0
    odometry_error:
      scale: -0.04
      yaw_bias_deg_per_s: -0.9
      slip_rate_per_min: 2.0
      drift_free: false
    slips_s:
    - - 111.831
      - 112.623
  tb3_3:
    recording:
      start_s: 0.0
      end_s: 144.0
    odometry_error:
      scale: 0.03
      yaw_bias_deg_per_s: 0.7
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 26.236
      - 27.431
    - - 115.127
      - 116.258
  tb3_4:
    recording:
      start_s: 27.0
      end_s: 180.0
    odometry_error:
      scale: -0.02
      yaw_bias_deg_per_s: -0.5
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 31.906
      - 32.594
    - - 46.49
      - 47.113
    - - 64.748
      - 66.071
