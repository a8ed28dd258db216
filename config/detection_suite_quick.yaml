# CI variant of config/detection_suite.yaml (evaluate_detectors --quick): every fault type at its larger
# magnitude, 2 short episodes each, and 2 short nominal flights; < 3 minutes with the model load.
# Uses the committed calibration (config/monitor.yaml, config/detector_calibration.json); its numbers
# are a wiring check, not results (see the default suite for those). Seeds disjoint from calibration.
suite:
  name: quick
  model: models/envelope_ai.pt
  monitor_config: config/monitor.yaml
  baselines_config: config/baselines.yaml
  detector_calibration: config/detector_calibration.json
  grace_s: 1.0
  workers: 2
  figure_horizon: 16
  course_envelope: true     # courses drawn by seed from config/course.yaml's envelope (as the default suite)
targets:
  # The issue's targets and their rules, fixed here before the run (evaluate_detectors reports each as
  # met / not met with a 95 % interval beside it: Wilson for detection rates, Poisson for false stops,
  # the paired bootstrap over flights for AUROC differences).
  push_detection_rate: 0.95     # the push at its larger magnitude ...
  push_median_delay_s: 0.2      # ... with this median delay
  other_detection_rate: 0.90    # every other fault type at its larger magnitude
  rate_hours: 10.0              # >= this many nominal hours: judged by the rate below; fewer: no false stop at all
  max_false_stops_per_rate_hours: 1
  confidence: 0.95
calibration:
  seed_base: 200000
  flights: 600
  holdout_seed_base: 300000
  holdout_flights: 150
  episode_seconds: 60.0
  false_alarm_target_per_hour: 0.025   # as the default suite (the quick suite scores with its calibration)
  consistency_offset_quantile: 0.9  # as config/detection_suite.yaml (the shipped design's)
scenarios:
  - {name: nominal, episodes: 2, seed_base: 700000, episode_seconds: 20.0}
  - {name: push_1.0, magnitude: "1.0 m/s in 0.1 s (config/faults/push_paper.yaml)", fault: {delta_v: [0.8, 0.6, 0.0], duration: 0.1, type: push}, start: 5.0, start_jitter_s: 2.0, episodes: 2, seed_base: 710000, episode_seconds: 11.0}
  - {name: wind_0.06N, magnitude: "0.06 N (23 % of weight)", fault: {force: [0.0424, 0.0424, 0.0], type: wind}, start: 5.0, start_jitter_s: 2.0, episodes: 2, seed_base: 711000, episode_seconds: 11.0}
  - {name: actuator_0.6, magnitude: "motor 2 at 60 % thrust", fault: {factor: 0.6, motor: 2, type: actuator}, start: 5.0, start_jitter_s: 2.0, episodes: 2, seed_base: 712000, episode_seconds: 11.0}
  - {name: payload_1.5, magnitude: "mass and inertia x1.5", fault: {mass_factor: 1.5, type: payload}, start: 5.0, start_jitter_s: 2.0, episodes: 2, seed_base: 713000, episode_seconds: 11.0}
  - {name: gravity_1.5, magnitude: "gravity x1.5", fault: {factor: 1.5, type: gravity}, start: 5.0, start_jitter_s: 2.0, episodes: 2, seed_base: 714000, episode_seconds: 11.0}
  - {name: sensor_vel_0.5, magnitude: "velocity bias 0.5 m/s + 0.05 m/s noise for 3 s", fault: {bias: [0.5, 0.0, 0.0], duration: 3.0, field: linear_velocity, noise_std: 0.05, type: sensor}, start: 5.0, start_jitter_s: 2.0, episodes: 2, seed_base: 715000, episode_seconds: 11.0}
