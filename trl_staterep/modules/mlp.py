"""MLP encoder trunk and decoder, for state vectors (or flattened images)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import nn

from trl_staterep.modules.common import flatten_batch, make_activation
from trl_staterep.modules.registry import register_encoder_family

if TYPE_CHECKING:
    from trl_staterep.modules.config import EncoderConfig


def _mlp(sizes: Sequence[int], activation: str, last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_activation:
            layers.append(make_activation(activation))
    return nn.Sequential(*layers)


class MLPEncoder(nn.Module):
    """``depth`` hidden layers of ``width`` units: ``[N, *input_shape]`` -> ``[N, width]``.

    Inputs with more than one per-sample dimension (images) are flattened first, which gives
    the raw-pixel MLP baseline.

    Args:
        input_shape: shape of one sample, e.g. ``[8]`` or ``[3, 32, 32]``.
        width: hidden units per layer.
        depth: number of hidden layers (>= 1).
        activation: activation name.

    Example:
        >>> trunk = MLPEncoder([8], width=64, depth=2)
        >>> trunk(torch.zeros(4, 8)).shape
        torch.Size([4, 64])
    """

    def __init__(
        self, input_shape: Sequence[int], width: int = 256, depth: int = 2, activation: str = "relu"
    ) -> None:
        super().__init__()
        in_features = int(math.prod(input_shape))
        self.net = nn.Sequential(
            nn.Flatten(), _mlp([in_features] + [width] * depth, activation, last_activation=True)
        )
        self.out_features = width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class MLPDecoder(nn.Module):
    """``[*batch, latent_dim]`` -> ``[*batch, *output_shape]`` raw outputs (logits or means).

    With ``output_shape=[3, 48, 48]``, ``width=512``, ``depth=1`` this is write-up 001's
    decoder (``Linear(d, 512) -> ReLU -> Linear(512, 6912)``; its final sigmoid is the
    Bernoulli likelihood's, applied by the loss).

    Args:
        latent_dim: size of the code.
        output_shape: shape of one output sample.
        width: hidden units per layer.
        depth: number of hidden layers (>= 1).
        activation: activation name.

    Example:
        >>> dec = MLPDecoder(4, [8], width=32)
        >>> dec(torch.zeros(2, 5, 4)).shape
        torch.Size([2, 5, 8])
    """

    def __init__(
        self,
        latent_dim: int,
        output_shape: Sequence[int],
        width: int = 256,
        depth: int = 2,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        self.output_shape = tuple(int(s) for s in output_shape)
        self.net = _mlp(
            [latent_dim] + [width] * depth + [int(math.prod(self.output_shape))],
            activation,
            last_activation=False,
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        z, batch = flatten_batch(z, 1)
        return self.net(z).reshape(*batch, *self.output_shape)


def _mlp_trunk(cfg: EncoderConfig) -> nn.Module:
    return MLPEncoder(cfg.input_shape(), cfg.width, cfg.depth, cfg.activation)


def _mlp_decoder(cfg: EncoderConfig) -> nn.Module:
    return MLPDecoder(
        cfg.latent_dim, cfg.input_shape(), cfg.decoder_width, cfg.decoder_depth, cfg.activation
    )


register_encoder_family(
    "mlp", _mlp_trunk, _mlp_decoder, width=256, depth=2, norm="none", inputs=("image", "vector")
)
