"""Deterministic single-core inference (filter step, actor, n-step imagination) in numpy.

The ROS nodes run filter + 16-step imagination + decode every control step (30 Hz) on one core,
with a batch of one. At that size the cost is per-operation overhead (framework dispatch around
1xN matrix-vector products) and weight traffic, not FLOPs, so this module does the same arithmetic
as the torch modules in plain numpy, with fewer operations (timings, against the TorchScript version
it replaced, and the commands that measure them: docs/ARCHITECTURE.md, "Policy and world-model
nodes", Cost):

* LayerNorm's mean subtraction is folded into the preceding weights (centre each weight column
  over the outputs: ``W x + b - mean(W x + b) = (W - mean_rows W) x + (b - mean b)``);
* a batch of one runs on 1-D vectors (BLAS gemv, scalar normalisation) instead of 1xN matrices;
* no distributions, no unimix (the argmax of the raw prior logits equals the argmax of the
  unimixed probabilities, the mix being monotone), no straight-through terms.

The same code runs batched (leading dimensions) for the offline evaluation. Numbers match the
training code path (``actor_critic.imagine(mode=True)``) to float32 rounding (tested). The weights
are copied (the folding changes them), so :class:`InferenceKernel` is a snapshot; ``Agent``
rebuilds it when any parameter or buffer has been modified in place (torch's version counters).
"""
from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import nn


