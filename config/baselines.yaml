# Baseline detectors of the detection benchmark (wm_monitor/monitor/baselines.py). Plain YAML, no node.
paper_horizon:
  ema_alpha: 0.3          # smoothing of e_obs_t, as the paper plots a smoothed error
  min_steps_used: 16      # emit e_obs_t only when all n states of its horizon arrived
one_step:
  ema_alpha: 0.3
linear_model:
  ema_alpha: 0.3
  rcond: null             # numpy lstsq cut-off for small singular values (null: machine precision)
attitude_limit:           # PX4 FailureDetector: FD_FAIL_R / FD_FAIL_P and FD_FAIL_R_TTRI / _P_TTRI
  roll_limit_deg: 60.0
  pitch_limit_deg: 60.0
  trigger_time_s: 0.3
