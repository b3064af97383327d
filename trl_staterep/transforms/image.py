"""A torchvision-free ``Resize`` transform, and the image helpers it shares with the encoders.

Two layouts are accepted everywhere in the package, following TorchRL's conventions: uint8
HWC frames (``GymEnv(..., from_pixels=True)``) and float CHW images in ``[0, 1]``
(``torchrl.envs.ToTensorImage``). :func:`to_float_chw` (the one conversion between them)
and :func:`image_event_shape` are defined in :mod:`trl_staterep.modules.inputs` and
re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

# The conversion itself lives with the encoders' input convention (one definition).
from trl_staterep.modules.inputs import _key_str, image_event_shape, to_float_chw

__all__ = ["Resize", "image_event_shape", "to_float_chw"]


def check_found_somewhere(
    transform: Transform, found: set[NestedKey], tensordict: TensorDictBase
) -> None:
    """Refuse (naming them) the in_keys of ``transform`` found neither at the root nor under
    ``"next"`` of a transition, unless the transform tolerates missing keys."""
    missing = [k for k in transform.in_keys if k not in found]
    if missing and not transform.missing_tolerance:
        raise KeyError(
            f"{type(transform).__name__}: key(s) {', '.join(_key_str(k) for k in missing)} not "
            f"found in the tensordict, at the root or under 'next' "
            f"(keys: {sorted(map(str, tensordict.keys(True, True)))})"
        )


class Resize(Transform):
    """Resize images with ``torch.nn.functional.interpolate`` (no torchvision needed).

    Stands in for ``torchrl.envs.Resize``, which needs torchvision, with one difference in
    the arguments for non-square sizes: here ``w`` is the output width and ``h`` the output
    height, as both classes document, so ``Resize(w, h)`` gives ``h`` rows of ``w`` pixels.
    TorchRL's ``Resize(w, h)`` passes ``[w, h]`` to torchvision's ``resize``, which reads it
    as ``[height, width]``: its output has ``w`` rows and ``h`` columns. For a square size
    (``Resize(64)``, ``Resize(64, 64)``) the two agree; to reproduce TorchRL's
    ``Resize(a, b)`` with ``a != b``, write ``Resize(b, a)`` here.

    Unlike TorchRL's, this one keeps the input's layout and dtype: uint8 HWC images stay uint8
    HWC (rounded and clamped), float CHW images stay float CHW. Any number of batch dimensions
    is accepted, and any channel count: frames stacked along C (``CatFrames``: 6 channels
    for two RGB frames) are resized like single ones, provided C is smaller than H and W
    (which keeps a CHW uint8 or HWC float image recognisable, and refused).

    On a tensordict outside an env (``transform(td)``, a replay buffer's ``sample``, or at
    ``extend`` with ``rb.append_transform(t, invert=True)``) it resizes the root images and
    the ``("next", ...)`` ones, as :class:`~trl_staterep.transforms.EncoderTransform` encodes
    both, so ``Compose(Resize(32), EncoderTransform(encoder))`` works there as on an env.

    Args:
        w: output width (the number of columns).
        h: output height (the number of rows); ``w`` when omitted.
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
        >>> Resize(16, 8)(td)["pixels"].shape  # width 16, height 8: 8 rows (HWC)
        torch.Size([4, 8, 16, 3])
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
        image_event_shape(x.shape, x.dtype, key=key, stacked=True)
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

    def _resize_td(
        self, tensordict: TensorDictBase, prefix: tuple[str, ...] = ()
    ) -> list[NestedKey]:
        """Resize the in_keys found in ``tensordict``; returns those found.

        ``prefix`` is where ``tensordict`` sits in the caller's one (``("next",)`` for the
        sub-tensordict of a transition), so an error names the entry the user holds.
        """
        found = []
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            value = tensordict.get(in_key, None)
            if value is None:
                continue
            shown = unravel_key((*prefix, in_key)) if prefix else in_key
            tensordict.set(out_key, self._resize(value, shown))
            found.append(in_key)
        return found

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        if isinstance(next_tensordict.get("next", None), TensorDictBase):
            # A transition, not an env's new observation (which never holds a "next"
            # entry): TorchRL's write-time replay-buffer path
            # (rb.append_transform(t, invert=True)) reaches _call, and must resize what
            # forward resizes at sample time.
            return self.forward(next_tensordict)
        found = self._resize_td(next_tensordict)
        missing = [k for k in self.in_keys if k not in found]
        if missing and not self.missing_tolerance:
            raise KeyError(
                f"Resize: key {_key_str(missing[0])} not found in the tensordict "
                f"(keys: {list(next_tensordict.keys(True, True))})"
            )
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Resize the root images and, when present, the ``("next", ...)`` ones.

        A replay-buffer sample holds both ``o_t`` and ``o_{t+1}``: resizing only the root
        would leave ``("next", "pixels")`` at the old size, so a following
        ``EncoderTransform`` (which encodes both) would fail on it. Each in_key must be
        found at the root or under ``"next"``.
        """
        nxt = tensordict.get("next", None)
        if not isinstance(nxt, TensorDictBase):
            return self._call(tensordict)
        found = set(self._resize_td(tensordict))
        found.update(self._resize_td(nxt, prefix=("next",)))
        check_found_somewhere(self, found, tensordict)
        return tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def _resized_spec(self, spec: TensorSpec, key: NestedKey) -> TensorSpec:
        image_event_shape(spec.shape, spec.dtype, key=key, stacked=True)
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