def _array(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def weight_tensors(modules: Sequence[nn.Module]) -> List[torch.Tensor]:
    """Every parameter and buffer of ``modules`` (listed once: walking modules is slow)."""
    return [t for m in modules for t in list(m.parameters()) + list(m.buffers())]


def weights_version(tensors: Sequence[torch.Tensor]) -> int:
    """Sum of torch's version counters: any in-place change (optimiser step, ``load_state_dict``,
    ``set_normaliser``) increases it (counters never decrease)."""
    return sum(t._version for t in tensors)


def _silu(x: np.ndarray) -> np.ndarray:
    """x * sigmoid(x), in place."""
    t = np.negative(x)
    np.exp(t, out=t)
    t += 1.0
    x /= t
    return x


def _sigmoid(x: np.ndarray) -> np.ndarray:
    np.negative(x, out=x)
    np.exp(x, out=x)
    x += 1.0
    np.reciprocal(x, out=x)
    return x


def _symlog(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


def _symexp(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.expm1(np.abs(x))


class _NormLayer:
    """Linear -> LayerNorm -> SiLU with the LayerNorm's centring folded into the weights.

    ``onehot=(offset, stoch, classes)``: input columns [offset, offset + stoch * classes) hold a
    flattened one-hot z. They are split off, so that z can be passed as class indices and its
    contribution gathered (stoch rows) instead of multiplied (stoch * classes rows): fewer
    weights to stream from memory, which is what bounds this code.
    """

    def __init__(self, linear: nn.Linear, norm: nn.LayerNorm,
                 onehot: Optional[Tuple[int, int, int]] = None) -> None:
        weight = linear.weight.detach().double()  # (out, in)
        bias = linear.bias.detach().double()
        centred = (weight - weight.mean(0, keepdim=True)).T  # (in, out)
        self.z_rows = None
        if onehot is not None:
            offset, stoch, classes = onehot
            end = offset + stoch * classes
            self.z_rows = _array(centred[offset:end])
            centred = torch.cat([centred[:offset], centred[end:]])
        self.weight = _array(centred)
        self.bias = _array(bias - bias.mean())
        self.gain = _array(norm.weight)
        self.shift = _array(norm.bias)
        self.eps = float(norm.eps)
        self.inv_n = 1.0 / weight.shape[0]

    def __call__(self, x: np.ndarray, z: Optional[np.ndarray] = None,
                 z_index: Optional[np.ndarray] = None) -> np.ndarray:
        """x: the dense inputs (the one-hot block removed, if any); z: that block as a vector,
        or z_index (..., stoch): its flat indices (class + latent * classes)."""
        y = x @ self.weight
        y += self.bias  # y now has zero mean over its last axis
        if z is not None:
            y += z @ self.z_rows
        elif z_index is not None:
            y += self.z_rows[z_index].sum(-2)
        if y.ndim == 1:  # scalar normalisation: one BLAS dot, Python float math
            y *= 1.0 / math.sqrt(float(y @ y) * self.inv_n + self.eps)
        else:
            var = np.einsum("...i,...i->...", y, y)[..., None]
            y /= np.sqrt(var * self.inv_n + self.eps)
        y *= self.gain
        y += self.shift
        return _silu(y)


class _MLP:
    """numpy copy of :class:`wm_monitor.agent.networks.MLP` (``onehot``: see :class:`_NormLayer`,
    for the first layer)."""

    def __init__(self, mlp: nn.Module, onehot: Optional[Tuple[int, int, int]] = None) -> None:
        mods = list(mlp.body)
        self.layers: List[_NormLayer] = [
            _NormLayer(mods[i], mods[i + 1], onehot if i == 0 else None) for i in range(0, len(mods), 3)]
        self.out_weight = None if mlp.out is None else _array(mlp.out.weight.T)
        self.out_bias = None if mlp.out is None else _array(mlp.out.bias)

    def __call__(self, x: np.ndarray, z: Optional[np.ndarray] = None,
                 z_index: Optional[np.ndarray] = None) -> np.ndarray:
        x = self.layers[0](x, z, z_index)
        for layer in self.layers[1:]:
            x = layer(x)
        if self.out_weight is None:
            return x
        y = x @ self.out_weight
        y += self.out_bias
        return y


class _GRUCell:
    """numpy copy of ``torch.nn.GRUCell`` (gate order r, z, n)."""

    def __init__(self, cell: nn.GRUCell) -> None:
        self.w_ih = _array(cell.weight_ih.T)
        self.w_hh = _array(cell.weight_hh.T)
        self.b_ih = _array(cell.bias_ih)
        self.b_hh = _array(cell.bias_hh)
        self.size = int(cell.hidden_size)

    def __call__(self, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        n = self.size
        gi = x @ self.w_ih
        gi += self.b_ih
        gh = h @ self.w_hh
        gh += self.b_hh
        gates = _sigmoid(gi[..., : 2 * n] + gh[..., : 2 * n])
        reset, update = gates[..., :n], gates[..., n:]
        cand = gh[..., 2 * n:]
        cand *= reset
        cand += gi[..., 2 * n:]
        np.tanh(cand, out=cand)
        # (1 - u) * cand + u * h
        out = h - cand
        out *= update
        out += cand
        return out


class InferenceKernel:
    """Deterministic inference of a world model + actor, on numpy float32 arrays.

    Shapes: a leading batch dimension is optional everywhere (1-D vectors for a single state).
    Inside the rollout the categorical state z travels as flat class indices (..., stoch).
    """

    def __init__(self, wm: nn.Module, actor: nn.Module,
                 actor_anchor_cols: Optional[np.ndarray] = None) -> None:
        """``actor_anchor_cols``: the anchored observation columns when the actor reads the
        anchored prediction in imagination (``ModelConfig.actor_anchored_input``), else None."""
        cfg = wm.cfg
        self.stoch = int(cfg.stoch)
        self.classes = int(cfg.classes)
        self.act_dim = int(actor.act_dim)
        self.use_obs = bool(cfg.actor_obs_input)
        after_h = (int(cfg.deter), self.stoch, self.classes)  # z follows h in [h, z, ...]
        self.encoder = _MLP(wm.encoder)
        self.img_in = _MLP(wm.rssm.img_in, (0, self.stoch, self.classes))  # [z, action]
        self.gru = _GRUCell(wm.rssm.gru)
        self.prior = _MLP(wm.rssm.prior_net)
        self.post = _MLP(wm.rssm.post_net)
        self.actor = _MLP(actor.net, after_h)  # [h, z, obs_in]
        self.decoder = _MLP(wm.decoder, after_h)  # [h, z]
        self.reward = _MLP(wm.reward.net, after_h)
        self.bins = _array(wm.reward.bins)
        self.obs_mean = _array(wm.obs_mean)
        self.obs_std = _array(wm.obs_std)
        self._offsets = np.arange(self.stoch) * self.classes
        self.actor_anchor_cols = np.zeros(0, np.int64) if actor_anchor_cols is None or not self.use_obs \
            else np.asarray(actor_anchor_cols, np.int64)

    # ------------------------------------------------------------------ pieces
    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """Raw observation -> symlog((x - mean) / std)."""
        return _symlog((obs - self.obs_mean) / self.obs_std)

    def z_index(self, logits: np.ndarray) -> np.ndarray:
        """Flat logits (..., S * C) -> flat indices (..., S) of the argmax class per latent."""
        shape = logits.shape[:-1]
        return logits.reshape(shape + (self.stoch, self.classes)).argmax(-1) + self._offsets

    def onehot(self, index: np.ndarray) -> np.ndarray:
        """Flat indices (..., S) -> flat one-hot z (..., S * C)."""
        out = np.zeros(index.shape[:-1] + (self.stoch * self.classes,), np.float32)
        if index.ndim == 1:
            out[index] = 1.0  # one state (every filter step): what put_along_axis does, minus its overhead
        else:
            np.put_along_axis(out, index, 1.0, -1)
        return out

    def sequence(self, h: np.ndarray, action: np.ndarray, z: Optional[np.ndarray] = None,
                 z_index: Optional[np.ndarray] = None) -> np.ndarray:
        """h_t = GRU(h_{t-1}, img_in([z_{t-1}, a_{t-1}])); z as a vector or as indices."""
        return self.gru(self.img_in(action, z, z_index), h)

    def posterior(self, h: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Indices of the posterior argmax z_t, from h_t and the raw observation x_t."""
        embed = self.encoder(self.normalise(obs))
        return self.z_index(self.post(np.concatenate([h, embed], -1)))

    def decode(self, h: np.ndarray, z: Optional[np.ndarray] = None,
               z_index: Optional[np.ndarray] = None) -> np.ndarray:
        """Decoder output (symlog of the standardised observation) of (h, z)."""
        return self.decoder(h, z, z_index)

    def denormalise(self, decoded: np.ndarray) -> np.ndarray:
        """Decoder output -> raw observation (the inverse of :meth:`normalise`)."""
        return _symexp(decoded) * self.obs_std + self.obs_mean

    def act(self, h: np.ndarray, obs_in: Optional[np.ndarray], z: Optional[np.ndarray] = None,
            z_index: Optional[np.ndarray] = None) -> np.ndarray:
        """Actor mean in (-1, 1). ``obs_in``: the normalised observation (actor_obs_input), else
        None; with observation input and None, the decoded observation of (h, z) is used."""
        dense = h
        if self.use_obs:
            if obs_in is None:
                obs_in = self.decode(h, z, z_index)
            dense = np.concatenate([h, obs_in], -1)
        return np.tanh(self.actor(dense, z, z_index)[..., : self.act_dim])

    def _anchored_in(self, decoded: np.ndarray, offset: Optional[np.ndarray]) -> np.ndarray:
        """The actor's input for an imagined state: the decode, or (``offset`` given) the
        normalised anchored prediction (the decode shifted by ``offset`` on the anchored columns)."""
        if offset is None:
            return decoded
        raw = self.denormalise(decoded)
        raw[..., self.actor_anchor_cols] += offset
        return self.normalise(raw).astype(np.float32, copy=False)

    # ------------------------------------------------------------------ rollout
    def anchor_shift(self, h: np.ndarray, z: np.ndarray, start_obs: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The base step's reconstruction error on ``cols``, ``start_obs - D(h, z)`` (raw, float32)."""
        return (start_obs[..., cols] - self.denormalise(self.decode(h, z))[..., cols]).astype(np.float32)

    def rollout(self, h: np.ndarray, z: np.ndarray, first_action: Optional[np.ndarray], n: int,
                start_obs: Optional[np.ndarray] = None, actor_offset: Optional[np.ndarray] = None
                ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(h, z one-hot, a_t or None) -> obs (n, ..., O) raw, reward (n, ...), action (n, ..., A).
        ``actor_offset``: :meth:`anchor_shift` on ``actor_anchor_cols`` when the caller has it
        already (else it is computed here from ``start_obs``)."""
        hs, zs, decoded, actions = [], [], [], []
        zi: Optional[np.ndarray] = None  # after step 0, z is the prior argmax, passed as indices
        cols = self.actor_anchor_cols
        offset = None
        if cols.size:
            if actor_offset is None and start_obs is None:
                raise ValueError("an actor reading the anchored prediction (model.actor_anchored_input) "
                                 "needs start_obs, the observation the start state was filtered from")
            offset = self.anchor_shift(h, z, start_obs, cols) if actor_offset is None else actor_offset
        for step in range(n):
            if step == 0 and first_action is not None:
                action = first_action
            elif step == 0:
                obs_in = None if start_obs is None else self.normalise(start_obs)
                action = self.act(h, obs_in, z)
            elif self.use_obs:
                # the actor reads the decoded state: that is the prediction for this step, kept
                decoded.append(self.decode(h, z_index=zi))
                action = self.act(h, self._anchored_in(decoded[-1], offset), z_index=zi)
            else:
                action = self.act(h, None, z_index=zi)
            h = self.sequence(h, action, z, zi)
            z, zi = None, self.z_index(self.prior(h))
            hs.append(h)
            zs.append(zi)
            actions.append(action)
        h_all, z_all = np.stack(hs), np.stack(zs)
        if len(decoded) == n - 1:  # the last state is decoded here, the others were in the loop
            decoded.append(self.decode(hs[-1], z_index=zs[-1]))
            dec = np.stack(decoded)
        else:
            dec = self.decode(h_all, z_index=z_all)
        obs = self.denormalise(dec)
        logits = self.reward(h_all, z_index=z_all)
        logits -= logits.max(-1, keepdims=True)
        probs = np.exp(logits)
        sym = (probs @ self.bins) / probs.sum(-1)
        return obs, _symexp(sym), np.stack(actions)
