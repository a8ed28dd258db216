# Paper reproduction (Domberg & Schildbach, sec. V, the visual experiment): gymnasium's
# LunarLander-v3 with continuous actions, seen through 64x64 RGB images (the render resized with
# PIL's box filter, wm_monitor.envs.lunar_lander), pushed to the top right mid-flight.
#   reproduce_paper --env lunarlander --out DIR [--quick]
# Sections as config/paper_walker.yaml, except env (envs.lunar_lander.LanderConfig) and change
# (LanderPush). The model reads the images with a CNN (model preset "image": obs_kind image,
# agent.conv); eq. 1 over them is the mean absolute pixel error (pixels in [0, 1]).
env:
  image_size: 64
  action_repeat: 2            # 25 agent steps/s (the env runs at 50 frames/s)
  episode_steps: 300          # 12 s; a landing or a crash ends an episode sooner
change:
  at_step: 60                 # x_60 is the first state after the push (2.4 s into the flight)
  impulse: [8.0, 8.0]         # kg m/s on the ~4.8 kg lander: ~1.7 m/s to the right and up
train:
  seed: 0
  preset: image
  prefill_steps: 2500
  total_env_steps: 100000
  updates_per_collect: 1
  collect_steps: 8
  replay_capacity: 100000     # 64x64x3 float32 frames: ~4.9 GB
  log_every: 100
  eval_every: 2500
  eval_episodes: 1
  max_wall_minutes: 170.0
monitor:
  score:
    horizon: 16
    ema_alpha: 0.3
    warmup_steps: 16
  persistence_steps: 3
  calibration:
    false_alarm_target_per_hour: 1.0
    min_scale: 0.001          # the black sky's pixels have ~0 nominal error
reproduce:
  model: models/paper_lunarlander.pt   # loaded when the file exists (not with --quick or --train)
  calibration_episodes: 5
  nominal_episodes: 5
  changed_episodes: 5
  figure_variables: []        # an image model's figure shows frames and heatmaps, not variables
  figure_frame_offsets: [-1, 2, 4, 8, 16]
  figure_age: 8
  figure_ema_alpha: 0.1
quick:
  env:
    episode_steps: 40
  change:
    at_step: 20
  train:
    preset: image_tiny
    prefill_steps: 200
    total_env_steps: 400
    collect_steps: 8
    replay_capacity: 1000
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
    figure_frame_offsets: [-1, 2, 4, 8]
    figure_age: 4
