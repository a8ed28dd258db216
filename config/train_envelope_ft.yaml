# Fine-tuning envelope_ai.pt (config/train_envelope_aa.yaml's model with the integrated position) by
# 1 000 more updates of its recipe from its weights: the control of config/train_envelope_ol.yaml
# (the same updates, seed, rates and data without the open-loop prediction loss), so that what the
# loss changes can be told from what more training changes.
extends: train_envelope_aa.yaml
train:
  model:
    integrated_groups: [[position, velocity]]  # as envelope_ai.pt (inference only)
    integration_dt: 0.03333333333333333
  run_dir: runs/envelope_ft
  output: models/envelope_ft.pt
  init_from: models/envelope_ai.pt  # its weights, normaliser and return scale
  pretrain_updates: 0         # trained weights: no pretraining phase
  total_updates: 1000
  lr_model: 1.0e-4           # a third of the from-scratch rates: fresh Adam moments on trained weights
  lr_actor: 1.0e-4
  lr_critic: 1.0e-4
  eval_every: 250
  max_wall_minutes: 90.0
