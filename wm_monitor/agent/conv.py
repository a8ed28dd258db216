"""The image path of the world model (``ModelConfig.obs_kind == "image"``): DreamerV3's CNN encoder
and transposed-CNN decoder, on flattened images so that the rest of the model (losses, replay,
normalisation) is the vector model's.

Encoder, for image_size 64, cnn_layers 4, depth d (shapes per image, NCHW inside)::

    (64*64*3,) -> (3, 64, 64) -> conv 4x4/2 -> (d, 32, 32) -> (2d, 16, 16) -> (4d, 8, 8) -> (8d, 4, 4)
               -> flatten (8d * 16,)                     each conv: -> LayerNorm over channels -> SiLU

Decoder, the mirror image: Linear (feat -> 8d * 16) -> (8d, 4, 4) -> 3 x [transposed conv 4x4/2,
LayerNorm, SiLU] -> transposed conv 4x4/2 to 3 channels -> (64, 64, 3) -> flattened (64*64*3,).
Images are observations in [0, 1]; the world model standardises them with mean ``IMAGE_CENTRE``
and std 1 before symlog (DreamerV3: x - 0.5), see :func:`image_normaliser`.
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import nn

KERNEL, STRIDE, PADDING = 4, 2, 1  # each layer halves (encoder) or doubles (decoder) the size
IMAGE_CENTRE = 0.5  # pixels in [0, 1] are centred on this before symlog


class ChannelNorm(nn.LayerNorm):
    """LayerNorm over the channels of an (N, C, H, W) tensor."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, C, H, W)."""
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


def _check_flat(x: torch.Tensor, shape: Tuple[int, int, int]) -> None:
    size = shape[0] * shape[1] * shape[2]
    if x.shape[-1] != size:
        raise ValueError(f"image input: expected last dimension {size} (= {shape[0]}x{shape[1]}x{shape[2]}, "
                         f"flattened), got {tuple(x.shape)}")


class ConvEncoder(nn.Module):
    """(..., H*W*C) flattened images -> (..., out_dim) embeddings."""

    def __init__(self, shape: Tuple[int, int, int], depth: int, layers: int) -> None:
        super().__init__()
        self.shape = tuple(shape)
        blocks: list = []
        channels = shape[2]
        for i in range(layers):
            width = depth * 2 ** i
            blocks += [nn.Conv2d(channels, width, KERNEL, STRIDE, PADDING), ChannelNorm(width), nn.SiLU()]
            channels = width
        self.body = nn.Sequential(*blocks)
        side = shape[0] // 2 ** layers
        self.out_dim = channels * side * side

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., H*W*C) -> (..., out_dim)."""
        _check_flat(x, self.shape)
        lead = x.shape[:-1]
        img = x.reshape((-1,) + self.shape).permute(0, 3, 1, 2)  # (N, C, H, W)
        return self.body(img).reshape(lead + (self.out_dim,))


class ConvDecoder(nn.Module):
    """(..., feat_dim) model features -> (..., H*W*C) flattened images (normalised units)."""

    def __init__(self, feat_dim: int, shape: Tuple[int, int, int], depth: int, layers: int) -> None:
        super().__init__()
        self.shape = tuple(shape)
        self.side = shape[0] // 2 ** layers
        self.channels = depth * 2 ** (layers - 1)
        self.inp = nn.Linear(feat_dim, self.channels * self.side * self.side)
        blocks: list = []
        channels = self.channels
        for i in reversed(range(layers - 1)):
            width = depth * 2 ** i
            blocks += [nn.ConvTranspose2d(channels, width, KERNEL, STRIDE, PADDING), ChannelNorm(width), nn.SiLU()]
            channels = width
        blocks.append(nn.ConvTranspose2d(channels, shape[2], KERNEL, STRIDE, PADDING))
        self.body = nn.Sequential(*blocks)
        self.out_dim = shape[0] * shape[1] * shape[2]

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(..., feat_dim) -> (..., H*W*C)."""
        lead = feat.shape[:-1]
        x = self.inp(feat).reshape(-1, self.channels, self.side, self.side)
        img = self.body(x).permute(0, 2, 3, 1)  # (N, H, W, C)
        return img.reshape(lead + (self.out_dim,))


def image_normaliser(obs_dim: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """(mean, std) of the world model's standardisation of images: ``IMAGE_CENTRE`` and 1 per pixel."""
    return torch.full((obs_dim,), IMAGE_CENTRE), torch.ones(obs_dim)
