# The reported velocity (odometry) gets a bias and extra noise for 3 s; the physics is untouched.
faults:
  - type: sensor
    start: 6.0
    duration: 3.0
    field: linear_velocity   # one of position, linear_velocity, specific_force (the accelerometer),
                             # angular_velocity (what odometry and the IMU report)
    bias: [0.3, 0.0, 0.0]    # m/s
    noise_std: 0.05          # m/s, scalar or per-axis list
