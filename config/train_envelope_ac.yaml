# The action-consistency term (ModelConfig.action_consistency_scale; wm_monitor/agent/open_loop.py)
# on top of the open-loop recipe: config/train_envelope_ol2.yaml (envelope_ol.pt plus 1 000 more
# updates, seed 1) with the one new term. Why: given the actions flown, envelope_ol.pt's n-step error
# (0.034) is near the noise floor (0.030), while with the actions the actor imagines it is 0.071
# (docs/agent_progress.md, session 27): the actor chooses other actions on imagined states than on
# filtered ones. The term trains the world model (the actor held fixed) to imagine states on which
# the actor acts as it flies.
extends: train_envelope_ol2.yaml
train:
  model:
    # its weight: the term's contribution equal to the prediction term's on the starting weights
    # (measured on envelope_ol.pt before the run, one replay of 2 demonstrations, 6 batches: the
    # prediction loss 0.369 x 10 = 3.7 against an action gap of 0.0107, so 10 x 0.369 / 0.0107 =
    # 345, rounded down to 300); fixed before the run, not tuned
    action_consistency_scale: 300.0
  run_dir: runs/envelope_ac
  output: models/envelope_ac.pt
