"""Autoencoder / VAE / beta-VAE loss (write-ups 001 and 002)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.modules.encoder import _suffix
from trl_staterep.objectives.common import (
    ReconstructionTerm,
    RepresentationLoss,
    _weights_dtype,
    decode,
    encode,
    gaussian_kl,
    likelihood_for,
)
from trl_staterep.objectives.registry import LossRequest, register_loss_family
from trl_staterep.objectives.schedules import ScheduleLike


def _weighted(weight: float, term: torch.Tensor) -> torch.Tensor:
    # ``1.0 * t`` is ``t`` bit for bit (values and gradient): skip the product and its
    # autograd node for the common weight 1.
    return term if weight == 1.0 else weight * term


class _VAEBase(RepresentationLoss):
    """Encoder + decoder + reconstruction term + beta schedule, shared by the VAE losses."""

    def __init__(
        self,
        encoder: nn.Module,
        decoder: nn.Module,
        *,
        beta: ScheduleLike = 1.0,
        likelihood: str | None = None,
        variance: float = 0.05,
        deterministic: bool = False,
        content_weight: float = 0.0,
        content: str = "ssim",
        feature_net: nn.Module | None = None,
        reduction: str = "mean",
        validate_inputs: bool = True,
    ) -> None:
        super().__init__(reduction=reduction, validate_inputs=validate_inputs)
        if not isinstance(encoder, nn.Module) or not isinstance(decoder, nn.Module):
            raise TypeError("encoder and decoder must be nn.Modules.")
        self.encoder = encoder
        self.decoder = decoder
        self.beta_schedule = self._make_schedule(beta, "beta")
        spec = getattr(encoder, "input_spec", None)
        channels = int(spec["shape"][0]) if spec and spec.get("kind") == "image" else 3
        self.recon = ReconstructionTerm(
            likelihood_for(decoder, likelihood),
            variance,
            content_weight,
            content,
            feature_net,
            channels,
        )
        self.deterministic = bool(deterministic)

    @property
    def likelihood(self) -> str:
        """``"bernoulli"`` or ``"gaussian"``."""
        return self._modules["recon"].likelihood

    def _weighted_nll(
        self,
        output: torch.Tensor,
        x: torch.Tensor,
        event_ndim: int,
        valid: torch.Tensor | None = None,
    ) -> torch.Tensor:
        # The extra reconstruction term of ``recon_weighting`` (VAELoss, LinearisedVAELoss):
        # the element-wise NLL on the pixels ``pixel_weights`` marks, per image.
        if event_ndim != 3:
            raise ValueError(
                f"{type(self).__name__}: recon_weighting={self.recon_weighting!r} needs images "
                f"[*batch, C, H, W], got {list(x.shape)}."
            )
        if self.likelihood == "bernoulli":
            nll = F.binary_cross_entropy_with_logits(output, x, reduction="none")
        else:
            nll = 0.5 * (x - output) ** 2 / self._modules["recon"].variance
        mask = pixel_weights(x, self.recon_weighting, valid=valid)
        return (mask * nll).sum((-3, -2, -1))

    @property
    def beta(self) -> float:
        """The KL weight at the current ``global_step``."""
        return self._value(self.beta_schedule, "beta")

    def _target_range(self) -> tuple[float, float] | None:
        return (0.0, 1.0) if self.likelihood == "bernoulli" else None

    def _latent(self, loc: torch.Tensor, scale: torch.Tensor | None) -> torch.Tensor:
        # Sample explicitly (reparameterised) rather than trusting the exploration mode.
        if self.deterministic or scale is None:
            return loc
        return loc + scale * torch.randn_like(loc)

    def _kl(self, loc: torch.Tensor, scale: torch.Tensor | None, beta: float) -> torch.Tensor:
        if scale is None:
            if beta != 0.0:
                raise ValueError(
                    f"beta={beta} needs a stochastic encoder (a Gaussian head); this encoder is "
                    "deterministic: use beta=0 for a plain autoencoder."
                )
            return torch.zeros(loc.shape[:-1], device=loc.device, dtype=loc.dtype)
        return gaussian_kl(loc, scale)

    def _vae_terms(
        self,
        x: torch.Tensor,
        event_ndim: int,
        beta: float,
        posterior: tuple[torch.Tensor, torch.Tensor | None] | None = None,
    ) -> dict[str, torch.Tensor]:
        # Submodules from ``_modules`` directly: LossModule.__getattr__ is slow (per step).
        mods = self._modules
        loc, scale = encode(mods["encoder"], x, event_ndim) if posterior is None else posterior
        z = self._latent(loc, scale)
        output = decode(mods["decoder"], z)
        terms = mods["recon"].terms(output, x, event_ndim, zero_content=False)
        terms.update(loc=loc, scale=scale, z=z, kl=self._kl(loc, scale, beta), output=output)
        return terms

    def _vae_output_keys(self, scale: bool) -> tuple[list[str], list[str]]:
        # (loss terms, diagnostics) that _vae_output writes; ``scale``: a posterior scale
        content = self._modules["recon"].content_weight > 0
        losses = ["loss_reconstruction", "loss_kl"] + (["loss_content"] if content else [])
        ssim = content and self._modules["recon"].content == "ssim"
        diagnostics = ["kl", "beta", "mse"] + (["ssim"] if ssim else [])
        return losses, diagnostics + (["latent_scale"] if scale else [])

    def _vae_output(self, terms: dict[str, torch.Tensor], beta: float) -> dict[str, Any]:
        kl = self._reduce(terms["kl"])
        out: dict[str, Any] = {
            "loss_reconstruction": self._reduce(terms["nll"]),
            "loss_kl": _weighted(beta, kl),
        }
        if self._modules["recon"].content_weight > 0:
            out["loss_content"] = self._reduce(terms["content"])
        # The diagnostic is the batch mean: with reduction "mean" that is the loss's own
        # reduction (the same kernel on the same values), so no second mean is run.
        out["kl"] = kl.detach() if self.reduction == "mean" else terms["kl"].detach().mean()
        # scalar_tensor: the value and dtype of torch.tensor(beta), in half the time.
        out["beta"] = torch.scalar_tensor(beta, device=terms["kl"].device)
        out["mse"] = terms["mse"].mean()
        if "ssim" in terms:
            out["ssim"] = terms["ssim"].mean()
        if terms["scale"] is not None:
            out["latent_scale"] = terms["scale"].detach().mean()
        return out


#: ``VAELoss(recon_weighting=...)``: which pixels an extra, weighted reconstruction term
#: stresses (see :func:`pixel_weights`).
RECON_WEIGHTINGS = ("none", "foreground", "edges")

_SOBEL = torch.tensor([[1.0, 0.0, -1.0], [2.0, 0.0, -2.0], [1.0, 0.0, -1.0]])


def _kl_per_dim(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    # gaussian_kl before its sum over the latent dimensions.
    var = scale**2
    return 0.5 * (loc**2 + var - 1.0 - torch.log(var))


def pixel_weights(
    x: torch.Tensor, kind: str, threshold: float = 0.1, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """A weight in [0, 1] per element of images ``x`` ``[*batch, C, H, W]`` (no gradient).

    Args:
        x: images in [0, 1].
        kind: ``"foreground"``: 1 where some channel differs by more than ``threshold`` from
            the per-pixel median over the whole batch (what moves between the frames), else
            0; ``"edges"``: Sobel gradient magnitude, max over channels, over its per-image
            maximum (0 for a flat image); ``"none"``: ones.
        threshold: the foreground's colour difference.
        valid: bool ``[*batch]``: the images the foreground's median is taken over (padding
            frames excluded, so they cannot move another frame's weights); ``None``: all.

    Returns:
        Weights of ``x``'s shape (the same for every channel of a pixel).

    Example:
        >>> x = torch.zeros(3, 3, 8, 8)
        >>> x[0, :, 2:4, 2:4] = 1.0  # one frame has a white square the others lack
        >>> w = pixel_weights(x, "foreground")
        >>> float(w[0].sum() / 3), float(w[1:].sum())
        (4.0, 0.0)
    """
    if kind not in RECON_WEIGHTINGS:
        raise ValueError(
            f"pixel_weights: kind must be one of {list(RECON_WEIGHTINGS)}, got {kind!r}"
        )
    if x.ndim < 3:
        raise ValueError(f"pixel_weights: expected images [*batch, C, H, W], got {list(x.shape)}")
    x = x.detach()
    if kind == "none":
        return torch.ones_like(x)
    flat = x.reshape(-1, *x.shape[-3:])
    if kind == "foreground":
        ref = flat
        if valid is not None:
            keep = valid.reshape(-1).to(torch.bool)
            if keep.numel() != flat.shape[0]:
                raise ValueError(
                    f"pixel_weights: valid must have one flag per image ({flat.shape[0]}), got "
                    f"{list(valid.shape)}"
                )
            ref = flat[keep] if bool(keep.any()) else flat
        background = ref.median(0).values
        m = ((flat - background).abs().amax(-3, keepdim=True) > threshold).to(x.dtype)
    else:
        c = flat.shape[-3]
        kx = _SOBEL.to(x)[None, None].expand(c, 1, 3, 3)
        pad = F.pad(flat, (1, 1, 1, 1), mode="replicate")
        gx = F.conv2d(pad, kx, groups=c)
        gy = F.conv2d(pad, kx.transpose(-1, -2), groups=c)
        mag = (gx**2 + gy**2).sqrt().amax(-3, keepdim=True)
        m = mag / mag.amax((-2, -1), keepdim=True).clamp_min(1e-12)
    return m.expand_as(flat).reshape(x.shape)


def batch_pixel_weights(
    weights: Any,
    x: torch.Tensor,
    key: Any = "weights",
    owner: str = "batch_pixel_weights",
    dilate: int = 0,
) -> torch.Tensor:
    """Per-pixel weights read from the batch, checked and broadcast to images ``x``.

    The weights of ``VAELoss(recon_mask_key=...)``: a mask or weight map that comes with each
    frame (e.g. KukaGrasp's ``object_ids``, ``KukaGraspEnv(object_mask=True)``), where
    :func:`pixel_weights` derives its weights from the pixels themselves.

    Args:
        weights: a tensor ``[*batch, H, W]``, ``[*batch, 1, H, W]`` or ``[*batch, C, H, W]``
            for images ``x`` ``[*batch, C, H, W]``. Booleans and integers are a mask:
            nonzero counts 1 (so an object-id map, 0 = background, is the objects' mask);
            floats are used as they are and must lie in [0, 1].
        x: the images the weights belong to.
        key: the batch entry the weights came from (for the error messages).
        owner: who asks (for the error messages).
        dilate: grow the weights by this many pixels (a ``2 dilate + 1`` square max
            filter): a mask then also covers a ring of the background around each object,
            so the term charges for the object's outline, not only for its inside.

    Returns:
        Float weights of ``x``'s shape and dtype (no gradient).

    Example:
        >>> x = torch.zeros(2, 3, 4, 4)
        >>> ids = torch.zeros(2, 4, 4, dtype=torch.uint8)
        >>> ids[0, 1, 1], ids[1, 2, 3] = 1, 4  # object 1 in frame 0, object 4 in frame 1
        >>> w = batch_pixel_weights(ids, x, "object_ids")
        >>> w.shape, float(w[0].sum()), float(w[1].sum())
        (torch.Size([2, 3, 4, 4]), 3.0, 3.0)
    """
    form = f"[*batch, H, W] or [*batch, 1 or C, H, W] for images {list(x.shape)}"
    if not isinstance(weights, torch.Tensor):
        raise TypeError(f"{owner}: {key!r} must be a tensor {form}, got {type(weights).__name__}")
    batch, (c, h, w) = x.shape[:-3], x.shape[-3:]
    shape = tuple(weights.shape)
    if shape == (*batch, h, w):
        weights = weights.unsqueeze(-3)
    elif shape not in ((*batch, 1, h, w), (*batch, c, h, w)):
        raise ValueError(f"{owner}: {key!r} has shape {list(shape)}, expected {form}")
    weights = weights.detach()
    if weights.dtype == torch.bool or not weights.is_floating_point():
        weights = (weights != 0).to(x.dtype)
    else:
        bad = ~torch.isfinite(weights) | (weights < 0) | (weights > 1)
        if bool(bad.any()):
            raise ValueError(f"{owner}: float weights {key!r} must lie in [0, 1]")
        weights = weights.to(x.dtype)
    if dilate:
        k = int(dilate)
        flat = weights.reshape(-1, *weights.shape[-3:])
        flat = F.max_pool2d(flat, 2 * k + 1, stride=1, padding=k)
        weights = flat.reshape(weights.shape)
    return weights.expand_as(x)


def _elementwise_nll(likelihood: str, variance: float, output, x) -> torch.Tensor:
    # The reconstruction term's per-element NLL (as _VAEBase._weighted_nll computes it).
    if likelihood == "bernoulli":
        return F.binary_cross_entropy_with_logits(output, x, reduction="none")
    return 0.5 * (x - output) ** 2 / variance


class VAELoss(_VAEBase):
    """Autoencoder through beta-VAE: ``reconstruction + beta * KL (+ content)``.

    * VAE / beta-VAE: a stochastic encoder, ``beta`` a number or a schedule. The decoder
      sees a reparameterised *sample* of the latent (always, whatever the exploration mode).
    * Autoencoder: ``beta=0, deterministic=True`` (the mean is decoded; no noise), or any
      deterministic encoder with ``beta=0``.

    Inputs are ``[*batch, *input_shape]``: images as the env gives them (uint8
    ``[*batch, H, W, C]``, e.g. a collector's frames) or float CHW in [0, 1] (checked), state
    vectors (float) for the Gaussian likelihood. Rename the key for states with
    ``loss.set_keys(pixels="observation")``. ``beta`` (a number or every value of a
    schedule) must be >= 0.

    Args:
        encoder: a :class:`~trl_staterep.modules.StateEncoder` (or any module
            ``[N, *x] -> [N, d]``, treated as deterministic).
        decoder: a :class:`~trl_staterep.modules.StateDecoder` (or any module
            ``[N, d] -> [N, *x]``).
        beta: KL weight: a number, a :mod:`~trl_staterep.objectives.schedules` schedule,
            a ``{"kind": ...}`` mapping or ``callable(step)``; evaluated at ``global_step``.
        likelihood: ``"bernoulli"`` (logits, images), ``"gaussian"`` (means, fixed
            ``variance``), or ``None`` to follow the decoder's ``output_type``.
        variance: the Gaussian's fixed variance (0.05, write-up 000's value for states).
        deterministic: decode the mean instead of a sample (autoencoder).
        content_weight: weight of the structural/feature content term (0: off), see
            :class:`~trl_staterep.objectives.common.ReconstructionTerm`.
        content: ``"ssim"`` or ``"features"``.
        feature_net: feature network for ``content="features"``.
        reduction: ``"mean"`` or ``"sum"`` over the batch.
        validate_inputs: check inputs for NaN and range (one sync per call).
        free_bits: nats per latent dimension the KL term does not charge for (0: off):
            ``loss_kl = beta * sum_d max(KL_d, free_bits)`` per sample, so a dimension
            below the floor gets no pull towards the prior and stays in use (Kingma et al.
            2016's free bits, per sample rather than per minibatch group).
        recon_weighting: ``"none"`` (default), ``"foreground"`` or ``"edges"``: adds
            ``loss_weighted_reconstruction = recon_weight * sum(m * nll_elementwise)``,
            the likelihood's per-element NLL weighted by a mask ``m`` in [0, 1] of the
            pixels that matter. ``"foreground"``: pixels that differ (by more than 0.1 in
            some channel) from the per-pixel median of the batch, i.e. what moves between
            frames (objects, arm) against the static tray and table -- needs batches of
            several frames from different episodes (a batch of one has no foreground);
            ``"edges"``: the Sobel gradient magnitude of the target, max over channels,
            divided by its per-image maximum. Small objects take a few dozen of the
            6912 outputs of a 48x48 image, so the plain NLL hardly notices them.
        recon_weight: weight of that term (>= 0; ignored with ``recon_weighting="none"``).
        recon_mask_key: the batch entry of a per-pixel weight that comes with each frame
            (None: off), e.g. ``"object_ids"`` of KukaGrasp frames collected with
            ``object_mask=True``: adds ``loss_mask_reconstruction = recon_mask_weight *
            sum(m * nll_elementwise)``, with ``m`` read by :func:`batch_pixel_weights`
            (``[*batch, H, W]`` or ``[*batch, 1 or C, H, W]``; integers and booleans are a
            mask, nonzero = 1; floats in [0, 1]). Independent of ``recon_weighting``, so the
            two terms add (e.g. edges for the arm, the mask for the objects). The entry
            missing from the batch, or of another shape, is an error naming the key.
        recon_mask_weight: weight of that term (> 0 needs ``recon_mask_key``; 0: off).
        recon_mask_dilate: grow that mask by this many pixels (an int >= 0; 0: as read),
            so it also covers the background ring around each object, its outline.

    Returns (``forward``):
        TensorDict with ``loss_reconstruction``, ``loss_kl`` (beta-weighted, with the free
        bits floor if any), ``loss_content`` (if enabled), ``loss_weighted_reconstruction``
        (with a ``recon_weighting``), ``loss_mask_reconstruction`` (with a
        ``recon_mask_key``) and diagnostics ``kl`` (unweighted, no floor), ``beta``,
        ``mse``, ``latent_scale`` (stochastic encoders), ``ssim`` (ssim content).

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "conv", "latent_dim": 8, "image_size": 32}
        >>> loss = VAELoss(build_encoder(cfg), build_decoder(cfg), beta={"kind": "linear",
        ...     "start": 0.0, "end": 1.0, "steps": 100})
        >>> out = loss(TensorDict({"pixels": torch.rand(4, 3, 32, 32)}, [4]))
        >>> total = sum(v for k, v in out.items() if k.startswith("loss_"))
        >>> total.backward(); _ = loss.step()
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys.

        Attributes:
            pixels: the observation to reconstruct (uint8 HWC or float CHW images in [0, 1],
                or vectors).
            loc: None (default: the loss encodes ``pixels`` itself) or the key of a posterior
                mean ``[*batch, d]`` already computed from ``pixels`` by this loss's encoder
                in the same graph, e.g. by a policy trunk that shares the encoder, so one
                forward serves both losses: the encoder's TensorDict view
                (:class:`~trl_staterep.modules.EncoderModule`) writes it at ``"latent"``
                and the scale at ``"latent_scale"``, so ``set_keys(loc="latent",
                scale="latent_scale")`` reads them as they are.
            scale: with ``loc``: the key of the posterior scale; needed for a stochastic
                encoder, None only for a deterministic one. The posterior meets the decoder
                in its weights' dtype (the view writes float32).
        """

        pixels: NestedKey = "pixels"
        loc: NestedKey | None = None
        scale: NestedKey | None = None

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        encoder: nn.Module,
        decoder: nn.Module,
        *,
        free_bits: float = 0.0,
        recon_weighting: str = "none",
        recon_weight: float = 0.0,
        recon_mask_key: NestedKey | None = None,
        recon_mask_weight: float = 0.0,
        recon_mask_dilate: int = 0,
        **kwargs: Any,
    ) -> None:
        super().__init__(encoder, decoder, **kwargs)
        for name, value in (
            ("free_bits", free_bits),
            ("recon_weight", recon_weight),
            ("recon_mask_weight", recon_mask_weight),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or value < 0
            ):
                raise ValueError(f"VAELoss: {name} must be a finite number >= 0, got {value!r}.")
        if recon_weighting not in RECON_WEIGHTINGS:
            raise ValueError(
                f"VAELoss: recon_weighting must be one of {list(RECON_WEIGHTINGS)}, got "
                f"{recon_weighting!r}."
            )
        if recon_mask_key is not None and not (
            isinstance(recon_mask_key, str)
            or (
                isinstance(recon_mask_key, tuple)
                and all(isinstance(k, str) for k in recon_mask_key)
            )
        ):
            raise ValueError(
                f"VAELoss: recon_mask_key must be a batch key (a str or a tuple of str), got "
                f"{recon_mask_key!r}."
            )
        if recon_mask_weight > 0 and recon_mask_key is None:
            raise ValueError(
                "VAELoss: recon_mask_weight > 0 needs recon_mask_key, the batch entry of the "
                "per-pixel weights (e.g. 'object_ids')."
            )
        if (
            isinstance(recon_mask_dilate, bool)
            or not isinstance(recon_mask_dilate, int)
            or recon_mask_dilate < 0
        ):
            raise ValueError(
                f"VAELoss: recon_mask_dilate must be an int >= 0 (pixels), got "
                f"{recon_mask_dilate!r}."
            )
        self.recon_mask_dilate = int(recon_mask_dilate)
        self.recon_mask_key = recon_mask_key
        self.recon_mask_weight = float(recon_mask_weight) if recon_mask_key is not None else 0.0
        self.free_bits = float(free_bits)
        self.recon_weighting = recon_weighting
        self.recon_weight = float(recon_weight) if recon_weighting != "none" else 0.0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        encoder = self._modules["encoder"]
        spec = getattr(encoder, "input_spec", None)
        x = self._read(tensordict, self.tensor_keys.pixels, spec, self._target_range())
        beta = self.beta
        event_ndim = self._event_ndim(encoder, x, tensordict.batch_dims, self.tensor_keys.pixels)
        posterior = self._read_posterior(tensordict, x.shape[: x.ndim - event_ndim])
        terms = self._vae_terms(x, event_ndim, beta, posterior)
        out = self._vae_output(terms, beta)
        # The options only add to the default path, so with them off the loss (and every
        # same-seed run) is exactly what it was.
        if self.free_bits > 0 and terms["scale"] is not None:
            kl_dims = _kl_per_dim(terms["loc"], terms["scale"])
            out["loss_kl"] = beta * self._reduce(kl_dims.clamp_min(self.free_bits).sum(-1))
        if self.recon_weight > 0:
            weighted = self._weighted_nll(terms["output"], x, event_ndim)
            out["loss_weighted_reconstruction"] = self.recon_weight * self._reduce(weighted)
        if self.recon_mask_weight > 0:
            out["loss_mask_reconstruction"] = self.recon_mask_weight * self._reduce(
                self._mask_nll(tensordict, terms["output"], x, event_ndim)
            )
        return TensorDict(out, batch_size=[])

    def _output_keys(self) -> list[str]:
        keys = self.tensor_keys
        scale = self._encoder_gives_scale() if keys.loc is None else keys.scale is not None
        losses, diagnostics = self._vae_output_keys(scale)
        if self.recon_weight > 0:
            losses.append("loss_weighted_reconstruction")
        if self.recon_mask_weight > 0:
            losses.append("loss_mask_reconstruction")
        return losses + diagnostics

    @property
    def in_keys(self) -> list[NestedKey]:
        # recon_mask_key is a constructor argument, not an accepted key, but forward reads it
        keys = super().in_keys
        if self.recon_mask_weight > 0 and self.recon_mask_key not in keys:
            keys.append(self.recon_mask_key)
        return keys

    def _mask_nll(self, tensordict, output, x, event_ndim: int) -> torch.Tensor:
        # recon_mask_key's term per image: the element-wise NLL on the batch's weights.
        key = self.recon_mask_key
        if event_ndim != 3:
            raise ValueError(
                f"VAELoss: recon_mask_key={key!r} needs images [*batch, C, H, W], got "
                f"{list(x.shape)}."
            )
        weights = tensordict.get(key, None)
        if weights is None:
            raise KeyError(
                f"VAELoss: recon_mask_key {key!r} is not in the batch (keys: "
                f"{sorted(map(str, tensordict.keys(True, True)))}); it must hold per-pixel "
                "weights [*batch, H, W] for the frames, e.g. KukaGrasp's 'object_ids' "
                "(KukaGraspEnv(object_mask=True))."
            )
        mask = batch_pixel_weights(
            weights.to(x.device), x, key, owner="VAELoss", dilate=self.recon_mask_dilate
        )
        nll = _elementwise_nll(self.likelihood, self._modules["recon"].variance, output, x)
        return (mask * nll).sum((-3, -2, -1))

    def _read_posterior(
        self, tensordict: TensorDictBase, batch: torch.Size
    ) -> tuple[torch.Tensor, torch.Tensor | None] | None:
        keys = self.tensor_keys
        if keys.loc is None:
            if keys.scale is not None:
                raise ValueError("VAELoss: set_keys(scale=...) needs set_keys(loc=...) too.")
            return None
        mods = self._modules
        if keys.scale is None and getattr(mods["encoder"], "stochastic", False):
            # Without the scale a Gaussian encoder's posterior reads as deterministic: beta > 0
            # failed saying the encoder was deterministic, beta = 0 decoded the mean unsampled.
            scale = _suffix(keys.loc, "_scale")
            raise ValueError(
                f"VAELoss: set_keys(loc={keys.loc!r}) reads the posterior of a stochastic "
                f"(Gaussian) encoder, but no scale key is set: add set_keys(scale={scale!r}) "
                f"(where the encoder's TensorDict view writes it), so the decoder sees a sample "
                f"and the KL has its scale; a deterministic posterior needs an encoder built "
                f"with stochastic=False."
            )
        # The view writes float32 latents (its specs' dtype); they meet the decoder in the
        # dtype of its weights, as _read gives the frames the encoder's.
        dtype = _weights_dtype(mods["decoder"]) or _weights_dtype(mods["encoder"])
        out = []
        for name, key in (("loc", keys.loc), ("scale", keys.scale)):
            if key is None:
                out.append(None)
                continue
            v = tensordict.get(key, None)
            if not isinstance(v, torch.Tensor) or not v.is_floating_point():
                raise KeyError(
                    f"VAELoss: the posterior {name} key {key!r} must hold a float tensor "
                    f"[*batch, latent_dim] (got {type(v).__name__ if v is None else v.dtype}); "
                    "it is set with set_keys(loc=..., scale=...)."
                )
            dim = getattr(mods["encoder"], "latent_dim", None)
            dim = dim if isinstance(dim, int) else None
            if v.shape[:-1] != batch or (dim is not None and v.shape[-1] != dim):
                raise ValueError(
                    f"VAELoss: posterior {name} {key!r} has shape {tuple(v.shape)}, expected "
                    f"[{', '.join(map(str, batch))}, {dim or 'latent_dim'}] to match "
                    f"{keys.pixels!r}" + (f" and the encoder's latent_dim {dim}." if dim else ".")
                )
            if self.validate_inputs:
                # the inputs' own check, for entries that skip the encoder: a NaN posterior
                # makes every loss term NaN, a scale <= 0 a NaN log-variance
                bad = ~torch.isfinite(v) if name == "loc" else ~(torch.isfinite(v) & (v > 0))
                if bool(bad.any()):
                    want = "finite" if name == "loc" else "finite and > 0"
                    raise ValueError(
                        f"VAELoss: posterior {name} {key!r} holds {int(bad.sum())} value(s) "
                        f"that are not {want} (validate_inputs=False skips this check)."
                    )
            out.append(v if dtype is None or v.dtype == dtype else v.to(dtype))
        if out[1] is not None and out[1].shape != out[0].shape:
            raise ValueError(
                f"VAELoss: posterior scale {keys.scale!r} has shape {tuple(out[1].shape)}, "
                f"loc {keys.loc!r} {tuple(out[0].shape)}; they must match."
            )
        return out[0], out[1]


#: The model-node options every VAE-family loss (``vae``, ``linearised``, ``vae_a``) takes.
VAE_OPTIONS = (
    "beta",
    "likelihood",
    "variance",
    "deterministic",
    "content_weight",
    "content",
    "validate_inputs",
    "reduction",
)


def _build_vae(req: LossRequest) -> VAELoss:
    loss = VAELoss(req.encoder, req.decoder, **req.options)
    loss.set_keys(pixels=req.frame_key)
    return loss


#: ``vae``'s own options beside :data:`VAE_OPTIONS` (the other VAE-family losses lack them).
VAE_LOSS_OPTIONS = (
    "free_bits",
    "recon_weighting",
    "recon_weight",
    "recon_mask_key",
    "recon_mask_weight",
    "recon_mask_dilate",
)

register_loss_family(
    "vae",
    _build_vae,
    options=(*VAE_OPTIONS, *VAE_LOSS_OPTIONS),
    data="frames",
    schema="trl_staterep.configs:VAEModel",
)
