"""Structural similarity (SSIM, Wang et al. 2004) and a feature-matching content term.

Both serve as the optional *content* term of the image reconstruction losses (write-up 000
needed a content loss beside the pixel loss to make images work). No pretrained network is
available offline here, so the feature term compares the activations of a frozen, randomly
initialised convolutional network (random-feature perceptual loss) unless the caller passes
its own feature network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _gaussian_window(size: int, sigma: float, channels: int, like: torch.Tensor) -> torch.Tensor:
    coords = torch.arange(size, dtype=like.dtype, device=like.device) - (size - 1) / 2
    g = torch.exp(-(coords**2) / (2 * sigma**2))
    g = g / g.sum()
    return (g[:, None] * g[None, :]).expand(channels, 1, size, size).contiguous()


def ssim(
    x: torch.Tensor,
    y: torch.Tensor,
    window_size: int = 11,
    sigma: float = 1.5,
    data_range: float = 1.0,
) -> torch.Tensor:
    """Mean SSIM per image, with a Gaussian window (the reference implementation's constants).

    Args:
        x: images ``[*batch, C, H, W]``.
        y: images of the same shape.
        window_size: side of the Gaussian window (shrunk, kept odd, for small images).
        sigma: standard deviation of the window.
        data_range: value range of the images (1 for [0, 1]).

    Returns:
        ``[*batch]`` SSIM values, 1 for identical images.

    Example:
        >>> x = torch.rand(2, 3, 32, 32)
        >>> torch.allclose(ssim(x, x), torch.ones(2))
        True
    """
    if x.shape != y.shape or x.ndim < 3:
        raise ValueError(
            f"ssim needs two [*batch, C, H, W] tensors of one shape, got {list(x.shape)} and {list(y.shape)}."
        )
    batch = x.shape[:-3]
    c, h, w = x.shape[-3:]
    x = x.reshape(-1, c, h, w)
    y = y.reshape(-1, c, h, w)
    size = min(window_size, h, w)
    size -= 1 - size % 2  # odd
    win = _gaussian_window(size, sigma, c, x)
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(t, win, groups=c)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x**2
    var_y = blur(y * y) - mu_y**2
    cov = blur(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    den = (mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2)
    return (num / den).mean(dim=(1, 2, 3)).reshape(batch)


class RandomFeatureNet(nn.Module):
    """A frozen, randomly initialised conv net whose activations define a content distance.

    Three 3x3 conv + ReLU stages (stride 1, 2, 2) with a fixed seed, so every run (and every
    checkpoint reload) sees the same features; parameters never receive gradients.

    Args:
        channels: image channels.
        width: channels of the first stage (doubles per stage).
        seed: generator seed for the weights.

    Example:
        >>> net = RandomFeatureNet(3)
        >>> [f.shape[1] for f in net(torch.rand(1, 3, 32, 32))]
        [16, 32, 64]
    """

    def __init__(self, channels: int = 3, width: int = 16, seed: int = 0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.stages = nn.ModuleList()
        c_in = channels
        for i, stride in enumerate((1, 2, 2)):
            conv = nn.Conv2d(c_in, width * 2**i, 3, stride, 1)
            with torch.no_grad():
                fan_in = c_in * 9
                conv.weight.copy_(
                    torch.randn(conv.weight.shape, generator=gen) * (2.0 / fan_in) ** 0.5
                )
                conv.bias.zero_()
            self.stages.append(conv)
            c_in = width * 2**i
        self.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = []
        h = x
        for conv in self.stages:
            h = F.relu(conv(h))
            feats.append(h)
        return feats

    def train(self, mode: bool = True) -> RandomFeatureNet:
        # Always frozen: there is no state that train mode would change, but keep it explicit.
        return super().train(False)


def feature_distance(feature_net: nn.Module, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean squared feature difference per image, averaged over the net's layers.

    Args:
        feature_net: maps ``[N, C, H, W]`` to a tensor or a list of feature tensors.
        x: reconstructions ``[*batch, C, H, W]`` (gradients flow through them).
        y: targets of the same shape (no gradient needed).

    Returns:
        ``[*batch]`` distances (0 for identical images).
    """
    batch = x.shape[:-3]
    fx = feature_net(x.reshape(-1, *x.shape[-3:]))
    with torch.no_grad():
        fy = feature_net(y.reshape(-1, *y.shape[-3:]))
    if isinstance(fx, torch.Tensor):
        fx, fy = [fx], [fy]
    per = [((a - b) ** 2).flatten(1).mean(1) for a, b in zip(fx, fy, strict=True)]
    return torch.stack(per, 0).mean(0).reshape(batch)
