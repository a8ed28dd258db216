# Paper reproduction (Domberg & Schildbach, "World Models for Anomaly Detection during Model-Based
# RL Inference", sec. V): DMC walker-walk, gravity x1.5 from a chosen step, state observations.
#   reproduce_paper --env walker --out DIR [--quick]
# Sections: env (wm_monitor.envs.dmc.DmcEnvConfig), change (DmcChange), train
# (tools.train_env.EnvTrainConfig), monitor (score: monitor.error_tracker.TrackerConfig; calibration:
# monitor.calibration.CalibrationConfig), reproduce (episodes, figure), quick (per-section overrides
# for --quick: a tiny end-to-end run for the tests, not a result).
env:
  domain: walker
  task: walk
  groups: [orientations, height, velocity]   # vector order of the flattened observation
  monitored: [orientations, height, velocity]
  action_repeat: 2
  episode_steps: 500          # 25 s at 20 agent steps/s
change:
  at_step: 250                # x_250 is the first state under 1.5 g
  kind: gravity
  factor: 1.5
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
  max_wall_minutes: 105.0     # this session's run (2026-12-16): 105 min on one core of the 2-core VM
monitor:
  score:
    horizon: 16
    ema_alpha: 0.3
    warmup_steps: 16
  persistence_steps: 3
  calibration:
    false_alarm_target_per_hour: 1.0
    # floor of a normaliser scale: a fallen, still walker's orientations have ~0 nominal spread,
    # and the quadcopter's 1e-6 then turns float noise into scores of thousands
    min_scale: 0.001
reproduce:
  model: models/paper_walker.pt   # loaded when the file exists (not with --quick or --train)
  calibration_episodes: 20    # the issue's rule: >= 90 % of changed episodes tripped, 0 trips on
  nominal_episodes: 20        # >= 20 nominal ones (thresholds from other nominal seeds)
  changed_episodes: 20
  figure_variables: [height.0, velocity.0, velocity.2]
  figure_age: 8               # predicted: the value predicted this many steps before
  figure_ema_alpha: 0.1       # smoothing of eq. 1 / eq. 2 in the figure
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
