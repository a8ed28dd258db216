# Larger preset for a machine with a GPU (not used for the shipped model, which is CPU-trained).
# Note: the trainer runs on the CPU device today; this config is the bigger network + longer run.
train:
  seed: 0
  preset: gpu                 # deter 512, hidden 512, 32 x 16 categoricals, 3-layer MLPs
  model: {}
  threads: 8
  run_dir: runs/gpu
  output: models/square_gpu.pt
  episode_seconds: 60.0
  demo_episodes: 32
  demo_noise_rate_std: 0.06
  demo_noise_thrust_std: 0.02
  noise_correlation: 0.8
  pretrain_updates: 5000
  total_updates: 30000
  batch_size: 16
  seq_len: 64
  imag_starts: 1024
  lr_model: 1.0e-4
  lr_actor: 3.0e-5
  lr_critic: 3.0e-5
  adam_eps: 1.0e-6
  rl_weight: 1.0
  bc_weight: 1.0
  updates_per_collect: 20
  collect_steps: 300
  actor_noise_std: 0.03
  online_demo_fraction: 0.25
  replay_capacity: 1000000
  log_every: 100
  checkpoint_every: 1000
  eval_every: 2500
  eval_episodes: 5
  max_wall_minutes: 600.0
