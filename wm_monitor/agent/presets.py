"""Model hyper-parameters in one place, with named size presets.

``default`` is sized like DreamerV3's smallest presets so that training fits a 2-core CPU;
``gpu`` is a larger preset; ``tiny`` exists for CI smoke tests.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Tuple

from wm_monitor.common.strict_config import require_positive_ints, strict_dataclass

# What the encoder reads and the decoder predicts: a vector (MLPs) or an image (CNNs, agent.conv).
OBS_VECTOR, OBS_IMAGE = "vector", "image"
OBS_KINDS = (OBS_VECTOR, OBS_IMAGE)


@dataclass(frozen=True)
class ModelConfig:
    """World model, actor and critic hyper-parameters (DreamerV3 defaults unless noted)."""

    deter: int = 256  # GRU state size
    hidden: int = 256  # MLP width
    stoch: int = 16  # number of categorical latents
    classes: int = 16  # classes per categorical latent
    mlp_layers: int = 2
    unimix: float = 0.01  # mix of the uniform distribution into every categorical
    free_bits: float = 1.0  # nats below which the KL terms are not minimised
    kl_dyn_scale: float = 0.5
    kl_rep_scale: float = 0.1
    # weight of the observation reconstruction loss. DreamerV3 uses 1 (a unit-variance Gaussian
    # on symlog targets); a larger weight makes the latent resolve smaller errors, which a
    # precise flight controller acting on the latent needs.
    decoder_scale: float = 1.0
    # weight of the reconstruction error's step-to-step change: sum_o (e_t - e_{t-1})^2 with
    # e = decoded - target (normalised units), within an episode. It makes the decoder's error
    # persistent rather than jumpy, so that anchoring (below) removes it. 0 = off (DreamerV3).
    decoder_diff_scale: float = 0.0
    # open-loop prediction loss (training only): from ``open_loop_starts`` posterior states of each
    # replay batch the prior is rolled ``open_loop_horizon`` steps with the actions actually taken
    # (argmax latents, as the predictions are made), and the decoded observations are scored
    # against the ones that followed: squared error in the decoder's (normalised) units, the
    # anchored groups relative to the base step's reconstruction error, as they are published.
    # DreamerV3 trains only the one-step prior (KL); what the monitor compares is the n-step
    # prediction (docs/agent_progress.md, session 27). 0 = off (every earlier checkpoint).
    open_loop_horizon: int = 0
    open_loop_scale: float = 0.0
    open_loop_starts: int = 128
    # action consistency (training only; needs the open-loop rollout above): on each of its imagined
    # states the actor's mean action is scored against the one it takes on the filtered state of that
    # time with the observation measured then (squared distance, summed over the action's
    # components), the actor's weights held fixed: the world model learns to imagine states on which
    # the policy acts as it flies, since the monitor imagines the actions (agent/open_loop.py). 0 = off.
    action_consistency_scale: float = 0.0
    # observation groups whose imagined values are anchored to the last measurement: the base
    # step's reconstruction error x_t - D(s_t) is added to every predicted x_{t+k} of these
    # groups. The decoder's error on integrated states (position, velocity) is mostly a slowly
    # changing offset, which this removes (docs/agent_progress.md, "Anchored predictions").
    anchor_groups: Tuple[str, ...] = ()
    # inference: groups predicted as the time integral of another group's prediction from the last
    # measurement, pairs (integral, rate): x̂_{t+k} = x_t + integration_dt * sum_{j=1..k}
    # (ŷ_{t+j-1} + ŷ_{t+j}) / 2 with ŷ_t = y_t measured (the trapezoid rule of the monitor's kinematic
    # consistency term). Why: the decoder reconstructs a position from the quantised latent to ~1 cm,
    # while the predicted velocity is good to < 1 cm/s, so its integral predicts the position far
    # better (docs/agent_progress.md, session 16). The actor still reads the decode in imagination,
    # as trained, so the imagined actions do not change. () = every group decoded (as before).
    integrated_groups: Tuple[Tuple[str, str], ...] = ()
    integration_dt: float = 0.0  # s per model step (the control period); > 0 with integrated_groups
    reward_bins: int = 255
    bin_low: float = -20.0  # bin range in symlog space
    bin_high: float = 20.0
    # The actor also sees the current observation (standardised + symlog), next to the model
    # state; in imagination it sees the decoded observation of the imagined state. Off = the
    # DreamerV3 actor on (h, z) alone.
    actor_obs_input: bool = False
    # With actor_obs_input and anchor_groups: in imagination the actor reads the anchored
    # prediction (what the monitor compares with the measurements) instead of the bare decode,
    # so imagined actions follow from the state the prediction says the vehicle is in. Off = the
    # bare decode (how the earlier checkpoints were trained and predict).
    actor_anchored_input: bool = False
    actor_min_std: float = 0.1
    actor_max_std: float = 1.0
    imag_horizon: int = 15
    gamma: float = 0.985  # discount; 1 - 1/horizon of the task's interesting time scale
    lam: float = 0.95
    entropy_scale: float = 3e-4
    slow_critic_fraction: float = 0.02  # EMA step of the slow critic per update
    slow_critic_scale: float = 1.0  # weight of the slow-critic regulariser
    return_decay: float = 0.99
    return_low_percentile: float = 5.0
    return_high_percentile: float = 95.0
    return_limit: float = 1.0
    # "vector": MLP encoder / decoder (every checkpoint before the image option). "image": the
    # observation is an image_size x image_size x image_channels image, flattened (row, column,
    # channel), read by a CNN (cnn_layers stride-2 convolutions, cnn_depth channels doubling per
    # layer) and predicted by a transposed CNN (DreamerV3's, smaller).
    obs_kind: str = OBS_VECTOR
    image_size: int = 64
    image_channels: int = 3
    cnn_depth: int = 16
    cnn_layers: int = 4

    def __post_init__(self) -> None:
        if self.obs_kind not in OBS_KINDS:
            raise ValueError(f"model.obs_kind must be one of {list(OBS_KINDS)}, got {self.obs_kind!r}")
        require_positive_ints(self, ("image_size", "image_channels", "cnn_depth", "cnn_layers"), "model")
        if self.obs_kind == OBS_IMAGE:
            if self.image_size % (2 ** self.cnn_layers):
                raise ValueError(f"model.image_size {self.image_size} must be divisible by 2 ** cnn_layers "
                                 f"= {2 ** self.cnn_layers} (each layer halves it)")
            if self.actor_obs_input or self.anchor_groups:
                raise ValueError("model.obs_kind 'image' reads observations through the CNN only: "
                                 "actor_obs_input and anchor_groups need vector observations")
        groups = self.anchor_groups
        if isinstance(groups, str) or not isinstance(groups, (list, tuple)) \
                or not all(isinstance(g, str) and g for g in groups):
            raise ValueError(f"model.anchor_groups must be a list of group names, got {groups!r}")
        if len(set(groups)) != len(groups):
            raise ValueError(f"model.anchor_groups lists a group twice: {list(groups)}")
        object.__setattr__(self, "anchor_groups", tuple(groups))  # YAML and checkpoints give lists
        _check_integrated(self)
        if self.decoder_diff_scale < 0:
            raise ValueError(f"model.decoder_diff_scale must be >= 0, got {self.decoder_diff_scale}")
        if self.open_loop_horizon < 0 or self.open_loop_scale < 0 or self.open_loop_starts < 1:
            raise ValueError("model.open_loop_horizon and open_loop_scale must be >= 0 and open_loop_starts "
                             f">= 1, got {self.open_loop_horizon}, {self.open_loop_scale}, {self.open_loop_starts}")
        if self.open_loop_scale > 0 and self.open_loop_horizon < 1:
            raise ValueError(f"model.open_loop_scale {self.open_loop_scale} needs model.open_loop_horizon >= 1")
        if self.action_consistency_scale < 0:
            raise ValueError(f"model.action_consistency_scale must be >= 0, got {self.action_consistency_scale}")
        if self.action_consistency_scale > 0 and self.open_loop_horizon < 1:
            raise ValueError(f"model.action_consistency_scale {self.action_consistency_scale} needs "
                             "model.open_loop_horizon >= 1 (it scores the open-loop rollout's states)")
        if self.actor_anchored_input and not (self.actor_obs_input and self.anchor_groups):
            raise ValueError("model.actor_anchored_input needs model.actor_obs_input and model.anchor_groups "
                             f"(got actor_obs_input={self.actor_obs_input}, anchor_groups={list(self.anchor_groups)})")

    @property
    def stoch_flat(self) -> int:
        """Size of the flattened one-hot stochastic state."""
        return self.stoch * self.classes

    @property
    def image_shape(self) -> Tuple[int, int, int]:
        """(height, width, channels) of an image observation."""
        return (self.image_size, self.image_size, self.image_channels)

    @property
    def feat_dim(self) -> int:
        """Size of the model state fed to heads, actor and critic: [h, z]."""
        return self.deter + self.stoch_flat

    def to_dict(self) -> dict:
        """Primitive-typed dict (checkpoint-safe)."""
        data = dataclasses.asdict(self)
        data["anchor_groups"] = list(self.anchor_groups)
        data["integrated_groups"] = [list(p) for p in self.integrated_groups]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ModelConfig":
        """Strict constructor: unknown keys raise ValueError naming them."""
        return strict_dataclass(cls, data, "model")


LOSS_ONLY_FIELDS = ("free_bits", "kl_dyn_scale", "kl_rep_scale", "decoder_scale", "decoder_diff_scale",
                    "open_loop_horizon", "open_loop_scale", "open_loop_starts",
                    "action_consistency_scale", "imag_horizon", "gamma", "lam",
                    "entropy_scale", "slow_critic_fraction", "slow_critic_scale", "return_decay",
                    "return_low_percentile", "return_high_percentile", "return_limit")
"""ModelConfig fields that shape only the training losses, not the networks or the predictions: a
run that starts from trained weights (``train.init_from``) may change these and no others."""


def _check_integrated(cfg: ModelConfig) -> None:
    """Validate (and normalise to tuples) ``integrated_groups`` and ``integration_dt``."""
    pairs = cfg.integrated_groups
    if isinstance(pairs, str) or not isinstance(pairs, (list, tuple)) or not all(
            isinstance(p, (list, tuple)) and len(p) == 2 and all(isinstance(g, str) and g for g in p)
            for p in pairs):
        raise ValueError("model.integrated_groups must be a list of [integral, rate] group-name pairs, "
                         f"got {pairs!r}")
    pairs = tuple((str(a), str(b)) for a, b in pairs)
    integrals, rates = [a for a, _ in pairs], [b for _, b in pairs]
    if len(set(integrals)) != len(integrals):
        raise ValueError(f"model.integrated_groups integrates a group twice: {integrals}")
    both = sorted(set(integrals) & set(rates))
    if both:
        raise ValueError(f"model.integrated_groups: {both} would be both an integral and a rate (no chains)")
    dt = cfg.integration_dt
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt < 0:
        raise ValueError(f"model.integration_dt must be a finite number >= 0, got {dt!r}")
    if pairs and dt <= 0:
        raise ValueError("model.integrated_groups needs model.integration_dt > 0 (the control period, s)")
    if pairs and cfg.obs_kind != OBS_VECTOR:
        raise ValueError("model.integrated_groups needs vector observations (model.obs_kind 'vector')")
    object.__setattr__(cfg, "integrated_groups", pairs)  # YAML and checkpoints give lists
    object.__setattr__(cfg, "integration_dt", float(dt))


PRESETS: dict = {
    "tiny": dict(deter=32, hidden=32, stoch=4, classes=4, mlp_layers=1, reward_bins=41),
    "default": dict(),
    "gpu": dict(deter=512, hidden=512, stoch=32, classes=16, mlp_layers=3),
    # images on a CPU: DreamerV3's CNN at depth 16 (its smallest is 32)
    "image": dict(obs_kind=OBS_IMAGE, cnn_depth=16),
    "image_tiny": dict(deter=32, hidden=32, stoch=4, classes=4, mlp_layers=1, reward_bins=41,
                       obs_kind=OBS_IMAGE, cnn_depth=4),
}


def preset(name: str, **overrides: Any) -> ModelConfig:
    """The named preset with ``overrides`` applied (unknown preset or key raises ValueError)."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; choose one of {sorted(PRESETS)}")
    merged = dict(PRESETS[name])
    merged.update(overrides)
    return ModelConfig.from_dict(merged)


__all__ = ["LOSS_ONLY_FIELDS", "ModelConfig", "OBS_IMAGE", "OBS_KINDS", "OBS_VECTOR", "PRESETS", "preset"]
