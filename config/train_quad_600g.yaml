# Training run for the 600 g quad (config/vehicles/quad_600g.yaml): the shipped models/quad_600g.pt.
# The default recipe (config/train_default.yaml) unchanged but for the airframe, the run folder and
# the output file: the scripted controller flies this airframe too (its hover thrust comes from the
# sim), so the same demonstrations, schedule and DAgger collection apply.
train:
  seed: 0
  preset: default             # deter 256, hidden 256, 16 x 16 categoricals, 2-layer MLPs
  model:
    decoder_scale: 10.0       # reconstruction weight (see ModelConfig); DreamerV3 uses 1
    actor_obs_input: true     # actor reads (h, z) and the current observation (MODEL_CARD.md)
  threads: 1
  run_dir: runs/quad_600g
  output: models/quad_600g.pt
  episode_seconds: 60.0
  vehicle_file: quad_600g
  # demonstrations (scripted controller + correlated exploration noise, DART-style labels)
  demo_episodes: 16
  demo_noise_rate_std: 0.15
  demo_noise_thrust_std: 0.03
  noise_correlation: 0.8
  # updates
  pretrain_updates: 600       # world model + behaviour cloning only, then DAgger-style collection
  total_updates: 4500
  batch_size: 16
  seq_len: 64
  imag_starts: 256
  burn_in: 8                  # window steps kept out of BC and imagination starts
  lr_model: 3.0e-4
  lr_actor: 3.0e-4
  lr_critic: 1.0e-4
  adam_eps: 1.0e-6
  rl_weight: 1.0
  bc_weight: 1.0              # BC on scripted labels stays in the actor loss (see MODEL_CARD.md)
  # online collection: the learned actor flies between update batches
  updates_per_collect: 25
  collect_steps: 300
  actor_noise_std: 0.03
  online_demo_fraction: 0.2
  dagger_beta_max: 0.5       # actor episodes mix in the controller action with beta ~ U(0, 0.5)
  replay_capacity: 300000
  # bookkeeping
  log_every: 25
  checkpoint_every: 250
  eval_every: 500
  eval_episodes: 3
  max_wall_minutes: 85.0
