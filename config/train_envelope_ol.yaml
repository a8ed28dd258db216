# Fine-tuning envelope_ai.pt (the shipped model) with the open-loop prediction loss (ModelConfig
# open_loop_*; wm_monitor/agent/open_loop.py): config/train_envelope_ft.yaml's 1 000 updates (BC kept
# at 1, DAgger collection, the same seed) with the 16-step predictions made from the actions actually
# taken scored as the monitor scores them. Why: the imagined n-step predictions are what eq. 1
# measures, and DreamerV3's losses train the prior one step at a time; given the flown actions the
# shipped model's eq. 1 is 0.057 and its vertical response drifts (docs/agent_progress.md, session 26).
extends: train_envelope_ft.yaml
train:
  model:
    # Weight = decoder_scale: an n-step prediction error costs what a reconstruction error does (on
    # envelope_ai.pt's weights the term is 0.61 against a reconstruction error of 0.14, so it is then
    # the largest term of the loss)
    open_loop_horizon: 16
    open_loop_scale: 10.0
    open_loop_starts: 128
  run_dir: runs/envelope_ol
  output: models/envelope_ol.pt
