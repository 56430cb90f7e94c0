robots:
  tb3_0: {initial_pose: [2.0, 10.0, 0.0]}
  tb3_1: {initial_pose: [28.0, 10.0, 3.0]}
  tb3_2: {initial_pose: [15.0, 2.0, 1.5708]}
  tb3_3: {initial_pose: [15.0, 18.0, -1.5708]}
  tb3_4: {initial_pose: [7.0, 13.5, -0.8]}
  tb3_5: {initial_pose: [23.0, 6.0, 2.4]}
  tb3_6: {initial_pose: [15.0, 10.0, 0.8]}
