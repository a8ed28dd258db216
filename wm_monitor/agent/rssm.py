"""Recurrent state-space model (DreamerV3) and the world model around it.

State s_t = (h_t, z_t): h deterministic GRU state (B, deter), z flattened one-hot stochastic state
(B, stoch * classes). One filter step, with the same indices as the training data:

    h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}])      (sequence model; h_0, z_0 = zeros at is_first)
    z_t ~ q(z | h_t, e_t), e_t = enc(symlog((x_t - mean) / std))  (posterior, "observe")
    z_t ~ p(z | h_t)                            (prior, "imagine")
    x_t ~ dec(h_t, z_t), r_t ~ rew(h_t, z_t), c_t ~ cont(h_t, z_t)

r_t is the reward received on arriving at x_t (caused by a_{t-1}).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from wm_monitor.agent.conv import ConvDecoder, ConvEncoder
from wm_monitor.agent.dreamer_math import make_bins, symexp, symlog
from wm_monitor.agent.networks import MLP, TwoHotHead
from wm_monitor.agent.presets import OBS_IMAGE, ModelConfig


@dataclass
class WorldModelLosses:
    """Per-term mean losses of one world-model update (tensors with grad in ``total``)."""

    total: torch.Tensor
    decoder: float
    decoder_diff: float  # the reconstruction error's step-to-step change (ModelConfig)
    reward: float
    cont: float
    kl_dyn: float
    kl_rep: float


def _unimix_logits(logits: torch.Tensor, unimix: float) -> torch.Tensor:
    """(..., S, C) logits -> log of (1 - unimix) * softmax + unimix / C."""
    probs = torch.softmax(logits, dim=-1)
    probs = (1.0 - unimix) * probs + unimix / logits.shape[-1]
    return torch.log(probs)


def sample_onehot(logits: torch.Tensor, mode: bool = False) -> torch.Tensor:
    """(..., S, C) log-probs -> one-hot (..., S, C) with straight-through gradients.

    ``mode=True`` takes the argmax (deterministic inference) instead of sampling.
    """
    probs = torch.softmax(logits, dim=-1)
    if mode:
        index = probs.argmax(-1)
    else:
        index = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1).reshape(probs.shape[:-1])
    onehot = F.one_hot(index, probs.shape[-1]).to(probs.dtype)
    return onehot + probs - probs.detach()


def categorical_kl(lhs: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """KL(lhs || rhs) of (..., S, C) log-probs, summed over latents and classes -> (...,)."""
    return (torch.exp(lhs) * (lhs - rhs)).sum((-1, -2))


class RSSM(nn.Module):
    """GRU sequence model with categorical latents, 1% unimix and straight-through sampling."""

    def __init__(self, cfg: ModelConfig, embed_dim: int, act_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.act_dim = act_dim
        self.img_in = MLP(cfg.stoch_flat + act_dim, cfg.hidden, 1)
        self.gru = nn.GRUCell(cfg.hidden, cfg.deter)
        self.prior_net = MLP(cfg.deter, cfg.hidden, 1, cfg.stoch_flat)
        self.post_net = MLP(cfg.deter + embed_dim, cfg.hidden, 1, cfg.stoch_flat)

    def initial(self, batch: int, device: torch.device | None = None) -> tuple:
        """Zero state (h (B, deter), z (B, stoch_flat))."""
        h = torch.zeros(batch, self.cfg.deter, device=device)
        z = torch.zeros(batch, self.cfg.stoch_flat, device=device)
        return h, z

    def _logits(self, net: nn.Module, x: torch.Tensor) -> torch.Tensor:
        """(..., in) -> unimixed log-probs (..., S, C)."""
        raw = net(x).reshape(x.shape[:-1] + (self.cfg.stoch, self.cfg.classes))
        return _unimix_logits(raw, self.cfg.unimix)

    def sequence(self, h: torch.Tensor, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}]): (B, deter), (B, Z), (B, A) -> (B, deter)."""
        return self.gru(self.img_in(torch.cat([z, action], -1)), h)

    def prior(self, h: torch.Tensor, mode: bool = False) -> tuple:
        """Prior p(z | h): (..., deter) -> (z (..., Z), log-probs (..., S, C))."""
        logits = self._logits(self.prior_net, h)
        return sample_onehot(logits, mode).flatten(-2), logits

    def posterior(self, h: torch.Tensor, embed: torch.Tensor, mode: bool = False) -> tuple:
        """Posterior q(z | h, e): -> (z (..., Z), log-probs (..., S, C))."""
        logits = self._logits(self.post_net, torch.cat([h, embed], -1))
        return sample_onehot(logits, mode).flatten(-2), logits

    def observe(self, embed: torch.Tensor, prev_action: torch.Tensor, is_first: torch.Tensor,
                state: tuple | None = None) -> dict:
        """Filter a sequence. embed (B, T, E), prev_action (B, T, A), is_first (B, T) bool.

        Returns h (B, T, deter), z (B, T, Z), post / prior log-probs (B, T, S, C), and the last
        (h, z) to continue from.
        """
        batch, steps = embed.shape[:2]
        h, z = state if state is not None else self.initial(batch, embed.device)
        keep = (~is_first).to(embed.dtype).unsqueeze(-1)  # (B, T, 1): 0 resets the state
        hs, zs, posts = [], [], []
        for t in range(steps):
            mask = keep[:, t]
            h = self.sequence(h * mask, z * mask, prev_action[:, t] * mask)
            z, post = self.posterior(h, embed[:, t])
            hs.append(h)
            zs.append(z)
            posts.append(post)
        h_seq = torch.stack(hs, 1)
        # the prior only depends on h, so it is computed for all steps in one batched call
        prior = self._logits(self.prior_net, h_seq)
        return {"h": h_seq, "z": torch.stack(zs, 1), "post": torch.stack(posts, 1),
                "prior": prior, "last": (h, z)}


