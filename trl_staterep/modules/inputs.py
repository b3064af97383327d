"""The encoders' input convention, and the one conversion from env frames to network input.

Two layouts are accepted everywhere in the package (encoders, their TensorDict view, the
representation losses, the transforms and the PPO models), following TorchRL's conventions:

- ``uint8`` images in HWC layout (``[*batch, H, W, C]``, values 0-255), as produced by
  ``GymEnv(..., from_pixels=True)``;
- floating images in CHW layout (``[*batch, C, H, W]``, values in ``[0, 1]``), as produced by
  ``torchrl.envs.ToTensorImage``.

:func:`to_float_chw` is the one place where the first becomes the second (``x / 255`` after
moving the channels first: the values ``ToTensorImage`` gives, bit for bit), and
:func:`encoder_input` checks any input against an encoder's ``input_spec``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict.utils import NestedKey
from torch import nn

__all__ = ["encoder_input", "image_event_shape", "to_float_chw", "weights_dtype"]

_IMAGE_CHANNELS = (1, 2, 3, 4)


def _key_str(key: NestedKey) -> str:
    return repr(key if isinstance(key, str) else tuple(key))


def image_event_shape(
    shape: Sequence[int],
    dtype: torch.dtype,
    *,
    key: NestedKey = "pixels",
    channels: int | None = None,
    stacked: bool = False,
    batch_dims: int = 0,
) -> tuple[int, int, int]:
    """Return the ``(C, H, W)`` event shape of an image tensor or spec of the given shape.

    Args:
        shape: full shape, batch dimensions included.
        dtype: ``torch.uint8`` (HWC layout) or a floating dtype (CHW layout).
        key: name used in error messages.
        channels: the channel count the consumer expects (e.g. an encoder built with
            ``channels=12`` for four stacked RGB frames), which may be any positive number;
            ``None``: any of 1-4, the counts of single frames (grey, grey + alpha, RGB,
            RGBA), which is what lets a CHW uint8 or HWC float image be told apart.
        stacked: with ``channels=None``, also accept more than 4 channels (frames stacked
            along C, e.g. by ``CatFrames``: 6 for two RGB frames) as long as C is smaller
            than both H and W: then only one reading of the shape has that property (the
            other would put a side smaller than C in the channel slot), so a CHW uint8 or
            HWC float image is still refused. For consumers that work on any channel
            count (``Resize``).
        batch_dims: how many leading dims of ``shape`` are known to be batch dims (an
            env's ``batch_size``, for its spec), so that an error does not read one of them
            as the channel dim: two dims after them are an image with no channel dim.

    Returns:
        ``(channels, height, width)``.

    Raises:
        TypeError: for a dtype that is neither uint8 nor floating.
        ValueError: for fewer than 3 dimensions or an implausible channel count.

    Example:
        >>> import torch
        >>> image_event_shape((5, 32, 32, 3), torch.uint8)
        (3, 32, 32)
        >>> image_event_shape((5, 3, 32, 32), torch.float32)
        (3, 32, 32)
        >>> image_event_shape((5, 32, 32, 12), torch.uint8, channels=12)  # 4 stacked frames
        (12, 32, 32)
        >>> image_event_shape((5, 6, 32, 32), torch.float32, stacked=True)  # 2 RGB frames
        (6, 32, 32)
    """
    shape = tuple(int(s) for s in shape)
    if dtype == torch.uint8:
        expected = "uint8 [*batch, H, W, C] (HWC)"
    elif dtype.is_floating_point:
        expected = "float [*batch, C, H, W] (CHW) with values in [0, 1]"
    else:
        raise TypeError(
            f"image {_key_str(key)}: expected uint8 [*batch, H, W, C] or "
            f"float [*batch, C, H, W] in [0, 1], got dtype {dtype}"
        )
    batch_dims = max(0, min(int(batch_dims), len(shape)))
    if len(shape) - batch_dims == 2:
        # [*batch, H, W]: a grey-scale frame without its channel dim
        dim = -1 if dtype == torch.uint8 else -3
        batch = f" (batch dims {list(shape[:batch_dims])})" if batch_dims else ""
        raise ValueError(
            f"image {_key_str(key)}: expected {expected}, got shape {list(shape)}{batch}: "
            f"missing channel dimension; add one, e.g. with torchrl's "
            f"UnsqueezeTransform({dim}, in_keys=[{_key_str(key)}])"
        )
    if len(shape) - batch_dims < 3:
        raise ValueError(f"image {_key_str(key)}: expected {expected}, got shape {list(shape)}")
    if dtype == torch.uint8:
        h, w, c = shape[-3:]
    else:
        c, h, w = shape[-3:]
    allowed = _IMAGE_CHANNELS if channels is None else (int(channels),)
    stacked = stacked and channels is None
    if c not in allowed and not (stacked and 0 < c < min(h, w)):

        def plausible(n: int, sides: Sequence[int]) -> bool:
            # a channel count: one of ``allowed``, or a stack of frames smaller than each side
            return n in allowed or (stacked and 0 < n < min(sides))

        hint = ""
        if dtype == torch.uint8 and plausible(shape[-3], shape[-2:]):
            hint = " (it looks like CHW: uint8 images must be HWC)"
        elif dtype != torch.uint8 and plausible(shape[-1], shape[-3:-1]):
            hint = " (it looks like HWC: float images must be CHW; use ToTensorImage)"
        want = f"C = {int(channels)}" if channels is not None else f"C in {_IMAGE_CHANNELS}"
        if stacked:
            want += " or more channels (stacked frames) fewer than H and W"
        raise ValueError(
            f"image {_key_str(key)}: expected {expected} with {want}, got shape {list(shape)}{hint}"
        )
    return c, h, w


def to_float_chw(
    x: torch.Tensor,
    *,
    key: NestedKey = "pixels",
    expected_shape: Sequence[int] | None = None,
    dtype: torch.dtype = torch.float32,
    check_range: bool = True,
    scale: bool = True,
) -> torch.Tensor:
    """Validate an image tensor and return it as float CHW in ``[0, 1]``.

    Args:
        x: uint8 ``[*batch, H, W, C]`` or float ``[*batch, C, H, W]`` in ``[0, 1]``.
        key: tensordict key of the image, named in error messages.
        expected_shape: the ``(C, H, W)`` the consumer expects, or ``None`` for any.
        dtype: floating dtype of the result.
        check_range: check that float inputs lie in ``[0, 1]`` (and hold no NaN).
        scale: divide uint8 values by 255; ``False`` keeps them 0-255 (write-up 001's
            literal raw-pixel input, ``make_ppo_models(..., scale_pixels=False)``).

    Returns:
        A ``[*batch, C, H, W]`` tensor of ``dtype``.

    Raises:
        TypeError: if ``x`` is not a tensor or has another dtype.
        ValueError: wrong number of dimensions or channels, a shape other than
            ``expected_shape``, float values outside ``[0, 1]`` or NaN.

    Example:
        >>> import torch
        >>> x = torch.full((2, 8, 8, 3), 255, dtype=torch.uint8)
        >>> y = to_float_chw(x)
        >>> y.shape, float(y.max())
        (torch.Size([2, 3, 8, 8]), 1.0)
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"image {_key_str(key)}: expected a torch.Tensor, got {type(x).__name__}")
    channels = None if expected_shape is None else int(tuple(expected_shape)[0])
    event = image_event_shape(x.shape, x.dtype, key=key, channels=channels)
    if expected_shape is not None and tuple(expected_shape) != event:
        raise ValueError(
            f"image {_key_str(key)}: expected (C, H, W) = {tuple(expected_shape)}, got {event} "
            f"from a {x.dtype} tensor of shape {list(x.shape)}"
        )
    if x.dtype == torch.uint8:
        out = x.movedim(-1, -3).to(dtype)
        return out.div_(255.0) if scale else out
    if check_range and x.numel():
        lo, hi = torch.aminmax(x.detach())
        if torch.isnan(lo) or torch.isnan(hi):
            raise ValueError(f"image {_key_str(key)}: float image contains NaN")
        if lo < 0 or hi > 1:
            raise ValueError(
                f"image {_key_str(key)}: float images must lie in [0, 1], got values in "
                f"[{float(lo):.4g}, {float(hi):.4g}] (uint8 images should stay uint8 HWC)"
            )
    return x.to(dtype)


