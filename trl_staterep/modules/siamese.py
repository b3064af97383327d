"""Write-up 002's Siamese encoder.

Appendix 5.1: ``MaxPool(2x2) -> Conv(4x4, relu) -> Conv(4x4, relu) -> MaxPool(7x7) ->
FC(12, relu)`` on 256x256 images. The write-up gives no channel counts or strides; here the
convolutions are stride 1 without padding and have ``width`` and ``2 * width`` channels
(32 and 64 by default), so a 256 image gives a 64x17x17 map before the FC layer. The
pooling sizes are the write-up's and every size from 32 up works: at 32 the 7x7 pool
leaves a 1x1 map. The FC layer itself is the latent head
(:class:`~trl_staterep.modules.gaussian.DeterministicHead` with ``activation="relu"``).

Field of view: torch's ``MaxPool2d(7)`` drops the map's last ``size mod 7`` rows and columns.
At 256 px that is 3 of 122 (the net sees image pixels 0-249); at 64 px it is 5 of 26, and the
net never sees image rows and columns 54-63, which cut through BoxStacking's right column of
boxes. ``pool="ceil"`` (``ceil_mode=True``) keeps a last, partial window instead, so the whole
image is seen (a 4x4 map at 64 px); ``"flatten"`` (the default) is the layers as written.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn

from trl_staterep.modules.common import make_activation, make_norm2d, output_shape
from trl_staterep.modules.registry import register_encoder_family

if TYPE_CHECKING:
    from trl_staterep.modules.config import EncoderConfig


class SiameseEncoder(nn.Module):
    """The write-up-002 contrastive trunk: ``[N, C, H, W]`` -> ``[N, out_features]``.

    Args:
        image_size: side of the square input (>= 32).
        channels: input channels.
        width: channels of the first convolution (the second has ``2 * width``).
        activation: activation after each convolution (the write-up: relu).
        norm: ``"none"`` (the write-up) or ``"batch"``.
        pool: ``"flatten"`` (``MaxPool2d(7)``, which drops the map's last ``size mod 7``
            rows and columns) or ``"ceil"`` (``ceil_mode=True``: every pixel is seen).

    Example:
        >>> trunk = SiameseEncoder(image_size=256)
        >>> trunk.out_features  # 64 x 17 x 17
        18496
        >>> SiameseEncoder(64).out_features, SiameseEncoder(64, pool="ceil").out_features
        (576, 1024)
    """

    def __init__(
        self,
        image_size: int,
        channels: int = 3,
        width: int = 32,
        activation: str = "relu",
        norm: str = "none",
        pool: str = "flatten",
    ) -> None:
        super().__init__()
        if image_size < 32:
            raise ValueError(f"SiameseEncoder needs image_size >= 32, got {image_size}.")
        if pool not in ("flatten", "ceil"):
            raise ValueError(f"SiameseEncoder pool must be 'flatten' or 'ceil', got {pool!r}.")
        self.net = nn.Sequential(
            nn.MaxPool2d(2),
            nn.Conv2d(channels, width, 4),
            make_norm2d(norm, width),
            make_activation(activation),
            nn.Conv2d(width, 2 * width, 4),
            make_norm2d(norm, 2 * width),
            make_activation(activation),
            nn.MaxPool2d(7, ceil_mode=pool == "ceil"),
            nn.Flatten(),
        )
        self.out_features = int(
            math.prod(output_shape(self.net, [channels, image_size, image_size]))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def _siamese_trunk(cfg: EncoderConfig) -> nn.Module:
    return SiameseEncoder(
        cfg.image_size, cfg.channels, cfg.width, cfg.activation, cfg.norm, cfg.pool
    )


def _two_convolutions(cfg: EncoderConfig) -> None:
    cfg.depth = 2  # the write-up's two 4x4 convolutions, whatever depth says


register_encoder_family(
    "siamese",
    _siamese_trunk,
    decoder=None,
    width=32,
    depth=2,
    norm="none",
    stochastic=False,
    output_activation="relu",  # the write-up's FC(12, relu)
    default_decoder="conv",
    min_image_size=32,
    resolve=_two_convolutions,
)
