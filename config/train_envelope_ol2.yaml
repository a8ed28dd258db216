# A second fine-tuning round of the open-loop recipe: envelope_ol.pt (the candidate of session 27)
# plus 1 000 more updates with the same losses (config/train_envelope_ol.yaml), on new data (seed 1).
# It is the control of config/train_envelope_ac.yaml, which adds the action-consistency term, so that
# what that term changes can be told from what one more round changes (docs/agent_progress.md,
# session 28).
extends: train_envelope_ol.yaml
train:
  seed: 1                   # new demonstrations and collection (round 1 used seed 0)
  run_dir: runs/envelope_ol2
  output: models/envelope_ol2.pt
  init_from: models/envelope_ol.pt  # its weights, normaliser and return scale
