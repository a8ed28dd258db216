# The square-course model models/square_default.pt (the nodes' default until 2026-12-16; the shipped
# model is now models/envelope_aa.pt, config/train_envelope_aa.yaml). Sized for a 2-core CPU (one torch
# thread; measured ~1.7 updates/s of world model + actor + critic on the shared 2-core VM): the
# shipped run took 45.5 min from scratch (models/MODEL_CARD.md).
train:
  seed: 0
  preset: default             # deter 256, hidden 256, 16 x 16 categoricals, 2-layer MLPs
  model:
    decoder_scale: 10.0       # reconstruction weight (see ModelConfig); DreamerV3 uses 1
    actor_obs_input: true     # actor reads (h, z) and the current observation (MODEL_CARD.md)
  threads: 1
  run_dir: runs/default
  output: models/square_default.pt
  episode_seconds: 60.0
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
