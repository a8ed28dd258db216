# The action-consistency term (ModelConfig.action_consistency_scale; wm_monitor/agent/open_loop.py)
# on top of the open-loop recipe: envelope_ol.pt plus 1 000 more updates, exactly as its control
# config/train_envelope_ol2.yaml (same seed 1, data, rates) but for the one new term. Why: given the
# actions flown, envelope_ol.pt's n-step error (0.034) is near the noise floor (0.030), while with the
# actions the actor imagines it is 0.071 (docs/agent_progress.md, session 27): the actor chooses other
# actions on imagined states than on filtered ones. The term trains the world model (the actor held
# fixed) to imagine states on which the actor acts as it flies.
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
    # its weight: the term's contribution equal to the prediction term's on the starting weights
    # (measured on envelope_ol.pt before the run, one replay of 2 demonstrations, 6 batches: the
    # prediction loss 0.369 x 10 = 3.7 against an action gap of 0.0107, so 10 x 0.369 / 0.0107 =
    # 345, rounded down to 300); fixed before the run, not tuned
    action_consistency_scale: 300.0
  threads: 1
  run_dir: runs/envelope_ac
  output: models/envelope_ac.pt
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
