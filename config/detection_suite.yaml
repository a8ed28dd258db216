# Detection benchmark suite (evaluate_detectors) and calibration flights (calibrate).
# Format: wm_monitor/evaluation/detection_suite.py. Seeds of calibration, held-out check and every scenario are
# disjoint (checked). Episode k of a scenario flies seed seed_base + k; its fault starts at
# start + u * start_jitter_s, u ~ U(0, 1) from the seed, so faults hit different phases of the course.
# Magnitudes were chosen from physics before any run (not tuned on these seeds). For each fault type
# the scenario listed LAST is its larger magnitude (the one the targets and the flight figure use).
# Scenario seeds are 57x0000.. and 58x0000.. since session 22: the score EMAs start from 0 (ab9d4dd),
# chosen on the long run's 46x flights, so the default suite is flown on seeds no design has seen.
# 48x/49x (session 18-21: the paired test of the consistency offset, plan fixed in session 17, and the
# shipped design's runs) and 46x (the 20-h long run) are development data now. 44x/45x flew the 0.025 / h budget (session 16,
# below) and both envelope models, and motivated the offset: development data now; 42x/43x scored ours
# with the kinematic consistency term (monitor.consistency, session 14) on the 0.1 / h calibration, 38x/39x were flown once with the term left out of the benchmark's ours by a
# plumbing bug (since fixed), 36x/37x scored envelope_aa.pt's world-model score alone, the 14x/15x
# seeds models/envelope_bc.pt (its results: docs/detection_results_envelope_bc.json), 34x/35x a rejected
# score, and the earlier 4x0000.. and 6x0000.. seeds earlier designs; all of them are development data now. Every flight draws its course from the envelope (course_envelope).
suite:
  name: default
  model: models/envelope_ai.pt      # since session 17 (envelope_aa.pt on 44x/45x: docs/detection_results.json)
  monitor_config: config/monitor.yaml              # ours: written by calibrate (Calibration.save)
  baselines_config: config/baselines.yaml
  detector_calibration: config/detector_calibration.json   # baselines: written by calibrate
  grace_s: 1.0              # s after a fault ends in which an alarm still counts as a detection
  workers: 2
  figure_horizon: 16        # the flight figures plot the prediction made 16 steps before
  course_envelope: true     # every flight's course and start drawn by seed from config/course.yaml's envelope
# Calibration budget, derived from the issue's false-stop target (session 16): the long run
# (config/detection_suite_long.yaml) allows at most 1 false stop in 20 nominal hours. A calibration that is exactly right at rate r passes that rule with
# probability P(N <= 1 | 20 r); for 0.9 it needs r <= 0.0266 / h, so the budget is 0.025 / h (0.91; the
# default nominal hour's "no false stop" then holds with 0.975). The 0.1 / h before (1 per 10 h) passed
# it with 0.41 only. 10 h of calibration flights can show rates down to ~1 / 10 h, so the threshold is
# extrapolated from the exponential tail of the flights' persistent peaks (calibration.tail_threshold).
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
  drift_detection_rate: 0.90    # slow drifts (scenarios with twins): ours alarms before the vehicle is ...
  drift_tracking_error_m: 0.2   # ... this far from where its fault-free twin is, in this share of flights
calibration:
  seed_base: 200000         # calibration flights 200000..
  flights: 600              # 10 flight-hours (200000..200599)
  holdout_seed_base: 300000 # held-out check flights 300000..
  holdout_flights: 150      # 2.5 flight-hours
  episode_seconds: 60.0
  false_alarm_target_per_hour: 0.025  # from the targets (above); 12.5 h cannot verify it (evaluate_detectors --long measures it)
  consistency_offset_quantile: 0.9  # the consistency term's offset (adopted in session 19: docs/paired_adoption_offset09.json)
