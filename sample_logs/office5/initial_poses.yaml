robots:
  tb3_0: {initial_pose: [1.0, 4.0, 0.0]}
  tb3_1: {initial_pose: [11.0, 4.0, 2.9]}
  tb3_2: {initial_pose: [6.0, 2.6, 1.5708]}
  tb3_3: {initial_pose: [2.0, 6.2, -1.5708]}
  tb3_4: {initial_pose: [8.2, 6.1, 0.8]}