class WorldModel(nn.Module):
    """Encoder, RSSM, decoder (standardised symlog observation), reward (two-hot), continue.

    The encoder and decoder are MLPs, or CNNs for ``cfg.obs_kind`` "image" (``agent.conv``;
    ``obs_dim`` must then be the flattened image's size)."""

    def __init__(self, cfg: ModelConfig, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        shape = cfg.image_shape
        if cfg.obs_kind == OBS_IMAGE:
            if obs_dim != shape[0] * shape[1] * shape[2]:
                raise ValueError(f"model.obs_kind 'image' of {shape[0]}x{shape[1]}x{shape[2]} (model.image_size, "
                                 f"image_channels) needs obs_dim {shape[0] * shape[1] * shape[2]}, got {obs_dim}")
        # made in this order (encoder, RSSM, decoder) so that a seed initialises vector models as before
        image = cfg.obs_kind == OBS_IMAGE
        self.encoder = ConvEncoder(shape, cfg.cnn_depth, cfg.cnn_layers) if image else \
            MLP(obs_dim, cfg.hidden, cfg.mlp_layers)
        self.rssm = RSSM(cfg, self.encoder.out_dim, act_dim)
        self.decoder = ConvDecoder(cfg.feat_dim, shape, cfg.cnn_depth, cfg.cnn_layers) if image else \
            MLP(cfg.feat_dim, cfg.hidden, cfg.mlp_layers, obs_dim)
        bins = make_bins(cfg.reward_bins, cfg.bin_low, cfg.bin_high)
        self.reward = TwoHotHead(cfg.feat_dim, cfg.hidden, cfg.mlp_layers, bins)
        self.cont = MLP(cfg.feat_dim, cfg.hidden, cfg.mlp_layers, 1)
        # Per-variable standardisation before symlog, fitted on the demonstrations and saved with
        # the weights. Why: with symlog alone the loss weights each variable by its spread, and
        # altitude and vertical speed (nearly constant in nominal flight, yet what the actor must
        # hold) were reconstructed as constants; the filter then could not see a climb.
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))

    def set_normaliser(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Fix the observation standardisation (in place: shared views stay valid)."""
        if mean.shape != (self.obs_dim,) or std.shape != (self.obs_dim,):
            raise ValueError(f"normaliser needs mean and std of shape ({self.obs_dim},), got "
                             f"{tuple(mean.shape)} and {tuple(std.shape)}")
        if not bool(torch.all(std > 0)) or not bool(torch.isfinite(mean).all()):
            raise ValueError("normaliser std must be > 0 and mean finite")
        with torch.no_grad():
            self.obs_mean.copy_(mean)
            self.obs_std.copy_(std)

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw observations (..., O) -> symlog((x - mean) / std): encoder input, decoder target."""
        return symlog((obs - self.obs_mean) / self.obs_std)

    def denormalise(self, out: torch.Tensor) -> torch.Tensor:
        """Decoder output (..., O) -> raw units."""
        return symexp(out) * self.obs_std + self.obs_mean

    @staticmethod
    def features(h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Model state fed to heads, actor and critic: (..., deter + Z)."""
        return torch.cat([h, z], -1)

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw observations (..., obs_dim) -> embedding (..., hidden) (standardised + symlog)."""
        return self.encoder(self.normalise(obs))

    def loss(self, batch: dict) -> tuple:
        """World-model loss on a replay batch; returns (WorldModelLosses, observe() output).

        batch: obs (B, T, O), prev_action (B, T, A), reward (B, T), is_first (B, T),
        is_terminal (B, T).
        """
        cfg = self.cfg
        out = self.rssm.observe(self.embed(batch["obs"]), batch["prev_action"], batch["is_first"])
        feat = self.features(out["h"], out["z"])
        recon = self.decoder(feat)
        recon_err = recon - self.normalise(batch["obs"])
        dec_loss = recon_err.pow(2).sum(-1)
        # the error's change from step t-1 to t, where both steps are in one episode (ModelConfig)
        same_episode = (~batch["is_first"][:, 1:]).float()
        diff_loss = (recon_err[:, 1:] - recon_err[:, :-1]).pow(2).sum(-1) * same_episode
        # the reward at an episode's first step is not caused by any action of this episode
        rew_mask = (~batch["is_first"]).float()
        rew_loss = self.reward.loss(feat, batch["reward"]) * rew_mask
        cont_target = 1.0 - batch["is_terminal"].float()
        cont_loss = F.binary_cross_entropy_with_logits(
            self.cont(feat).squeeze(-1), cont_target, reduction="none")
        # KL balancing with free bits: the prior is pulled to the posterior strongly (dyn), the
        # posterior to the prior weakly (rep); below free_bits nats neither term is minimised.
        kl_dyn = categorical_kl(out["post"].detach(), out["prior"])
        kl_rep = categorical_kl(out["post"], out["prior"].detach())
        dyn = torch.clamp(kl_dyn, min=cfg.free_bits)
        rep = torch.clamp(kl_rep, min=cfg.free_bits)
        total = (cfg.decoder_scale * dec_loss + rew_loss + cont_loss + cfg.kl_dyn_scale * dyn
                 + cfg.kl_rep_scale * rep).mean()
        if cfg.decoder_diff_scale > 0:
            total = total + cfg.decoder_diff_scale * diff_loss.mean()
        losses = WorldModelLosses(
            total=total, decoder=dec_loss.mean().item(),
            decoder_diff=diff_loss.mean().item(), reward=rew_loss.mean().item(),
            cont=cont_loss.mean().item(), kl_dyn=kl_dyn.mean().item(), kl_rep=kl_rep.mean().item())
        return losses, out
