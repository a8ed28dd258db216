# The agent issue's third ablation point (docs/agent_progress.md): config/train_envelope.yaml with the
# behaviour-cloning weight annealed to 0.1 instead of 0 (annealed to 0, the imagination-trained actor
# collapsed within 250 updates; kept at 1, it held). Everything else, seed included, is the same recipe.
extends: train_envelope.yaml
train:
  run_dir: runs/envelope_bc01
  output: models/envelope_bc01.pt
  bc_weight_final: 0.1
