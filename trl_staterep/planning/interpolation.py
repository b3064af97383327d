"""Latent interpolation (lerp / slerp) and decoding of a latent path.

Write-up 000 plans by encoding a start and a goal frame, interpolating between their codes
and decoding each point; its training loss (``LinearisedVAELoss``) uses the same
:func:`interpolate_at`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from trl_staterep.modules.inputs import weights_dtype
from trl_staterep.validation import check_int

METHODS = ("lerp", "slerp")
# Below this sin(angle) slerp's sin(omega) denominator loses precision; the two
# interpolants agree to O(omega^2) there, so lerp is used instead. It must exceed the
# sin(acos(1 - 1.2e-7)) ~ 4.9e-4 that the float32 clamp of the cosine leaves, or the
# fallback never fires (antipodal pairs then took the spherical formula).
_SLERP_EPS = 1e-3


def _float_codes(z0: torch.Tensor, z1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    # Integer codes would cast t to their dtype (0.5 -> 0) and return z0: as interpolate
    # does, they are interpolated as floats of the default dtype.
    z0, z1 = torch.as_tensor(z0), torch.as_tensor(z1)
    if not z0.is_floating_point():
        z0 = z0.to(torch.get_default_dtype())
    if not z1.is_floating_point():
        z1 = z1.to(z0.dtype)
    return z0, z1


def lerp(z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Linear interpolation ``z0 + t (z1 - z0)``; ``t`` broadcasts against ``z0[..., :1]``.

    Integer codes are interpolated as floats of the default dtype.

    Example:
        >>> lerp(torch.tensor([0, 0]), torch.tensor([2, 4]), 0.5)
        tensor([1., 2.])
    """
    z0, z1 = _float_codes(z0, z1)
    return _lerp(z0, z1, _as_t(t, z0))


