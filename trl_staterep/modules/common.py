"""Small building blocks shared by the encoder and decoder families."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import torch
from torch import nn


def make_activation(name: str) -> nn.Module:
    """Returns a fresh activation module by name.

    Args:
        name: ``"relu"``, ``"elu"``, ``"leaky_relu"``, ``"silu"`` or ``"tanh"``.

    Example:
        >>> make_activation("elu")
        ELU(alpha=1.0)
    """
    table = {
        "relu": nn.ReLU,
        "elu": nn.ELU,
        "leaky_relu": lambda: nn.LeakyReLU(0.2),
        "silu": nn.SiLU,
        "tanh": nn.Tanh,
    }
    if name not in table:
        raise ValueError(f"activation must be one of {sorted(table)}, got {name!r}.")
    return table[name]()


def make_norm2d(kind: str, channels: int) -> nn.Module:
    """``nn.BatchNorm2d`` for ``"batch"``, identity for ``"none"``."""
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"norm must be 'batch' or 'none', got {kind!r}.")


@contextlib.contextmanager
def eval_mode(*modules: nn.Module) -> Iterator[None]:
    """Runs the block with ``modules`` in eval mode, then gives every submodule back its own
    ``training`` flag.

    ``module.train(was_training)`` would not: it sets one flag on the whole tree, so a part
    that was in eval mode inside a module in train mode (batch norm frozen by
    ``freeze_batchnorm``) came back in train mode and its running statistics moved again.

    Example:
        >>> net = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2)).train()
        >>> _ = net[1].eval()  # frozen batch norm
        >>> with eval_mode(net):
        ...     net.training
        False
        >>> net.training, net[1].training
        (True, False)
    """
    saved = [(m, m.training) for module in modules for m in module.modules()]
    for module in modules:
        module.eval()
    try:
        yield
    finally:
        for m, flag in saved:
            m.training = flag


@torch.no_grad()
def output_shape(module: nn.Module, input_shape: list[int] | tuple[int, ...]) -> tuple[int, ...]:
    """Shape of ``module``'s output for one sample of ``input_shape`` (a dry run on zeros).

    The module is run in eval mode so that batch-norm statistics are not touched.
    """
    with eval_mode(module):
        out = module(torch.zeros(1, *input_shape))
    return tuple(out.shape[1:])


def flatten_batch(x: torch.Tensor, event_dims: int) -> tuple[torch.Tensor, torch.Size]:
    """Folds every leading batch dimension into one.

    Args:
        x: tensor of shape ``[*batch, *event]``.
        event_dims: number of trailing (per-sample) dimensions.

    Returns:
        ``(x_flat, batch_shape)`` with ``x_flat`` of shape ``[prod(batch), *event]``.
    """
    batch_shape = x.shape[: x.ndim - event_dims]
    return x.reshape(-1, *x.shape[x.ndim - event_dims :]), batch_shape


def center_crop(x: torch.Tensor, size: int) -> torch.Tensor:
    """Crops the last two dims of ``x`` to ``size`` x ``size`` around the centre."""
    h, w = x.shape[-2:]
    if h == size and w == size:
        return x
    top, left = (h - size) // 2, (w - size) // 2
    return x[..., top : top + size, left : left + size]


def auto_conv_depth(image_size: int, target: int = 4) -> int:
    """Number of stride-2 halvings that bring ``image_size`` down to ``target`` or below."""
    return max(1, math.ceil(math.log2(image_size / target)))
