# written by msotool simulate: the truth behind the recordings
scenario: building7
world: building
seed: 7
duration_s: 300.0
format: mcap
start_ns: 1700000000000000000
robots:
  tb3_0:
    recording:
      start_s: 0.0
      end_s: 180.0
    odometry_error:
      scale: 0.02
      yaw_bias_deg_per_s: 0.5
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 71.84
      - 72.394
  tb3_1:
    recording:
      start_s: 0.0
      end_s: 300.0
    odometry_error:
      scale: 0.0
      yaw_bias_deg_per_s: 0.0
      slip_rate_per_min: 0.0
      drift_free: true
    slips_s: []
  tb3_2:
    recording:
      start_s: 0.0
      end_s: 300.0
    odometry_error:
      scale: -0.04
      yaw_bias_deg_per_s: -0.9
      slip_rate_per_min: 2.0
      drift_free: false
    slips_s:
    - - 18.417
      - 19.404
    - - 24.48
      - 25.658
    - - 44.802
      - 45.371
    - - 48.493
      - 49.199
    - - 65.74
      - 66.764
    - - 68.24
      - 69.657
    - - 77.078
      - 77.651
    - - 85.812
      - 86.369
    - - 94.207
      - 95.623
    - - 99.803
      - 100.648
    - - 272.702
      - 273.833
    - - 277.999
      - 279.111
    - - 292.53
      - 293.327
  tb3_3:
    recording:
      start_s: 0.0
      end_s: 300.0
    odometry_error:
      scale: 0.03
      yaw_bias_deg_per_s: 0.7
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 82.316
      - 82.877
    - - 85.832
      - 86.851
    - - 111.906
      - 112.94
  tb3_4:
    recording:
      start_s: 0.0
      end_s: 300.0
    odometry_error:
      scale: -0.02
      yaw_bias_deg_per_s: -0.5
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 39.407
      - 40.734
    - - 126.908
      - 127.471
    - - 235.541
      - 236.556
    - - 269.376
      - 270.608
    - - 287.793
      - 288.943
  tb3_5:
    recording:
      start_s: 0.0
      end_s: 240.0
    odometry_error:
      scale: 0.05
      yaw_bias_deg_per_s: 0.3
      slip_rate_per_min: 1.5
      drift_free: false
    slips_s:
    - - 31.994
      - 33.242
    - - 56.889
      - 57.711
    - - 63.846
      - 65.251
    - - 81.632
      - 82.765
    - - 93.464
      - 94.172
    - - 139.11
      - 140.451
    - - 184.038
      - 185.247
    - - 189.683
      - 190.565
  tb3_6:
    recording:
      start_s: 45.0
      end_s: 300.0
    odometry_error:
      scale: -0.03
      yaw_bias_deg_per_s: 1.0
      slip_rate_per_min: 1.0
      drift_free: false
    slips_s:
    - - 48.706
      - 50.079
    - - 135.755
      - 137.226
    - - 177.371
      - 178.519
    - - 213.754
      - 214.673
    - - 243.823
      - 245.078
    - - 288.472
      - 289.323
