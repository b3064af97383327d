"""ResNet-18-style encoder trunk (basic blocks written here: no torchvision) and a mirror decoder.

The encoder follows torchvision's ``resnet18`` layout: a 7x7 stride-2 stem, a 3x3 stride-2
max-pool, then stages of basic blocks with widths ``w, 2w, 4w, 8w`` and strides
``1, 2, 2, 2``. Write-up 001 uses it "without the last two layers" (no avgpool, no fc): on a
48x48 image that leaves 512x2x2 = 2048 features, which ``pool="flatten"`` reproduces.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn

from trl_staterep.modules.common import (
    center_crop,
    flatten_batch,
    make_activation,
    make_norm2d,
    output_shape,
)
from trl_staterep.modules.registry import register_encoder_family

if TYPE_CHECKING:
    from trl_staterep.modules.config import EncoderConfig


def _last_map_side(image_size: int, depth: int) -> int:
    """The side of :class:`ResNetEncoder`'s last map: the stem's stride-2 conv and
    max-pool, then a stride-2 stage per stage after the first."""
    side = image_size
    for _ in range(2 + max(depth - 1, 0)):
        side = (side - 1) // 2 + 1
    return side


def _one_value_message(owner: str, image_size: int, bigger: int) -> str:
    # PyTorch's own error ("Expected more than 1 value per channel") names neither.
    return (
        f"{owner}: a batch of 1 image of {image_size}x{image_size} in train mode: its "
        f"last batch-norm layers see a 1x1 map, one value per channel, which batch norm "
        f"cannot normalise in train mode. Use a batch of >= 2 images, eval() (or "
        f"freeze_batchnorm=True: EncoderModule, make_ppo_models), or image_size >= {bigger} "
        f"(write-up 001 uses 48)."
    )


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions with a residual connection.

    Args:
        in_channels: input channels.
        out_channels: output channels.
        stride: stride of the first convolution (2 halves the map).
        norm: ``"batch"`` (ResNet's default) or ``"none"``.
        activation: activation name.

    Example:
        >>> block = BasicBlock(16, 32, stride=2)
        >>> block(torch.zeros(1, 16, 8, 8)).shape
        torch.Size([1, 32, 4, 4])
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        stride: int = 1,
        norm: str = "batch",
        activation: str = "relu",
    ) -> None:
        super().__init__()
        bias = norm == "none"
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=bias)
        self.bn1 = make_norm2d(norm, out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=bias)
        self.bn2 = make_norm2d(norm, out_channels)
        self.act = make_activation(activation)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=bias),
                make_norm2d(norm, out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.act(self.bn1(self.conv1(x)))
        h = self.bn2(self.conv2(h))
        return self.act(h + self.shortcut(x))


class ResNetEncoder(nn.Module):
    """ResNet-18-style trunk: ``[N, C, H, W]`` -> ``[N, out_features]``.

    Args:
        image_size: side of the square input (>= 32).
        channels: input channels.
        width: channels of the stem and the first stage (64 in ResNet-18).
        depth: number of stages (4 = ResNet-18; write-up 002 uses 2).
        blocks_per_stage: basic blocks per stage (2 in ResNet-18).
        norm: ``"batch"`` or ``"none"``.
        activation: activation name.
        pool: ``"flatten"`` (keep the final map, as write-up 001) or ``"avg"`` (global
            average pool to ``8 * width`` features).

    Attributes:
        stages: ``nn.ModuleList`` of ``depth`` stages, each an ``nn.Sequential`` of
            :class:`BasicBlock`.

    Example:
        >>> trunk = ResNetEncoder(image_size=48, width=64)
        >>> trunk.out_features  # 512 x 2 x 2, as write-up 001
        2048
    """

    def __init__(
        self,
        image_size: int,
        channels: int = 3,
        width: int = 64,
        depth: int = 4,
        blocks_per_stage: int = 2,
        norm: str = "batch",
        activation: str = "relu",
        pool: str = "flatten",
    ) -> None:
        super().__init__()
        if image_size < 32:
            raise ValueError(f"ResNetEncoder needs image_size >= 32, got {image_size}.")
        self.stem = nn.Sequential(
            nn.Conv2d(channels, width, 7, 2, 3, bias=norm == "none"),
            make_norm2d(norm, width),
            make_activation(activation),
            nn.MaxPool2d(3, 2, 1),
        )
        stages = []
        c_in = width
        for i in range(depth):
            c_out = width * 2**i
            blocks = [
                BasicBlock(
                    c_in if j == 0 else c_out,
                    c_out,
                    (2 if (i > 0 and j == 0) else 1),
                    norm,
                    activation,
                )
                for j in range(blocks_per_stage)
            ]
            stages.append(nn.Sequential(*blocks))
            c_in = c_out
        self.stages = nn.ModuleList(stages)
        if pool not in ("flatten", "avg"):
            raise ValueError(f"pool must be 'flatten' or 'avg', got {pool!r}.")
        self.pool = (
            nn.Flatten()
            if pool == "flatten"
            else nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
        )
        self.image_size = int(image_size)
        self.depth = int(depth)
        # Batch norm in train mode needs more than one value per channel: with a 1x1 last
        # map (image_size 32 at depth 4) a batch of one image has a single one.
        self._one_pixel_map = (
            norm == "batch" and blocks_per_stage > 0 and _last_map_side(image_size, depth) == 1
        )
        self.out_features = int(math.prod(output_shape(self, [channels, image_size, image_size])))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # the last block's batch norm, in train mode (freeze_batchnorm keeps it in eval)
        if self._one_pixel_map and x.shape[0] == 1 and self.stages[-1][-1].bn2.training:
            bigger = self.image_size + 1
            while _last_map_side(bigger, self.depth) == 1:
                bigger += 1
            raise ValueError(_one_value_message("ResNetEncoder", self.image_size, bigger))
        h = self.stem(x)
        for stage in self.stages:
            h = stage(h)
        return self.pool(h)


class ResNetDecoder(nn.Module):
    """Mirror of :class:`ResNetEncoder`: linear -> (upsample x2, basic blocks) per stage -> image.

    Maps ``[*batch, latent_dim]`` to ``[*batch, C, H, W]`` raw outputs (logits or means).
    The map starts at ``ceil(image_size / (4 * 2**(depth-1)))`` pixels with ``width *
    2**(depth-1)`` channels; nearest-neighbour upsampling undoes each stride, a final x4
    upsample and 3x3 convolution undo the stem, and a centre crop gives the exact size.

    Args:
        latent_dim: size of the code.
        image_size: side of the square output.
        channels: output channels.
        width: channels of the last stage (the encoder's first).
        depth: number of stages.
        blocks_per_stage: basic blocks per stage.
        norm: ``"batch"`` or ``"none"``.
        activation: activation name.

    Example:
        >>> dec = ResNetDecoder(latent_dim=12, image_size=64, width=8, depth=2)
        >>> dec(torch.zeros(2, 12)).shape
        torch.Size([2, 3, 64, 64])
    """

    def __init__(
        self,
        latent_dim: int,
        image_size: int,
        channels: int = 3,
        width: int = 64,
        depth: int = 4,
        blocks_per_stage: int = 2,
        norm: str = "batch",
        activation: str = "relu",
    ) -> None:
        super().__init__()
        factor = 4 * 2 ** (depth - 1)
        self.start_size = math.ceil(image_size / factor)
        self.start_channels = width * 2 ** (depth - 1)
        self.image_size = image_size
        self.fc = nn.Sequential(
            nn.Linear(latent_dim, self.start_channels * self.start_size**2),
            make_activation(activation),
        )
        stages: list[nn.Module] = []
        c_in = self.start_channels
        for i in reversed(range(depth)):
            c_out = width * 2**i
            layers: list[nn.Module] = []
            if i > 0:
                layers.append(nn.Upsample(scale_factor=2, mode="nearest"))
            layers += [
                BasicBlock(c_in if j == 0 else c_out, c_out, 1, norm, activation)
                for j in range(blocks_per_stage)
            ]
            stages.append(nn.Sequential(*layers))
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self.head = nn.Sequential(
            nn.Upsample(scale_factor=4, mode="nearest"),
            nn.Conv2d(width, width, 3, 1, 1),
            make_activation(activation),
            nn.Conv2d(width, channels, 3, 1, 1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        z, batch = flatten_batch(z, 1)
        h = self.fc(z).view(-1, self.start_channels, self.start_size, self.start_size)
        out = center_crop(self.head(self.stages(h)), self.image_size)
        return out.reshape(*batch, *out.shape[1:])


def _resnet_trunk(cfg: EncoderConfig) -> nn.Module:
    return ResNetEncoder(
        cfg.image_size,
        cfg.channels,
        cfg.width,
        cfg.depth,
        cfg.blocks_per_stage,
        cfg.norm,
        cfg.activation,
        cfg.pool,
    )


def _resnet_decoder(cfg: EncoderConfig) -> nn.Module:
    return ResNetDecoder(
        cfg.latent_dim,
        cfg.image_size,
        cfg.channels,
        cfg.decoder_width,
        cfg.decoder_depth,
        cfg.blocks_per_stage,
        cfg.norm,
        cfg.activation,
    )


# 4 stages of `blocks_per_stage` basic blocks: ResNet-18.
register_encoder_family(
    "resnet18", _resnet_trunk, _resnet_decoder, width=64, depth=4, norm="batch", min_image_size=32
)
