"""Autoencoder / VAE / beta-VAE loss (write-ups 001 and 002)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.objectives.common import (
    ReconstructionTerm,
    RepresentationLoss,
    decode,
    encode,
    gaussian_kl,
    likelihood_for,
)
from trl_staterep.objectives.registry import LossRequest, register_loss_family
from trl_staterep.objectives.schedules import ScheduleLike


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
        return self.recon.likelihood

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
        loc, scale = encode(self.encoder, x, event_ndim) if posterior is None else posterior
        z = self._latent(loc, scale)
        terms = self.recon(decode(self.decoder, z), x, event_ndim)
        terms.update(loc=loc, scale=scale, z=z, kl=self._kl(loc, scale, beta))
        return terms

    def _vae_output(self, terms: dict[str, torch.Tensor], beta: float) -> dict[str, Any]:
        out: dict[str, Any] = {
            "loss_reconstruction": self._reduce(terms["nll"]),
            "loss_kl": beta * self._reduce(terms["kl"]),
        }
        if self.recon.content_weight > 0:
            out["loss_content"] = self._reduce(terms["content"])
        out["kl"] = terms["kl"].detach().mean()
        out["beta"] = torch.tensor(beta, device=terms["kl"].device)
        out["mse"] = terms["mse"].mean()
        if "ssim" in terms:
            out["ssim"] = terms["ssim"].mean()
        if terms["scale"] is not None:
            out["latent_scale"] = terms["scale"].detach().mean()
        return out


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

    Returns (``forward``):
        TensorDict with ``loss_reconstruction``, ``loss_kl`` (beta-weighted),
        ``loss_content`` (if enabled) and diagnostics ``kl`` (unweighted), ``beta``,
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
            scale: with ``loc``: the key of the posterior scale (None: a deterministic
                encoder).
        """

        pixels: NestedKey = "pixels"
        loc: NestedKey | None = None
        scale: NestedKey | None = None

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        spec = getattr(self.encoder, "input_spec", None)
        x = self._read(tensordict, self.tensor_keys.pixels, spec, self._target_range())
        beta = self.beta
        event_ndim = self._event_ndim(self.encoder, x)
        posterior = self._read_posterior(tensordict, x.shape[: x.ndim - event_ndim])
        terms = self._vae_terms(x, event_ndim, beta, posterior)
        return TensorDict(self._vae_output(terms, beta), batch_size=[])

    def _read_posterior(
        self, tensordict: TensorDictBase, batch: torch.Size
    ) -> tuple[torch.Tensor, torch.Tensor | None] | None:
        keys = self.tensor_keys
        if keys.loc is None:
            if keys.scale is not None:
                raise ValueError("VAELoss: set_keys(scale=...) needs set_keys(loc=...) too.")
            return None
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
            if v.shape[:-1] != batch:
                raise ValueError(
                    f"VAELoss: posterior {name} {key!r} has shape {tuple(v.shape)}, expected "
                    f"[{', '.join(map(str, batch))}, latent_dim] to match {keys.pixels!r}."
                )
            out.append(v)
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


register_loss_family(
    "vae", _build_vae, options=VAE_OPTIONS, data="frames", schema="trl_staterep.configs:VAEModel"
)
