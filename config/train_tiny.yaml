# CI smoke config: the whole train -> checkpoint -> load path in well under a minute on one core.
train:
  seed: 0
  preset: tiny
  run_dir: runs/tiny
  output: runs/tiny/square_tiny.pt
  episode_seconds: 5.0        # 150 control steps
  demo_episodes: 2
  pretrain_updates: 4
  total_updates: 10
  batch_size: 4
  seq_len: 16
  imag_starts: 16
  burn_in: 4
  updates_per_collect: 3
  collect_steps: 60
  log_every: 2
  checkpoint_every: 5
  eval_every: 10
  eval_episodes: 1
  max_wall_minutes: 5.0
