"""Image helpers: validation of pixel tensors and a torchvision-free ``Resize`` transform.

Two layouts are accepted everywhere in the package, following TorchRL's conventions:

- ``uint8`` images in HWC layout (``[*batch, H, W, C]``, values 0-255), as produced by
  ``GymEnv(..., from_pixels=True)``;
- floating images in CHW layout (``[*batch, C, H, W]``, values in ``[0, 1]``), as produced by
  ``torchrl.envs.ToTensorImage``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["Resize", "image_event_shape", "to_float_chw"]

_IMAGE_CHANNELS = (1, 2, 3, 4)


def _key_str(key: NestedKey) -> str:
    return repr(key if isinstance(key, str) else tuple(key))


def image_event_shape(
    shape: Sequence[int], dtype: torch.dtype, *, key: NestedKey = "pixels"
) -> tuple[int, int, int]:
    """Return the ``(C, H, W)`` event shape of an image tensor or spec of the given shape.

    Args:
        shape: full shape, batch dimensions included.
        dtype: ``torch.uint8`` (HWC layout) or a floating dtype (CHW layout).
        key: name used in error messages.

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
    if len(shape) < 3:
        raise ValueError(f"image {_key_str(key)}: expected {expected}, got shape {list(shape)}")
    if dtype == torch.uint8:
        h, w, c = shape[-3:]
    else:
        c, h, w = shape[-3:]
    if c not in _IMAGE_CHANNELS:
        hint = ""
        if dtype == torch.uint8 and shape[-3] in _IMAGE_CHANNELS:
            hint = " (it looks like CHW: uint8 images must be HWC)"
        elif dtype != torch.uint8 and shape[-1] in _IMAGE_CHANNELS:
            hint = " (it looks like HWC: float images must be CHW; use ToTensorImage)"
        raise ValueError(
            f"image {_key_str(key)}: expected {expected} with C in {_IMAGE_CHANNELS}, "
            f"got shape {list(shape)}{hint}"
        )
    return c, h, w


