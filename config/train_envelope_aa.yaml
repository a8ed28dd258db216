# config/train_envelope_bc.yaml (the envelope model with BC kept at 1) with one change: in
# imagination the actor reads the anchored prediction instead of the bare decode
# (ModelConfig.actor_anchored_input), in training and inference alike. Measured before this run
# (benchmarks/anchored_predictions.py --actor-anchored, inference only, on envelope_bc.pt): eq. 1
# 0.139 -> 0.106 with the same weights. Everything else, seed included, is the same recipe.
# (`train` writes the whole resolved config to <run_dir>/config.yaml.)
extends: train_envelope_bc.yaml
train:
  model:
    actor_anchored_input: true  # the actor reads the anchored prediction in imagination
  run_dir: runs/envelope_aa
  output: models/envelope_aa.pt
