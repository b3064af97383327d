"""Write-up 000's linearised VAE loss (Algorithm 1): encode, interpolate, decode, reconstruct."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.objectives.common import decode, encode
from trl_staterep.objectives.registry import LossRequest, register_loss_family
from trl_staterep.objectives.schedules import ScheduleLike
from trl_staterep.objectives.vae import RECON_WEIGHTINGS, VAE_OPTIONS, _VAEBase
from trl_staterep.planning.interpolation import METHODS, interpolate_at


class LinearisedVAELoss(_VAEBase):
    """Reconstruct intermediate frames from codes interpolated between a start and a goal.

    For a window of one expert trajectory: start frame ``s_i``, goal ``s_g``, ``N`` frames
    ``s_n`` in between with progress ``c_n = (t_n - t_i) / (t_g - t_i)``:
    ``z_i = enc(s_i)``, ``z_g = enc(s_g)``, ``z_n = lerp(z_i, z_g, c_n)`` (or slerp), and
    the loss is the reconstruction of every ``s_n`` from ``dec(z_n)`` - one term, which
    trains encoder and decoder jointly to make trajectories straight in latent space.

    Defaults follow Algorithm 1 exactly: only the intermediate frames are reconstructed
    (``include_endpoints=False``) and there is no KL term (``beta=0``). With a stochastic
    encoder the endpoint codes are reparameterised samples unless ``deterministic=True``;
    with ``beta=0`` their scale is unconstrained, so either pass ``deterministic=True`` or a
    small ``beta`` to keep a VAE's posterior meaningful. ``include_endpoints=True`` also
    reconstructs ``s_i`` and ``s_g`` from ``z_i`` and ``z_g`` (progress 0 and 1), in the same
    averaged term.

    Likelihood: fixed-variance Gaussian (variance 0.05) for state vectors, Bernoulli for
    images, plus the optional content term for images (the write-up needed one).

    Inputs (keys renameable with ``set_keys``): ``start`` and ``goal`` ``[B, *obs]``,
    ``intermediate`` ``[B, N, *obs]``, ``progress`` ``[B, N]`` in [0, 1], and an optional
    boolean ``mask`` ``[B, N]`` (False = padding frame, ignored).

    Args:
        encoder: a :class:`~trl_staterep.modules.StateEncoder` (or a plain module).
        decoder: a :class:`~trl_staterep.modules.StateDecoder` (or a plain module).
        method: ``"lerp"`` (the write-up's main method) or ``"slerp"``.
        include_endpoints: also reconstruct the start and goal frames.
        beta: KL weight on the endpoint encodings (number or schedule; default 0).
        likelihood: ``"gaussian"``, ``"bernoulli"`` or ``None`` (the decoder's output type).
        variance: the Gaussian's fixed variance.
        deterministic: interpolate the means instead of samples.
        content_weight: weight of the image content term (0: off).
        content: ``"ssim"`` or ``"features"``.
        feature_net: feature network for ``content="features"``.
        reduction: ``"mean"`` or ``"sum"`` over frames.
        validate_inputs: check inputs for NaN and range.
        recon_weighting: ``"none"`` (default), ``"foreground"`` or ``"edges"``, as in
            :class:`~trl_staterep.objectives.VAELoss`: adds ``loss_weighted_reconstruction =
            recon_weight * mean(sum(m * nll_elementwise))`` over the reconstructed frames, with
            ``m`` from :func:`~trl_staterep.objectives.vae.pixel_weights` on the targets
            (``"foreground"``: pixels that differ from the per-pixel median of all the batch's
            target frames, i.e. what moves). Images only.
        recon_weight: weight of that term (>= 0; ignored with ``recon_weighting="none"``).

    Returns (``forward``):
        ``loss_reconstruction`` (mean over all reconstructed frames), ``loss_kl``,
        ``loss_content`` (if enabled), ``loss_weighted_reconstruction`` (with a
        ``recon_weighting`` and ``recon_weight > 0``), and diagnostics ``mse_intermediate``,
        ``mse_endpoints`` (if included), ``kl``, ``beta``, ``latent_scale``.

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "mlp", "latent_dim": 6, "input_dim": 8}
        >>> loss = LinearisedVAELoss(build_encoder(cfg), build_decoder(cfg))
        >>> B, N = 4, 5
        >>> td = TensorDict({"start": torch.randn(B, 8), "goal": torch.randn(B, 8),
        ...     "intermediate": torch.randn(B, N, 8),
        ...     "progress": torch.linspace(0.1, 0.9, N).expand(B, N)}, [B])
        >>> loss(td)["loss_reconstruction"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys.

        Attributes:
            start: start frames ``[B, *obs]``.
            goal: goal frames ``[B, *obs]``.
            intermediate: frames between them ``[B, N, *obs]``.
            progress: their progress coefficients ``[B, N]`` in [0, 1].
            mask: optional validity of the intermediate frames ``[B, N]`` (bool).
        """

        start: NestedKey = "start"
        goal: NestedKey = "goal"
        intermediate: NestedKey = "intermediate"
        progress: NestedKey = "progress"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        encoder: nn.Module,
        decoder: nn.Module,
        *,
        method: str = "lerp",
        include_endpoints: bool = False,
        beta: ScheduleLike = 0.0,
        likelihood: str | None = None,
        variance: float = 0.05,
        deterministic: bool = False,
        content_weight: float = 0.0,
        content: str = "ssim",
        feature_net: nn.Module | None = None,
        reduction: str = "mean",
        validate_inputs: bool = True,
        recon_weighting: str = "none",
        recon_weight: float = 0.0,
    ) -> None:
        if (
            isinstance(recon_weight, bool)
            or not isinstance(recon_weight, (int, float))
            or not math.isfinite(recon_weight)
            or recon_weight < 0
        ):
            raise ValueError(
                f"LinearisedVAELoss: recon_weight must be a finite number >= 0, got {recon_weight!r}."
            )
        if recon_weighting not in RECON_WEIGHTINGS:
            raise ValueError(
                f"LinearisedVAELoss: recon_weighting must be one of {list(RECON_WEIGHTINGS)}, got "
                f"{recon_weighting!r}."
            )
        super().__init__(
            encoder,
            decoder,
            beta=beta,
            likelihood=likelihood,
            variance=variance,
            deterministic=deterministic,
            content_weight=content_weight,
            content=content,
            feature_net=feature_net,
            reduction=reduction,
            validate_inputs=validate_inputs,
        )
        if method not in METHODS:
            raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}.")
        self.method = method
        self.include_endpoints = bool(include_endpoints)
        self.recon_weighting = recon_weighting
        self.recon_weight = float(recon_weight) if recon_weighting != "none" else 0.0

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        return [k.start, k.goal, k.intermediate, k.progress]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        spec = getattr(self.encoder, "input_spec", None)
        rng = self._target_range()
        start = self._read(tensordict, keys.start, spec, rng)
        event_ndim = self._event_ndim(self.encoder, start)
        goal = self._read(tensordict, keys.goal, spec, rng)
        inter = self._read(tensordict, keys.intermediate, spec, rng)
        progress = self._read(tensordict, keys.progress, None, (0.0, 1.0))
        batch = start.shape[: start.ndim - event_ndim]
        obs = start.shape[start.ndim - event_ndim :]
        if goal.shape != start.shape:
            raise ValueError(
                f"LinearisedVAELoss: {keys.goal!r} shape {list(goal.shape)} must equal "
                f"{keys.start!r}'s {list(start.shape)}."
            )
        if (
            inter.ndim != start.ndim + 1
            or inter.shape[: len(batch)] != batch
            or inter.shape[len(batch) + 1 :] != obs
        ):
            raise ValueError(
                f"LinearisedVAELoss: {keys.intermediate!r} must have shape [{', '.join(map(str, batch))}, N, "
                f"{', '.join(map(str, obs))}], got {list(inter.shape)}."
            )
        n = inter.shape[len(batch)]
        if progress.shape != (*batch, n):
            raise ValueError(
                f"LinearisedVAELoss: {keys.progress!r} must have shape {[*batch, n]} (one coefficient per "
                f"intermediate frame), got {list(progress.shape)}."
            )
        mask = tensordict.get(keys.mask, None)
        weights = None
        if mask is not None:
            if mask.shape != progress.shape or mask.dtype != torch.bool:
                raise ValueError(
                    f"LinearisedVAELoss: {keys.mask!r} must be a bool tensor of shape {list(progress.shape)}, "
                    f"got {mask.dtype} {list(mask.shape)}."
                )
            weights = mask.to(inter.dtype)

        beta = self.beta
        # One encoder pass for both ends.
        loc, scale = encode(self.encoder, torch.stack([start, goal], 0), event_ndim)
        z = self._latent(loc, scale)
        z_i, z_g = z[0], z[1]
        z_n = interpolate_at(z_i.unsqueeze(-2), z_g.unsqueeze(-2), progress, self.method)
        codes, targets = z_n, inter
        if self.include_endpoints:
            codes = torch.cat([z_n, z_i.unsqueeze(-2), z_g.unsqueeze(-2)], -2)
            targets = torch.cat(
                [inter, start.unsqueeze(len(batch)), goal.unsqueeze(len(batch))], len(batch)
            )
            if weights is not None:
                weights = torch.cat(
                    [weights, torch.ones(*batch, 2, dtype=weights.dtype, device=weights.device)], -1
                )
        output = decode(self.decoder, codes)
        terms = self.recon(output, targets, event_ndim)
        kl = self._kl(loc, scale, beta)  # [2, *batch]

        out = {
            "loss_reconstruction": self._reduce(terms["nll"], weights),
            "loss_kl": beta * self._reduce(kl),
        }
        if self.recon.content_weight > 0:
            out["loss_content"] = self._reduce(terms["content"], weights)
        # Only added when on, so with the default the loss (and every same-seed run) is unchanged.
        if self.recon_weight > 0:
            weighted = self._weighted_nll(output, targets, event_ndim)
            out["loss_weighted_reconstruction"] = self.recon_weight * self._reduce(
                weighted, weights
            )
        mse = terms["mse"]
        mse_n = mse[..., :n]
        if mask is not None:
            out["mse_intermediate"] = (mse_n * mask).sum() / mask.sum().clamp_min(1)
        else:
            out["mse_intermediate"] = mse_n.mean()
        if self.include_endpoints:
            out["mse_endpoints"] = mse[..., n:].mean()
        out["kl"] = kl.detach().mean()
        out["beta"] = torch.tensor(beta, device=kl.device)
        if scale is not None:
            out["latent_scale"] = scale.detach().mean()
        return TensorDict(out, batch_size=[])


def _build_linearised(req: LossRequest) -> LinearisedVAELoss:
    return LinearisedVAELoss(req.encoder, req.decoder, **req.options)


register_loss_family(
    "linearised",
    _build_linearised,
    options=(*VAE_OPTIONS, "method", "include_endpoints", "recon_weighting", "recon_weight"),
    data="windows",
    schema="trl_staterep.configs:LinearisedModel",
)