def to_float_chw(
    x: torch.Tensor,
    *,
    key: NestedKey = "pixels",
    expected_shape: Sequence[int] | None = None,
    dtype: torch.dtype = torch.float32,
    check_range: bool = True,
) -> torch.Tensor:
    """Validate an image tensor and return it as float CHW in ``[0, 1]``.

    Args:
        x: uint8 ``[*batch, H, W, C]`` or float ``[*batch, C, H, W]`` in ``[0, 1]``.
        key: tensordict key of the image, named in error messages.
        expected_shape: the ``(C, H, W)`` the consumer expects, or ``None`` for any.
        dtype: floating dtype of the result.
        check_range: check that float inputs lie in ``[0, 1]`` (and hold no NaN).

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
    event = image_event_shape(x.shape, x.dtype, key=key)
    if expected_shape is not None and tuple(expected_shape) != event:
        raise ValueError(
            f"image {_key_str(key)}: expected (C, H, W) = {tuple(expected_shape)}, got {event} "
            f"from a {x.dtype} tensor of shape {list(x.shape)}"
        )
    if x.dtype == torch.uint8:
        return x.movedim(-1, -3).to(dtype).div_(255.0)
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


class Resize(Transform):
    """Resize images with ``torch.nn.functional.interpolate`` (no torchvision needed).

    A drop-in for ``torchrl.envs.Resize``, which needs torchvision. Unlike it, this one keeps
    the input's layout and dtype: uint8 HWC images stay uint8 HWC (rounded and clamped), float
    CHW images stay float CHW. Any number of batch dimensions is accepted.

    Args:
        w: output width.
        h: output height; ``w`` when omitted.
        interpolation: ``"bilinear"``, ``"bicubic"``, ``"area"`` or ``"nearest"``.
        in_keys: image keys; ``["pixels"]`` by default.
        out_keys: output keys; the ``in_keys`` by default (in-place resize).
        antialias: anti-alias when down-sampling with bilinear/bicubic.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = Resize(16)
        >>> td = TensorDict(pixels=torch.zeros(4, 64, 64, 3, dtype=torch.uint8), batch_size=[4])
        >>> t(td)["pixels"].shape
        torch.Size([4, 16, 16, 3])
    """

    _MODES = ("bilinear", "bicubic", "area", "nearest")

    def __init__(
        self,
        w: int,
        h: int | None = None,
        interpolation: str = "bilinear",
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        *,
        antialias: bool = True,
    ):
        if isinstance(w, (list, tuple)):
            w, h = w
        h = w if h is None else h
        for name, v in (("w", w), ("h", h)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"Resize: {name} must be a positive int, got {v!r}")
        if interpolation not in self._MODES:
            raise ValueError(
                f"Resize: interpolation must be one of {self._MODES}, got {interpolation!r}"
            )
        in_keys = ["pixels"] if in_keys is None else in_keys
        out_keys = in_keys if out_keys is None else out_keys
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        if len(self.in_keys) != len(self.out_keys):
            raise ValueError(
                f"Resize: in_keys and out_keys must have the same length, got "
                f"{self.in_keys} and {self.out_keys}"
            )
        self.w, self.h = w, h
        self.interpolation = interpolation
        self.antialias = antialias

    def _resize(self, x: torch.Tensor, key: NestedKey) -> torch.Tensor:
        image_event_shape(x.shape, x.dtype, key=key)
        is_uint8 = x.dtype == torch.uint8
        if is_uint8:
            x = x.movedim(-1, -3)
        batch = x.shape[:-3]
        flat = x.reshape(-1, *x.shape[-3:])
        out_dtype = x.dtype
        if flat.shape[-2:] != (self.h, self.w):
            work = flat.float() if is_uint8 or not flat.dtype.is_floating_point else flat
            kwargs = {}
            if self.interpolation in ("bilinear", "bicubic"):
                kwargs = {"align_corners": False, "antialias": self.antialias}
            flat = F.interpolate(work, size=(self.h, self.w), mode=self.interpolation, **kwargs)
            if is_uint8:
                flat = flat.round_().clamp_(0, 255)
            elif self.interpolation == "bicubic":
                flat = flat.clamp(0, 1)
            flat = flat.to(out_dtype)
        out = flat.reshape(*batch, *flat.shape[-3:])
        return out.movedim(-3, -1) if is_uint8 else out

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            value = next_tensordict.get(in_key, None)
            if value is None:
                if self.missing_tolerance:
                    continue
                raise KeyError(
                    f"Resize: key {_key_str(in_key)} not found in the tensordict "
                    f"(keys: {list(next_tensordict.keys(True, True))})"
                )
            next_tensordict.set(out_key, self._resize(value, in_key))
        return next_tensordict

    forward = _call

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def _resized_spec(self, spec: TensorSpec, key: NestedKey) -> TensorSpec:
        image_event_shape(spec.shape, spec.dtype, key=key)
        shape = list(spec.shape)
        if spec.dtype == torch.uint8:
            shape[-3:-1] = [self.h, self.w]
        else:
            shape[-2:] = [self.h, self.w]
        if isinstance(spec, Bounded):
            lo, hi = spec.space.low, spec.space.high
            if bool((lo == lo.flatten()[0]).all()) and bool((hi == hi.flatten()[0]).all()):
                return Bounded(
                    low=lo.flatten()[0].item(),
                    high=hi.flatten()[0].item(),
                    shape=shape,
                    dtype=spec.dtype,
                    device=spec.device,
                )
        return Unbounded(shape=shape, dtype=spec.dtype, device=spec.device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            if in_key not in observation_spec.keys(True, True):
                raise KeyError(
                    f"Resize: key {_key_str(in_key)} is not in the observation spec "
                    f"(keys: {list(observation_spec.keys(True, True))})"
                )
            observation_spec[out_key] = self._resized_spec(observation_spec[in_key], in_key)
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(w={self.w}, h={self.h}, "
            f"interpolation={self.interpolation!r}, in_keys={self.in_keys})"
        )
