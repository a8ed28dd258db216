# Long variant of config/detection_suite.yaml (evaluate_detectors --long): 20 nominal flight-hours and 40
# episodes per fault scenario of the original six fault types. Not run in CI: 22 flight-hours. On 2 cores
# flying alone: ~1.8 h on session 21's VM, ~3.7 h on session 24's (a 60-s nominal flight: 20-22 s of CPU),
# so it is flown in parts of one commit (--jobs 0:300, 300:600, 600:900, 900:1200, 1200:1680), each part's
# result committed, and joined with --merge (wm_monitor/evaluation/benchmark_parts.py); less with --ray.
# While a run is in parts, leave this file as it is: --merge refuses parts of another suite file (sha256).
# The issue's false-stop target, <= 1 false stop in >= 20 h, is the rule below (a calibration exactly at
# its 0.025 / h budget passes it with probability 0.91).
# Ours and the baselines are scored with the default suite's calibration (config/monitor.yaml,
# config/detector_calibration.json: 10 h of nominal flights on seeds 200000.., 2.5 h held out 300000..;
# the calibration section below is the same). Scenario seeds are 59x0000.. since session 22 (the score
# EMAs start from 0, chosen on the 46x flights of the 20-h run of sessions 20-21; no run has flown 59x);
# 46x0000.. are development data now; 41x0000.. were the 10-h run of session 17 (envelope_ai.pt, the 0.025 / h calibration),
# 40x0000.. the kinematic consistency term (session 14) on the 0.1 / h calibration, the earlier
# 8x0000.. (envelope_bc.pt, square_default.pt) and 5x0000.. seeds other designs; all are development
# data now. The targets and their pass rules below were fixed before this run.
suite:
  name: long
  model: models/envelope_ai.pt
  monitor_config: config/monitor.yaml              # ours: written by calibrate (Calibration.save)
  baselines_config: config/baselines.yaml
  detector_calibration: config/detector_calibration.json   # baselines: written by calibrate
  grace_s: 1.0              # s after a fault ends in which an alarm still counts as a detection
  workers: 2
  figure_horizon: 16        # the flight figures plot the prediction made 16 steps before
  course_envelope: true     # courses drawn by seed from config/course.yaml's envelope (as the default suite)
targets:
  # The issue's targets and their rules, fixed here before the run (evaluate_detectors reports each as
  # met / not met with a 95 % interval beside it: Wilson for detection rates, Poisson for false stops,
  # the paired bootstrap over flights for AUROC differences).
  push_detection_rate: 0.95     # the push at its larger magnitude ...
  push_median_delay_s: 0.2      # ... with this median delay
  other_detection_rate: 0.90    # every other fault type at its larger magnitude
  rate_hours: 20.0              # >= this many nominal hours: judged by the rate below; fewer: no false stop at all
  max_false_stops_per_rate_hours: 1
  confidence: 0.95
calibration:
  seed_base: 200000         # calibration flights 200000.. (600 flights: 200000..200599)
  flights: 600              # 10 flight-hours
  holdout_seed_base: 300000 # held-out check flights 300000..
  holdout_flights: 150      # 2.5 flight-hours
  episode_seconds: 60.0
  false_alarm_target_per_hour: 0.025   # as config/detection_suite.yaml (derived there from the targets)
  consistency_offset_quantile: 0.9  # the consistency term's offset (adopted in session 19: docs/paired_adoption_offset09.json)
scenarios:
  - {name: nominal, episodes: 1200, seed_base: 5900000, episode_seconds: 60.0}  # 20 nominal flight-hours
  # push: a brief force (paper's broomstick hit), given as a velocity change over 0.1 s
  - name: push_0.5
    magnitude: "0.5 m/s in 0.1 s"
    fault: {type: push, duration: 0.1, delta_v: [0.4, 0.3, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5910000
    episode_seconds: 16.0
  - name: push_1.0
    magnitude: "1.0 m/s in 0.1 s (config/faults/push_paper.yaml)"
    fault: {type: push, duration: 0.1, delta_v: [0.8, 0.6, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5911000
    episode_seconds: 16.0
  # wind: a sustained force from the south-west (weight of the cf2x: 0.265 N)
  - name: wind_0.03N
    magnitude: "0.03 N (11 % of weight)"
    fault: {type: wind, force: [0.0212, 0.0212, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5920000
    episode_seconds: 16.0
  - name: wind_0.06N
    magnitude: "0.06 N (23 % of weight)"
    fault: {type: wind, force: [0.0424, 0.0424, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5921000
    episode_seconds: 16.0
  # actuator: motor 2 (front-left) loses thrust until the end of the flight
  - name: actuator_0.8
    magnitude: "motor 2 at 80 % thrust"
    fault: {type: actuator, motor: 2, factor: 0.8}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5930000
    episode_seconds: 16.0
  - name: actuator_0.6
    magnitude: "motor 2 at 60 % thrust"
    fault: {type: actuator, motor: 2, factor: 0.6}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5931000
    episode_seconds: 16.0
  # payload: mass (and inertia, same factor) picked up
  - name: payload_1.2
    magnitude: "mass and inertia x1.2"
    fault: {type: payload, mass_factor: 1.2}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5940000
    episode_seconds: 16.0
  - name: payload_1.5
    magnitude: "mass and inertia x1.5"
    fault: {type: payload, mass_factor: 1.5}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5941000
    episode_seconds: 16.0
  # gravity: a global change (the paper's Walker experiment: +50 %)
  - name: gravity_1.2
    magnitude: "gravity x1.2"
    fault: {type: gravity, factor: 1.2}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5950000
    episode_seconds: 16.0
  - name: gravity_1.5
    magnitude: "gravity x1.5"
    fault: {type: gravity, factor: 1.5}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5951000
    episode_seconds: 16.0
  # sensor: the reported velocity (odometry) is biased and noisy for 3 s; the physics is untouched
  - name: sensor_vel_0.2
    magnitude: "velocity bias 0.2 m/s + 0.02 m/s noise for 3 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.2, 0.0, 0.0], noise_std: 0.02, duration: 3.0}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5960000
    episode_seconds: 16.0
  - name: sensor_vel_0.5
    magnitude: "velocity bias 0.5 m/s + 0.05 m/s noise for 3 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.5, 0.0, 0.0], noise_std: 0.05, duration: 3.0}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 40
    seed_base: 5961000
    episode_seconds: 16.0
