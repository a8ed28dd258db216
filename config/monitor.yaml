# Parameters of the `monitor` node (ROS 2 params file). Fields: docs/ARCHITECTURE.md, section
# "Monitor logic". The `calibrate` command rewrites decision/score/calibration/normaliser in place
# (PyYAML keeps no comments, so keep the documentation in ARCHITECTURE.md).
# Until calibrated (calibration.calibrated: false) there is no normaliser: the early score is the raw
# mean absolute error over the monitored variables, and the thresholds below are in those units
# (placeholders from the paper's PyFlyt flight: nominal error < 0.25, a push peaks above 0.5).
monitor:
  ros__parameters:
    horizon: 16
    monitored_groups: [position, velocity, acceleration, angular_velocity]
    score:
      ema_alpha: 0.3
      combine: mean
      min_predictions: 1
      warmup_steps: 16
    decision:
      warn_threshold: 0.3
      error_threshold: 0.5
      persistence_steps: 3
      state_timeout_s: 0.2
      latch: true
    calibration:
      calibrated: false