def _lerp(z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    # z0 + t (z1 - z0) misses z1 at t = 1 by a rounding: the end is set, so the paths end
    # exactly where they promise. Not torch.lerp, which rounds every t >= 0.5 otherwise and
    # would move the recorded linearised runs' last bits (benchmarks/bit_identity.py).
    return torch.where(t == 1, z1, z0 + t * (z1 - z0))


def slerp(z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical interpolation (Shoemake; White 2016) along the great circle from ``z0`` to ``z1``.

    ``sin((1-t) w) / sin(w) * z0 + sin(t w) / sin(w) * z1`` with ``w`` the angle between
    them: the norm is preserved when ``|z0| == |z1|``. Nearly parallel (and antipodal,
    where the great circle is undefined) pairs fall back to :func:`lerp`; gradients stay
    finite in every case. Half-precision codes are interpolated in float32 (the cosine's
    clamp rounds to 1 in float16, where ``acos``'s gradient is infinite) and returned in
    their dtype; integer codes as floats of the default dtype.
    """
    z0, z1 = _float_codes(z0, z1)
    if z0.dtype in (torch.float16, torch.bfloat16):
        return slerp(z0.float(), z1.float(), torch.as_tensor(t, dtype=torch.float32)).to(z0.dtype)
    t = _as_t(t, z0)
    n0 = z0.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    n1 = z1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    cos = ((z0 / n0) * (z1 / n1)).sum(-1, keepdim=True).clamp(-1 + 1e-7, 1 - 1e-7)
    omega = torch.acos(cos)
    sin = torch.sin(omega)
    degenerate = (sin < _SLERP_EPS) | (n0 <= 1e-12) | (n1 <= 1e-12)
    safe_sin = torch.where(degenerate, torch.ones_like(sin), sin)
    spherical = (torch.sin((1 - t) * omega) * z0 + torch.sin(t * omega) * z1) / safe_sin
    # the sines round: the ends are set, so t = 0 and t = 1 give z0 and z1 exactly
    spherical = torch.where(t == 0, z0, torch.where(t == 1, z1, spherical))
    return torch.where(degenerate, _lerp(z0, z1, t), spherical)


def _as_t(t: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
    t = torch.as_tensor(t, dtype=like.dtype, device=like.device)
    return t.unsqueeze(-1) if t.ndim > 0 else t


def _codes(z: Any, name: str) -> torch.Tensor:
    # Codes as a floating tensor: numpy arrays (the roadmap's codes) are taken as they are;
    # integer codes would interpolate in integer arithmetic (t truncated to 0 or 1), so they
    # become the default float dtype.
    if isinstance(z, np.ndarray):
        z = torch.from_numpy(np.ascontiguousarray(z))
    if not isinstance(z, torch.Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor or numpy array of codes [*batch, d], "
            f"got {type(z).__name__}."
        )
    if not z.is_floating_point():
        if z.is_complex():
            raise TypeError(f"{name} must hold real codes, got dtype {z.dtype}.")
        z = z.to(torch.get_default_dtype())
    if z.ndim < 1:
        raise ValueError(f"{name} must have shape [*batch, d], got a scalar.")
    return z


def interpolate_at(
    z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor | float, method: str = "lerp"
) -> torch.Tensor:
    """Interpolates at given coefficients.

    Args:
        z0: start codes ``[*batch, d]`` (a tensor or numpy array; integer codes are
            interpolated as floats).
        z1: end codes ``[*batch, d]``.
        t: coefficients, a float or a tensor ``[*batch]`` (one per code) that broadcasts
            against ``z0.shape[:-1]``; 0 gives ``z0``, 1 gives ``z1``.
        method: ``"lerp"`` or ``"slerp"``.

    Returns:
        ``[*broadcast(batch, t.shape), d]``.

    Example:
        >>> z0, z1 = torch.zeros(2, 1, 3), torch.ones(2, 1, 3)
        >>> interpolate_at(z0, z1, torch.tensor([[0.0, 0.5, 1.0]]).expand(2, 3)).shape
        torch.Size([2, 3, 3])
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}.")
    z0, z1 = _codes(z0, "z0"), _codes(z1, "z1")
    if z0.shape[-1] != z1.shape[-1]:
        raise ValueError(
            f"z0 and z1 must have the same latent size, got {list(z0.shape)} and {list(z1.shape)}."
        )
    for name, z in (("z0", z0), ("z1", z1), ("t", t)):
        # a NaN or inf code or coefficient gives NaN codes (inf * 0), decoded without a word
        if isinstance(z, torch.Tensor) and z.device.type == "meta":
            continue
        if not bool(torch.isfinite(torch.as_tensor(z)).all()):
            raise ValueError(f"interpolate_at: {name} contains NaN or inf values.")
    return (lerp if method == "lerp" else slerp)(z0, z1, t)


def interpolate(z0: torch.Tensor, z1: torch.Tensor, num: int, method: str = "lerp") -> torch.Tensor:
    """``num`` evenly spaced codes from ``z0`` to ``z1``, both ends included.

    Args:
        z0: start code(s) ``[*batch, d]`` (a tensor or numpy array; integer codes are
            interpolated as floats).
        z1: goal code(s) ``[*batch, d]`` (same shape).
        num: number of points (>= 2).
        method: ``"lerp"`` or ``"slerp"``.

    Returns:
        ``[*batch, num, d]``; ``[..., 0, :] == z0`` and ``[..., -1, :] == z1``.

    Raises:
        ValueError: ``num`` < 2, ``z0`` and ``z1`` of different shapes, or a NaN/inf code.

    Example:
        >>> path = interpolate(torch.zeros(4), torch.ones(4), num=5)
        >>> path.shape, path[2]
        (torch.Size([5, 4]), tensor([0.5000, 0.5000, 0.5000, 0.5000]))
    """
    try:
        num = check_int("num", num, 2)  # numpy ints too (a count computed with numpy)
    except ValueError:
        raise ValueError(
            f"num must be an int >= 2 (the path includes both ends), got {num!r}."
        ) from None
    z0, z1 = _codes(z0, "z0"), _codes(z1, "z1")
    if z0.shape != z1.shape:
        raise ValueError(
            f"z0 and z1 must have the same shape, got {list(z0.shape)} and {list(z1.shape)}."
        )
    for name, z in (("z0", z0), ("z1", z1)):
        if z.device.type != "meta" and not torch.isfinite(z).all():  # meta: no values
            # A NaN code gives an all-NaN path, which decodes to NaN frames without a word.
            raise ValueError(f"{name} contains NaN or inf values (shape {list(z.shape)}).")
    t = torch.linspace(0.0, 1.0, num, dtype=z0.dtype, device=z0.device)
    return interpolate_at(z0.unsqueeze(-2), z1.unsqueeze(-2), t.expand(*z0.shape[:-1], num), method)


def decode_path(
    decoder: Callable[[torch.Tensor], torch.Tensor],
    z0: torch.Tensor,
    z1: torch.Tensor,
    num: int,
    method: str = "lerp",
) -> torch.Tensor:
    """Decodes the interpolated path between two codes (write-up 000's planning).

    Args:
        decoder: a :class:`~trl_staterep.modules.StateDecoder` (its ``reconstruct`` is
            used, so logits become images in [0, 1]) or any callable on ``[N, d]`` codes.
        z0: start code(s) ``[*batch, d]``.
        z1: goal code(s) ``[*batch, d]``.
        num: number of points (>= 2), both ends included.
        method: ``"lerp"`` or ``"slerp"``.

    Returns:
        ``[*batch, num, *output_shape]`` decoded frames.

    Example:
        >>> from trl_staterep.modules import build_decoder
        >>> dec = build_decoder({"family": "conv", "latent_dim": 8, "image_size": 32})
        >>> decode_path(dec, torch.zeros(8), torch.ones(8), num=6).shape
        torch.Size([6, 3, 32, 32])
    """
    path = interpolate(z0, z1, num, method)
    fn = getattr(decoder, "reconstruct", decoder)
    flat = path.reshape(-1, path.shape[-1])
    dtype = weights_dtype(decoder) if isinstance(decoder, nn.Module) else None
    if dtype is not None:
        # numpy codes (a roadmap's centres) are float64; a decoder's weights are float32
        flat = flat.to(dtype)
    out = fn(flat)
    return out.reshape(*path.shape[:-1], *out.shape[1:])
