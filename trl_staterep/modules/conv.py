"""Strided convolutional encoder trunk and its mirrored transposed-convolution decoder."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn

from trl_staterep.modules.common import (
    auto_conv_depth,
    center_crop,
    flatten_batch,
    make_activation,
    make_norm2d,
    output_shape,
)
from trl_staterep.modules.registry import register_encoder_family

if TYPE_CHECKING:
    from trl_staterep.modules.config import EncoderConfig


def _widths(width: int, depth: int, max_width: int) -> list[int]:
    return [min(width * 2**i, max_width) for i in range(depth)]


class ConvEncoder(nn.Module):
    """Strided 4x4 convolutions (each halves the map) followed by a flatten.

    Maps ``[N, C, H, W]`` images to ``[N, out_features]`` features; a latent head goes on
    top (see :class:`~trl_staterep.modules.StateEncoder`). Works for any square size from 8
    pixels up (odd sizes are floored at each halving).

    Args:
        image_size: side of the square input.
        channels: input channels.
        width: channels of the first layer; each layer doubles them, up to ``max_width``.
        depth: number of stride-2 layers; ``None`` halves until the map is <= 4 pixels.
        max_width: cap on the channel count.
        activation: hidden activation name.
        norm: ``"batch"`` or ``"none"``.

    Attributes:
        inference_memory_format: the weight layout a frozen copy runs fastest in on CPU:
            channels-last (1.16-1.25x over contiguous weights at batch 1-1024 with one
            thread, ``benchmarks/bench_memory_format.py``); ``EncoderTransform`` applies it.

    Example:
        >>> trunk = ConvEncoder(image_size=48, channels=3, width=16)
        >>> trunk(torch.rand(2, 3, 48, 48)).shape == (2, trunk.out_features)
        True
    """

    inference_memory_format = torch.channels_last

    def __init__(
        self,
        image_size: int,
        channels: int = 3,
        width: int = 32,
        depth: int | None = None,
        max_width: int = 256,
        activation: str = "relu",
        norm: str = "none",
    ) -> None:
        super().__init__()
        depth = auto_conv_depth(image_size) if depth is None else depth
        if image_size // 2**depth < 1:
            raise ValueError(
                f"ConvEncoder depth={depth} halves image_size={image_size} below one pixel; "
                f"use depth <= {int(math.log2(image_size))}."
            )
        layers: list[nn.Module] = []
        c_in = channels
        for c_out in _widths(width, depth, max_width):
            layers += [nn.Conv2d(c_in, c_out, 4, stride=2, padding=1), make_norm2d(norm, c_out)]
            layers.append(make_activation(activation))
            c_in = c_out
        layers.append(nn.Flatten())
        self.net = nn.Sequential(*layers)
        self.depth = depth
        self.out_features = int(
            math.prod(output_shape(self.net, [channels, image_size, image_size]))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ConvDecoder(nn.Module):
    """Mirror of :class:`ConvEncoder`: linear -> transposed 4x4 convolutions -> centre crop.

    Maps ``[*batch, latent_dim]`` codes to ``[*batch, C, H, W]`` raw outputs (logits for a
    Bernoulli likelihood, means for a Gaussian one: the loss decides). The map starts at
    ``ceil(image_size / 2**depth)`` pixels and is cropped to ``image_size`` after the last
    layer, so any size works.

    Args:
        latent_dim: size of the code.
        image_size: side of the square output.
        channels: output channels.
        width: channels of the *last* hidden layer (mirrors the encoder's first).
        depth: number of stride-2 transposed convolutions (``None``: as the encoder).
        max_width: cap on the channel count.
        activation: hidden activation name.
        norm: ``"batch"`` or ``"none"``.

    Example:
        >>> dec = ConvDecoder(latent_dim=8, image_size=48, width=16)
        >>> dec(torch.zeros(5, 8)).shape
        torch.Size([5, 3, 48, 48])
    """

    def __init__(
        self,
        latent_dim: int,
        image_size: int,
        channels: int = 3,
        width: int = 32,
        depth: int | None = None,
        max_width: int = 256,
        activation: str = "relu",
        norm: str = "none",
    ) -> None:
        super().__init__()
        depth = auto_conv_depth(image_size) if depth is None else depth
        widths = _widths(width, depth, max_width)[::-1]
        self.start_size = math.ceil(image_size / 2**depth)
        self.image_size = image_size
        self.latent_dim = latent_dim
        self.fc = nn.Sequential(
            nn.Linear(latent_dim, widths[0] * self.start_size**2), make_activation(activation)
        )
        self.start_channels = widths[0]
        layers: list[nn.Module] = []
        for i, c_in in enumerate(widths):
            last = i == len(widths) - 1
            c_out = channels if last else widths[i + 1]
            layers.append(nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1))
            if not last:
                layers += [make_norm2d(norm, c_out), make_activation(activation)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        z, batch = flatten_batch(z, 1)
        h = self.fc(z).view(-1, self.start_channels, self.start_size, self.start_size)
        out = center_crop(self.net(h), self.image_size)
        return out.reshape(*batch, *out.shape[1:])


def _conv_trunk(cfg: EncoderConfig) -> nn.Module:
    return ConvEncoder(
        cfg.image_size, cfg.channels, cfg.width, cfg.depth, cfg.max_width, cfg.activation, cfg.norm
    )


def _conv_decoder(cfg: EncoderConfig) -> nn.Module:
    return ConvDecoder(
        cfg.latent_dim,
        cfg.image_size,
        cfg.channels,
        cfg.decoder_width,
        cfg.decoder_depth,
        cfg.max_width,
        cfg.activation,
        cfg.norm,
    )


register_encoder_family(
    "conv",
    _conv_trunk,
    _conv_decoder,
    width=32,
    # Halve until the feature map is <= 4 pixels.
    depth=lambda cfg: auto_conv_depth(cfg.image_size),
    norm="none",
)