def encoder_input(
    x: Any,
    spec: Mapping[str, Any] | None,
    *,
    key: NestedKey = "x",
    kind: str | None = None,
    dtype: torch.dtype = torch.float32,
    check_range: bool = True,
) -> torch.Tensor:
    """``x`` checked against an encoder's ``input_spec`` and converted to what its trunk takes.

    Images may be uint8 ``[*batch, H, W, C]`` (env frames) or float ``[*batch, C, H, W]`` in
    ``[0, 1]``; both give float CHW (:func:`to_float_chw`). Vectors are float ``[*batch, D]``.

    Args:
        x: the input.
        spec: the encoder's ``input_spec`` (``kind``, ``shape``), or None (any shape).
        key: the tensordict key or argument name, named in error messages.
        kind: ``"image"`` or ``"vector"``; by default ``spec["kind"]``, else ``"image"``.
        dtype: floating dtype of the result.
        check_range: check float images for NaN and the ``[0, 1]`` range, vectors for NaN
            (one device sync).

    Returns:
        A ``dtype`` tensor ``[*batch, *spec["shape"]]``.

    Raises:
        TypeError: not a tensor, or a dtype the kind does not take.
        ValueError: a shape other than ``[*batch, *spec["shape"]]`` (saying which layout it
            looks like), values out of range, NaN.

    Example:
        >>> spec = {"kind": "image", "shape": [3, 8, 8]}
        >>> encoder_input(torch.zeros(2, 8, 8, 3, dtype=torch.uint8), spec).shape
        torch.Size([2, 3, 8, 8])
        >>> encoder_input(torch.zeros(2, 3, 8, 8), spec).shape
        torch.Size([2, 3, 8, 8])
    """
    spec = spec if isinstance(spec, Mapping) else {}
    kind = kind if kind is not None else spec.get("kind", "image")
    shape = spec.get("shape")
    if kind == "image":
        expected = None if shape is None else tuple(int(s) for s in shape)
        return to_float_chw(
            x, key=key, expected_shape=expected, dtype=dtype, check_range=check_range
        )
    if kind != "vector":
        raise ValueError(f"input kind must be 'image' or 'vector', got {kind!r}")
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"vector {_key_str(key)}: expected a torch.Tensor, got {type(x).__name__}")
    if not x.dtype.is_floating_point:
        raise TypeError(
            f"vector {_key_str(key)}: expected a floating tensor [*batch, D], got dtype {x.dtype}"
        )
    if x.ndim < 1 or (shape is not None and tuple(x.shape[-1:]) != (int(shape[-1]),)):
        want = "D" if shape is None else str(int(shape[-1]))
        raise ValueError(
            f"vector {_key_str(key)}: expected shape [*batch, {want}], got {list(x.shape)}"
        )
    if check_range and x.numel() and torch.isnan(x).any():
        raise ValueError(f"vector {_key_str(key)}: contains NaN")
    return x.to(dtype)


def weights_dtype(module: nn.Module | None) -> torch.dtype | None:
    """The dtype of a module's first floating parameter or buffer (None: it has none).

    Inputs are cast to it (a float64 numpy code into a float32 decoder).

    Example:
        >>> weights_dtype(nn.Linear(2, 2).double()), weights_dtype(nn.ReLU())
        (torch.float64, None)
    """
    if module is not None:
        for t in itertools.chain(module.parameters(), module.buffers()):
            if t.is_floating_point():
                return t.dtype
    return None
