# The agent issue's ablation (docs/agent_progress.md): config/train_envelope.yaml with the
# behaviour-cloning term kept at weight 1 for the whole run instead of annealed to 0, so that the
# two checkpoints compare completion with and without the BC term at the end. Everything else,
# seed included, is the same recipe.
extends: train_envelope.yaml
train:
  run_dir: runs/envelope_bc
  output: models/envelope_bc.pt
  bc_weight_final: 1.0        # the ablation: BC kept at 1 for the whole run (no anneal)
