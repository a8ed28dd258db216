# Paper reproduction (Domberg & Schildbach, sec. V, fig. "Manipulator-bring-ball"): DMC
# manipulator-bring_ball, the elbow actuator's gear x3 from a chosen step (a local change: an
# actuator defect), state observations.
#   reproduce_paper --env manipulator --out DIR [--quick]
# Sections as config/paper_walker.yaml; change.kind actuator_gear scales
# physics.named.model.actuator_gear[change.actuator] (found by name, wm_monitor.envs.dmc).
env:
  domain: manipulator
  task: bring_ball
  groups: [arm_pos, arm_vel, touch, hand_pos, object_pos, object_vel, target_pos]
  monitored: [arm_pos, arm_vel, touch, hand_pos, object_pos, object_vel, target_pos]
  action_repeat: 2
  episode_steps: 500          # 10 s at 50 agent steps/s (DMC's 1000 control steps / action_repeat)
change:
  at_step: 240                # the paper's DMC step 480 at action_repeat 2
  kind: actuator_gear
  actuator: elbow
  factor: 3.0
train:
  seed: 0
  preset: default
  prefill_steps: 2500
  total_env_steps: 100000
  updates_per_collect: 1
  collect_steps: 8
  log_every: 100
  eval_every: 2500
  eval_episodes: 1
  max_wall_minutes: 45.0      # this session's run (2026-12-16): the core left after the benchmarks, 45 min
monitor:
  score:
    horizon: 16
    ema_alpha: 0.3
    warmup_steps: 16
  persistence_steps: 3
  calibration:
    false_alarm_target_per_hour: 1.0
    min_scale: 0.001          # as the walker: still joints have ~0 nominal spread
reproduce:
  model: models/paper_manipulator.pt   # loaded when the file exists (not with --quick or --train)
  calibration_episodes: 20    # the issue's rule: >= 90 % of changed episodes tripped, 0 trips on
  nominal_episodes: 20        # >= 20 nominal ones (thresholds from other nominal seeds)
  changed_episodes: 20
  # the elbow's angular velocity (arm_vel: root, shoulder, elbow, wrist, ...), the ball's x velocity,
  # a fingertip touch sensor (the paper's fig.)
  figure_variables: [arm_vel.2, arm_vel.3, object_vel.0, touch.0]
  figure_age: 8
  figure_ema_alpha: 0.1
quick:
  env:
    episode_steps: 60
  change:
    at_step: 40
  train:
    preset: tiny
    prefill_steps: 200
    total_env_steps: 400
    collect_steps: 8
    log_every: 10
    eval_every: 1000
    update:
      batch_size: 4
      seq_len: 16
      imag_starts: 16
      burn_in: 4
  monitor:
    score:
      horizon: 8
      ema_alpha: 0.3
      warmup_steps: 4
  reproduce:
    calibration_episodes: 2
    nominal_episodes: 1
    changed_episodes: 1
    figure_age: 4