scenarios:
  - {name: nominal, episodes: 60, seed_base: 5700000, episode_seconds: 60.0}   # 1 nominal flight-hour
  # push: a brief force (paper's broomstick hit), given as a velocity change over 0.1 s
  # near the detection limit (the harder suite): half the smaller magnitude, chosen from physics
  - name: push_0.25
    magnitude: "0.25 m/s in 0.1 s"
    fault: {type: push, duration: 0.1, delta_v: [0.2, 0.15, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5712000
    episode_seconds: 16.0
  - name: push_0.5
    magnitude: "0.5 m/s in 0.1 s"
    fault: {type: push, duration: 0.1, delta_v: [0.4, 0.3, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5710000
    episode_seconds: 16.0
  - name: push_1.0
    magnitude: "1.0 m/s in 0.1 s (config/faults/push_paper.yaml)"
    fault: {type: push, duration: 0.1, delta_v: [0.8, 0.6, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5711000
    episode_seconds: 16.0
  # wind: a sustained force from the south-west (weight of the cf2x: 0.265 N)
  - name: wind_0.015N
    magnitude: "0.015 N (6 % of weight)"
    fault: {type: wind, force: [0.0106, 0.0106, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5722000
    episode_seconds: 16.0
  - name: wind_0.03N
    magnitude: "0.03 N (11 % of weight)"
    fault: {type: wind, force: [0.0212, 0.0212, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5720000
    episode_seconds: 16.0
  - name: wind_0.06N
    magnitude: "0.06 N (23 % of weight)"
    fault: {type: wind, force: [0.0424, 0.0424, 0.0]}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5721000
    episode_seconds: 16.0
  # actuator: motor 2 (front-left) loses thrust until the end of the flight
  - name: actuator_0.9
    magnitude: "motor 2 at 90 % thrust"
    fault: {type: actuator, motor: 2, factor: 0.9}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5732000
    episode_seconds: 16.0
  - name: actuator_0.8
    magnitude: "motor 2 at 80 % thrust"
    fault: {type: actuator, motor: 2, factor: 0.8}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5730000
    episode_seconds: 16.0
  - name: actuator_0.6
    magnitude: "motor 2 at 60 % thrust"
    fault: {type: actuator, motor: 2, factor: 0.6}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5731000
    episode_seconds: 16.0
  # payload: mass (and inertia, same factor) picked up
  - name: payload_1.1
    magnitude: "mass and inertia x1.1"
    fault: {type: payload, mass_factor: 1.1}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5742000
    episode_seconds: 16.0
  - name: payload_1.2
    magnitude: "mass and inertia x1.2"
    fault: {type: payload, mass_factor: 1.2}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5740000
    episode_seconds: 16.0
  - name: payload_1.5
    magnitude: "mass and inertia x1.5"
    fault: {type: payload, mass_factor: 1.5}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5741000
    episode_seconds: 16.0
  # gravity: a global change (the paper's Walker experiment: +50 %)
  - name: gravity_1.1
    magnitude: "gravity x1.1"
    fault: {type: gravity, factor: 1.1}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5752000
    episode_seconds: 16.0
  - name: gravity_1.2
    magnitude: "gravity x1.2"
    fault: {type: gravity, factor: 1.2}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5750000
    episode_seconds: 16.0
  - name: gravity_1.5
    magnitude: "gravity x1.5"
    fault: {type: gravity, factor: 1.5}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5751000
    episode_seconds: 16.0
  # sensor: the reported velocity (odometry) is biased and noisy for 3 s; the physics is untouched
  - name: sensor_vel_0.1
    magnitude: "velocity bias 0.1 m/s + 0.01 m/s noise for 3 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.1, 0.0, 0.0], noise_std: 0.01, duration: 3.0}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5762000
    episode_seconds: 16.0
  - name: sensor_vel_0.2
    magnitude: "velocity bias 0.2 m/s + 0.02 m/s noise for 3 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.2, 0.0, 0.0], noise_std: 0.02, duration: 3.0}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5760000
    episode_seconds: 16.0
  - name: sensor_vel_0.5
    magnitude: "velocity bias 0.5 m/s + 0.05 m/s noise for 3 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.5, 0.0, 0.0], noise_std: 0.05, duration: 3.0}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5761000
    episode_seconds: 16.0
  # Slow drifts (the harder suite): the fault grows over 10 s (profile ramp). Each seed is also flown without
  # the fault (twin), so the benchmark reports whether a detector alarmed before the vehicle was 0.2 m from
  # where it would have been. Magnitudes at the end of the ramp are the abrupt scenarios' larger ones.
  - name: actuator_ramp_0.6
    magnitude: "motor 2 losing thrust to 60 % over 10 s"
    fault: {type: actuator, motor: 2, factor: 0.6, profile: {shape: ramp, ramp_s: 10.0}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5770000
    episode_seconds: 25.0
    twin: true
  - name: wind_ramp_0.06N
    magnitude: "wind building to 0.06 N over 10 s"
    fault: {type: wind, force: [0.0424, 0.0424, 0.0], profile: {shape: ramp, ramp_s: 10.0}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5771000
    episode_seconds: 25.0
    twin: true
  - name: sensor_vel_ramp_0.5
    magnitude: "velocity bias drifting in to 0.5 m/s over 10 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.5, 0.0, 0.0], profile: {shape: ramp, ramp_s: 10.0}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5772000
    episode_seconds: 25.0
    twin: true
  - name: sensor_pos_ramp_0.5
    magnitude: "position bias drifting in to 0.5 m over 10 s"
    fault: {type: sensor, field: position, bias: [0.354, 0.354, 0.0], profile: {shape: ramp, ramp_s: 10.0}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5773000
    episode_seconds: 25.0
    twin: true
  # Intermittent faults (profile bursts): active for on_s, then off for off_s, over 8 s
  - name: actuator_bursts_0.6
    magnitude: "motor 2 at 60 % thrust for 0.3 s every 2 s, over 8 s"
    fault: {type: actuator, motor: 2, factor: 0.6, duration: 8.0, profile: {shape: bursts, on_s: 0.3, off_s: 1.7}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5780000
    episode_seconds: 20.0
  - name: sensor_vel_bursts_0.5
    magnitude: "velocity bias 0.5 m/s for 0.2 s every 2 s, over 8 s"
    fault: {type: sensor, field: linear_velocity, bias: [0.5, 0.0, 0.0], duration: 8.0, profile: {shape: bursts, on_s: 0.2, off_s: 1.8}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5781000
    episode_seconds: 20.0
  # Sinusoidal drifts (profile sine; reported as they come, also when nothing catches them)
  - name: wind_sine_0.06N
    magnitude: "wind swinging +-0.06 N with a 6 s period"
    fault: {type: wind, force: [0.0424, 0.0424, 0.0], profile: {shape: sine, period_s: 6.0}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5790000
    episode_seconds: 25.0
    twin: true
  - name: sensor_pos_sine_0.3
    magnitude: "position bias swinging +-0.3 m with a 10 s period"
    fault: {type: sensor, field: position, bias: [0.212, 0.212, 0.0], profile: {shape: sine, period_s: 10.0}}
    start: 6.0
    start_jitter_s: 4.0
    episodes: 12
    seed_base: 5791000
    episode_seconds: 25.0
    twin: true
  # Faults in a corner turn (start_after_corner): the fault starts 0-0.5 s after the agent reaches its 2nd corner,
  # when it turns onto the next edge (a flight that never gets there flies without its fault)
  - name: push_turn_0.5
    magnitude: "0.5 m/s in 0.1 s, 0-0.5 s after the 2nd corner"
    fault: {type: push, duration: 0.1, delta_v: [0.4, 0.3, 0.0]}
    start: 0.0
    start_jitter_s: 0.5
    start_after_corner: 2
    episodes: 12
    seed_base: 5800000
    episode_seconds: 25.0
  - name: actuator_turn_0.8
    magnitude: "motor 2 at 80 % thrust from 0-0.5 s after the 2nd corner"
    fault: {type: actuator, motor: 2, factor: 0.8}
    start: 0.0
    start_jitter_s: 0.5
    start_after_corner: 2
    episodes: 12
    seed_base: 5801000
    episode_seconds: 25.0
