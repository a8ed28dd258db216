# A second fine-tuning round of the open-loop recipe: envelope_ol.pt (the candidate of session 27)
# plus 1 000 more updates with the same losses (config/train_envelope_ol.yaml), on new data (seed 1).
# It is the control of config/train_envelope_ac.yaml, which adds the action-consistency term, so that
# what that term changes can be told from what one more round changes (docs/agent_progress.md,
# session 28).
train:
  seed: 1                   # new demonstrations and collection (round 1 used seed 0)
  preset: default             # deter 256, hidden 256, 16 x 16 categoricals, 2-layer MLPs
  model:
    decoder_scale: 10.0       # reconstruction weight (see ModelConfig); DreamerV3 uses 1
    actor_obs_input: true     # actor reads (h, z) and the current observation (MODEL_CARD.md)
    # precise short-horizon predictions (agent issue, part 3): the decoder's error is trained to
    # change little from step to step, and the imagined position and velocity are anchored to the
    # last measurement (ModelConfig; docs/agent_progress.md "Anchored predictions")
    decoder_diff_scale: 10.0  # = decoder_scale: a jump in the error costs what the error does
    anchor_groups: [position, velocity]
    actor_anchored_input: true  # the actor reads the anchored prediction in imagination
    integrated_groups: [[position, velocity]]  # as envelope_ai.pt (inference only)
    integration_dt: 0.03333333333333333
    # the open-loop prediction loss (agent/open_loop.py): 16-step predictions with the actions
    # taken, scored as published (anchored). Weight = decoder_scale: an n-step prediction error
    # costs what a reconstruction error does (on envelope_ai.pt's weights the term is 0.61 against
    # a reconstruction error of 0.14, so it is then the largest term of the loss)
    open_loop_horizon: 16
    open_loop_scale: 10.0
    open_loop_starts: 128
  threads: 1
  run_dir: runs/envelope_ol2
  output: models/envelope_ol2.pt
  init_from: models/envelope_ol.pt  # its weights, normaliser and return scale
  episode_seconds: 60.0
  course_envelope: true      # courses drawn from config/course.yaml's envelope
  # demonstrations (scripted controller + correlated exploration noise, DART-style labels)
  demo_episodes: 16
  demo_noise_rate_std: 0.15
  demo_noise_thrust_std: 0.03
  noise_correlation: 0.8
  # updates
  pretrain_updates: 0         # trained weights: no pretraining phase
  total_updates: 1000
  batch_size: 16
  seq_len: 64
  imag_starts: 256
  burn_in: 8                  # window steps kept out of BC and imagination starts
  lr_model: 1.0e-4           # a third of the from-scratch rates: fresh Adam moments on trained weights
  lr_actor: 1.0e-4
  lr_critic: 1.0e-4
  adam_eps: 1.0e-6
  rl_weight: 1.0
  bc_weight: 1.0              # BC weight until pretraining ends ...
  bc_weight_final: 1.0        # BC kept at 1 for the whole run (the smallest weight that held completion)
  bc_anneal_end: 0.5          # (no effect: the final weight equals the initial one)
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
  eval_every: 250
  eval_episodes: 3
  max_wall_minutes: 90.0     # a cap: with the 62-min first stage, under the issue's 2 h on a fast VM
