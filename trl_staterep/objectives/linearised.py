"""Write-up 000's linearised VAE loss (Algorithm 1): encode, interpolate, decode, reconstruct."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.modules.common import eval_mode
from trl_staterep.modules.inputs import to_float_chw
from trl_staterep.objectives.common import decode, encode
from trl_staterep.objectives.registry import LossRequest, register_loss_family
from trl_staterep.objectives.schedules import ScheduleLike
from trl_staterep.objectives.vae import RECON_WEIGHTINGS, VAE_OPTIONS, _VAEBase, pixel_weights
from trl_staterep.planning.interpolation import METHODS, lerp, slerp


def colour_key_weights(
    x: torch.Tensor, colours: Sequence[Sequence[float]], tolerance: float = 100.0
) -> torch.Tensor:
    """A weight in [0, 1] per element of images ``x`` ``[*batch, 3, H, W]``: closeness to key colours.

    ``max over colours of clip(1 - |rgb - colour| / tolerance, 0, 1)`` (RGB distance on the
    0-255 scale), the same for the three channels of a pixel, no gradient. With an env's
    known object colour (e.g. PointMassPush's gold ``MASS_COLOR``) it marks that object and
    its anti-aliased rim in the *target* frames, so a loss can weight one small object
    specifically rather than everything that moves (``pixel_weights(x, "foreground")``).

    Args:
        x: float images in [0, 1], channels third from last.
        colours: RGB triples on the 0-255 scale (at least one).
        tolerance: colour distance (0-255 scale) at which the weight reaches 0 (> 0).

    Returns:
        Weights of ``x``'s shape.

    Example:
        >>> x = torch.full((1, 3, 4, 4), 0.9)
        >>> x[0, :, 1, 1] = torch.tensor([218.0, 165.0, 32.0]) / 255  # one gold pixel
        >>> w = colour_key_weights(x, [(218, 165, 32)])
        >>> float(w[0, 0, 1, 1]), float(w.sum() / 3)
        (1.0, 1.0)
    """
    if x.ndim < 3 or x.shape[-3] != 3:
        raise ValueError(
            f"colour_key_weights: expected RGB images [*batch, 3, H, W], got {list(x.shape)}"
        )
    rgb = [tuple(float(v) for v in c) for c in colours]
    if not rgb or any(len(c) != 3 or not all(0.0 <= v <= 255.0 for v in c) for c in rgb):
        raise ValueError(
            f"colour_key_weights: colours must be a non-empty list of RGB triples in [0, 255], "
            f"got {colours!r}"
        )
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"colour_key_weights: tolerance must be a number > 0, got {tolerance!r}")
    x = x.detach() * 255.0
    w = torch.zeros_like(x[..., :1, :, :])
    for c in rgb:
        ref = torch.tensor(c, dtype=x.dtype, device=x.device).view(3, 1, 1)
        d = (x - ref).norm(dim=-3, keepdim=True)
        w = torch.maximum(w, (1.0 - d / float(tolerance)).clamp_min(0.0))
    return w.expand_as(x)


def _elementwise_nll(output: torch.Tensor, x: torch.Tensor, likelihood: str, variance: float):
    if likelihood == "bernoulli":
        return F.binary_cross_entropy_with_logits(output, x, reduction="none")
    return 0.5 * (x - output) ** 2 / variance


def _check_key_options(owner: str, key_colours, key_tolerance, key_weight) -> tuple:
    for name, value in (("key_weight", key_weight), ("key_tolerance", key_tolerance)):
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value < 0
            or (name == "key_tolerance" and value == 0)
        ):
            raise ValueError(
                f"{owner}: {name} must be a finite number {'> 0' if name == 'key_tolerance' else '>= 0'}, "
                f"got {value!r}."
            )
    colours = None
    if key_colours is not None:
        colours = [tuple(float(v) for v in c) for c in key_colours]
        if not colours or any(len(c) != 3 or not all(0 <= v <= 255 for v in c) for c in colours):
            raise ValueError(
                f"{owner}: key_colours must be a non-empty list of RGB triples in [0, 255], got "
                f"{key_colours!r}."
            )
    if key_weight > 0 and colours is None:
        raise ValueError(f"{owner}: key_weight > 0 needs key_colours (RGB triples, 0-255).")
    return colours, float(key_tolerance), float(key_weight) if colours is not None else 0.0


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
        endpoint_weight: with ``include_endpoints``, how many intermediate frames each
            reconstructed start / goal frame counts as in the averaged terms (default 1:
            every reconstructed frame alike). > 1 pushes the encoder to carry what a real
            frame shows, not only what the interpolation needs.
        key_colours: RGB triples (0-255) of objects to weight specifically, e.g. the env's
            known colour of a small object (PointMassPush's gold mass); None: off.
        key_tolerance: colour distance at which the key weight falls to 0 (see
            :func:`colour_key_weights`).
        interpolation_weight: weight of each intermediate frame in the averaged terms, a
            number or a schedule over ``global_step`` like ``beta`` (default 1: Algorithm 1).
            With ``include_endpoints``, a warm-up such as ``{"kind": "linear", "start": 0.0,
            "end": 1.0, "steps": 1500}`` trains an autoencoder of the start and goal frames
            first and brings the interpolation term in gradually. Values other than 1 need
            ``include_endpoints`` (at 0 nothing else would be reconstructed).
        key_weight: adds ``loss_key_reconstruction = key_weight * mean(sum(k * nll))`` with
            ``k = colour_key_weights(targets, key_colours, key_tolerance)`` over every
            reconstructed frame (>= 0; needs ``key_colours``). Images only.
        self_reconstruction_weight: > 0 adds an autoencoding term on every intermediate
            frame: each ``s_n`` is encoded itself (its posterior sample, the mean with
            ``deterministic=True``) and reconstructed from that code, ``loss_self_reconstruction
            = w * mean(nll(dec(enc(s_n)), s_n))`` over the valid frames, plus (with a
            ``recon_weighting``) ``loss_self_weighted_reconstruction = w * recon_weight *
            mean(sum(m * nll))`` with the same pixel weights ``m``. Algorithm 1 decodes an
            intermediate frame only from an interpolated code, so no frame is ever
            reconstructed from its own code; this term asks the code of every frame to carry
            what the frame shows (e.g. a small object's position). Default 0: off, the loss and
            every same-seed run unchanged. No KL term is added for these codes.
        interpolation_trains_decoder: False: the interpolated (and endpoint) reconstructions
            train the encoder only, the decoder's weights enter them detached, so the decoder
            learns only from the self-reconstruction term (real frames' own codes) and has no
            reason to draw the average of the frames a lerp code might stand for; needs
            ``self_reconstruction_weight > 0``. Default True (Algorithm 1).
        latent_interpolation_weight: > 0 adds ``loss_latent_interpolation = w * mean|z_n -
            enc(s_n)|^2 / mean|enc(s) - mean enc(s)|^2``: the lerp code of each valid
            intermediate frame against that frame's own code, over the codes' spread (so
            shrinking the latent does not lower it). Linearity asked for in latent space rather
            than through the decoder; with ``interpolation_weight=0`` (and
            ``include_endpoints``) it replaces Algorithm 1's decoded term. Needs
            ``self_reconstruction_weight > 0``. Default 0: off.
        freeze_encoder_after: from this ``global_step`` on, every code the loss computes is
            detached, so the encoder gets no gradient (an optimiser that skips parameters
            without a gradient, such as Adam after ``zero_grad(set_to_none=True)``, leaves it
            unchanged) and only the decoder trains: a decoder-only tail, e.g. after the
            interpolation term has been faded out with ``interpolation_weight``, for a decoder
            that learns to draw the frozen codes. Batch norm in the encoder still normalises
            with the batch. Default None: off.

    Returns (``forward``):
        ``loss_reconstruction`` (mean over all reconstructed frames), ``loss_kl``,
        ``loss_content`` (if enabled), ``loss_weighted_reconstruction`` (with a
        ``recon_weighting`` and ``recon_weight > 0``), ``loss_key_reconstruction`` (with
        ``key_weight > 0``), ``loss_self_reconstruction`` and
        ``loss_self_weighted_reconstruction`` (with ``self_reconstruction_weight > 0``; the
        second also needs a ``recon_weighting``), ``mse_self`` (then), and diagnostics ``mse_intermediate``,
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
        endpoint_weight: float = 1.0,
        key_colours: Sequence[Sequence[float]] | None = None,
        key_tolerance: float = 100.0,
        key_weight: float = 0.0,
        interpolation_weight: ScheduleLike = 1.0,
        self_reconstruction_weight: float = 0.0,
        interpolation_trains_decoder: bool = True,
        latent_interpolation_weight: float = 0.0,
        freeze_encoder_after: int | None = None,
    ) -> None:
        if freeze_encoder_after is not None and (
            isinstance(freeze_encoder_after, bool)
            or not isinstance(freeze_encoder_after, int)
            or freeze_encoder_after < 0
        ):
            raise ValueError(
                f"LinearisedVAELoss: freeze_encoder_after must be an int >= 0 (a global_step) or "
                f"None, got {freeze_encoder_after!r}."
            )
        if (
            isinstance(latent_interpolation_weight, bool)
            or not isinstance(latent_interpolation_weight, (int, float))
            or not math.isfinite(latent_interpolation_weight)
            or latent_interpolation_weight < 0
        ):
            raise ValueError(
                f"LinearisedVAELoss: latent_interpolation_weight must be a finite number >= 0, "
                f"got {latent_interpolation_weight!r}."
            )
        if latent_interpolation_weight > 0 and not self_reconstruction_weight > 0:
            raise ValueError(
                "LinearisedVAELoss: latent_interpolation_weight > 0 needs "
                "self_reconstruction_weight > 0 (it compares the lerp with the frames' own codes)."
            )
        if not isinstance(interpolation_trains_decoder, bool):
            raise ValueError(
                f"LinearisedVAELoss: interpolation_trains_decoder must be a bool, got "
                f"{interpolation_trains_decoder!r}."
            )
        if not interpolation_trains_decoder and not self_reconstruction_weight > 0:
            raise ValueError(
                "LinearisedVAELoss: interpolation_trains_decoder=False needs "
                "self_reconstruction_weight > 0 (else nothing trains the decoder)."
            )
        if (
            isinstance(self_reconstruction_weight, bool)
            or not isinstance(self_reconstruction_weight, (int, float))
            or not math.isfinite(self_reconstruction_weight)
            or self_reconstruction_weight < 0
        ):
            raise ValueError(
                f"LinearisedVAELoss: self_reconstruction_weight must be a finite number >= 0, got "
                f"{self_reconstruction_weight!r}."
            )
        if (
            isinstance(endpoint_weight, bool)
            or not isinstance(endpoint_weight, (int, float))
            or not math.isfinite(endpoint_weight)
            or endpoint_weight <= 0
        ):
            raise ValueError(
                f"LinearisedVAELoss: endpoint_weight must be a finite number > 0, got "
                f"{endpoint_weight!r}."
            )
        if endpoint_weight != 1 and not include_endpoints:
            raise ValueError(
                "LinearisedVAELoss: endpoint_weight != 1 needs include_endpoints=True (it weights "
                "the reconstructed start and goal frames)."
            )
        self_key = _check_key_options("LinearisedVAELoss", key_colours, key_tolerance, key_weight)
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
        self.endpoint_weight = float(endpoint_weight)
        # Only a non-default weight is evaluated per step, so the default path is unchanged.
        self._interp_default = (
            isinstance(interpolation_weight, (int, float))
            and not isinstance(interpolation_weight, bool)
            and float(interpolation_weight) == 1.0
        )
        self.interpolation_schedule = self._make_schedule(
            interpolation_weight, "interpolation_weight"
        )
        if not self._interp_default and not self.include_endpoints:
            raise ValueError(
                "LinearisedVAELoss: interpolation_weight other than 1 needs include_endpoints=True "
                "(the start and goal frames are then what else is reconstructed)."
            )
        self.key_colours, self.key_tolerance, self.key_weight = self_key
        self.self_reconstruction_weight = float(self_reconstruction_weight)
        self.interpolation_trains_decoder = interpolation_trains_decoder
        self.latent_interpolation_weight = float(latent_interpolation_weight)
        self.freeze_encoder_after = freeze_encoder_after

    def _encoder_frozen(self) -> bool:
        return self.freeze_encoder_after is not None and (
            self._global_step >= self.freeze_encoder_after
        )

    @property
    def in_keys(self) -> list[NestedKey]:
        # mask is optional but read when present: a batch cut to in_keys must keep it, or the
        # padding frames would count in the loss
        k = self.tensor_keys
        return [k.start, k.goal, k.intermediate, k.progress, k.mask]

    def _output_keys(self) -> list[str]:
        losses = ["loss_reconstruction", "loss_kl"]
        if self._modules["recon"].content_weight > 0:
            losses.append("loss_content")
        if self.recon_weight > 0:
            losses.append("loss_weighted_reconstruction")
        if self.key_weight > 0:
            losses.append("loss_key_reconstruction")
        diagnostics = ["mse_intermediate"] + (["mse_endpoints"] if self.include_endpoints else [])
        if self.self_reconstruction_weight > 0:
            losses.append("loss_self_reconstruction")
            if self.recon_weight > 0:
                losses.append("loss_self_weighted_reconstruction")
            if self.latent_interpolation_weight > 0:
                losses.append("loss_latent_interpolation")
            diagnostics.insert(0, "mse_self")
        diagnostics += ["kl", "beta"]
        if not self._interp_default:
            diagnostics.append("interpolation_weight")
        if self._encoder_gives_scale():
            diagnostics.append("latent_scale")
        return losses + diagnostics

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        spec = getattr(self.encoder, "input_spec", None)
        rng = self._target_range()
        start = self._read(tensordict, keys.start, spec, rng)
        event_ndim = self._event_ndim(self.encoder, start, tensordict.batch_dims, keys.start)
        goal = self._read(tensordict, keys.goal, spec, rng)
        inter = self._read(tensordict, keys.intermediate, spec, rng)
        progress = self._read(tensordict, keys.progress, None, (0.0, 1.0), image=False)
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
        if self._encoder_frozen():  # decoder-only tail: no gradient reaches the encoder
            loc = loc.detach()
            scale = None if scale is None else scale.detach()
        z = self._latent(loc, scale)
        z_i, z_g = z[0], z[1]
        # lerp / slerp themselves: the inputs were checked above (or validate_inputs=False
        # asked for no check), and interpolate_at's finiteness test would sync every step.
        interp = lerp if self.method == "lerp" else slerp
        z_n = interp(z_i.unsqueeze(-2), z_g.unsqueeze(-2), progress)
        codes, targets = z_n, inter
        if self.include_endpoints:
            codes = torch.cat([z_n, z_i.unsqueeze(-2), z_g.unsqueeze(-2)], -2)
            targets = torch.cat(
                [inter, start.unsqueeze(len(batch)), goal.unsqueeze(len(batch))], len(batch)
            )
            w_int = (
                1.0
                if self._interp_default
                else self._value(self.interpolation_schedule, "interpolation_weight")
            )
            if weights is not None or self.endpoint_weight != 1 or w_int != 1:
                if weights is None:
                    weights = torch.ones(*batch, n, dtype=inter.dtype, device=inter.device)
                weights = weights * w_int
                ends = torch.full(
                    (*batch, 2), self.endpoint_weight, dtype=weights.dtype, device=weights.device
                )
                weights = torch.cat([weights, ends], -1)
        decoder = self.decoder
        if not self.interpolation_trains_decoder:
            # The interpolation terms reach the encoder only: the decoder's weights enter
            # detached (batch norm still normalises with this batch), so the decoder learns
            # from the self-reconstruction term, i.e. from real frames' own codes, alone.
            params = {k: v.detach() for k, v in decoder.named_parameters()}
            module = decoder

            def decoder(z: torch.Tensor) -> torch.Tensor:
                return torch.func.functional_call(module, params, (z,))

        output = decode(decoder, codes)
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
            valid = None  # padding frames (mask False) stay out of the foreground's median
            if mask is not None:
                valid = mask
                if self.include_endpoints:
                    ends = torch.ones(*batch, 2, dtype=torch.bool, device=mask.device)
                    valid = torch.cat([mask, ends], -1)
            weighted = self._weighted_nll(output, targets, event_ndim, valid=valid)
            out["loss_weighted_reconstruction"] = self.recon_weight * self._reduce(
                weighted, weights
            )
        if self.key_weight > 0:
            if event_ndim != 3:
                raise ValueError(
                    f"LinearisedVAELoss: key_colours need images [*batch, 3, H, W], got "
                    f"{list(targets.shape)}."
                )
            k = colour_key_weights(targets, self.key_colours, self.key_tolerance)
            nll = _elementwise_nll(
                output, targets, self.likelihood, self._modules["recon"].variance
            )
            out["loss_key_reconstruction"] = self.key_weight * self._reduce(
                (k * nll).sum((-3, -2, -1)), weights
            )
        if self.self_reconstruction_weight > 0:
            out.update(self._self_reconstruction(inter, event_ndim, mask, z_n))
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
        if not self._interp_default:
            out["interpolation_weight"] = torch.tensor(
                self._value(self.interpolation_schedule, "interpolation_weight"), device=kl.device
            )
        if scale is not None:
            out["latent_scale"] = scale.detach().mean()
        return TensorDict(out, batch_size=[])

    def _self_reconstruction(
        self,
        inter: torch.Tensor,
        event_ndim: int,
        mask: torch.Tensor | None,
        z_lerp: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        # The autoencoding term of self_reconstruction_weight: every intermediate frame from
        # its own code (only the valid frames are encoded, so padding never enters batch norm).
        w = self.self_reconstruction_weight
        frames = inter[mask] if mask is not None else inter.reshape(-1, *inter.shape[-event_ndim:])
        if len(frames) == 0:
            zero = inter.sum() * 0.0
            out = {"loss_self_reconstruction": zero, "mse_self": zero.detach()}
            if self.recon_weight > 0:
                out["loss_self_weighted_reconstruction"] = zero
            if self.latent_interpolation_weight > 0:
                out["loss_latent_interpolation"] = zero
            return out
        loc, scale = encode(self.encoder, frames, event_ndim)
        if self._encoder_frozen():
            loc = loc.detach()
            scale = None if scale is None else scale.detach()
        output = decode(self.decoder, self._latent(loc, scale))
        terms = self.recon(output, frames, event_ndim)
        out = {
            "loss_self_reconstruction": w * self._reduce(terms["nll"]),
            "mse_self": terms["mse"].detach().mean(),
        }
        if self.recon_weight > 0:
            weighted = self._weighted_nll(output, frames, event_ndim)
            out["loss_self_weighted_reconstruction"] = (
                w * self.recon_weight * self._reduce(weighted)
            )
        if self.latent_interpolation_weight > 0:
            lerp = z_lerp[mask] if mask is not None else z_lerp.reshape(-1, z_lerp.shape[-1])
            # Scale-free: the squared gap over the codes' own spread (not detached), so
            # shrinking every code does not lower it.
            spread = (loc - loc.mean(0)).pow(2).sum(-1).mean().clamp_min(1e-8)
            gap = (lerp - loc).pow(2).sum(-1).mean()
            out["loss_latent_interpolation"] = self.latent_interpolation_weight * gap / spread
        return out


def _build_linearised(req: LossRequest) -> LinearisedVAELoss:
    return LinearisedVAELoss(req.encoder, req.decoder, **req.options)


register_loss_family(
    "linearised",
    _build_linearised,
    options=(
        *VAE_OPTIONS,
        "method",
        "include_endpoints",
        "recon_weighting",
        "recon_weight",
        "endpoint_weight",
        "key_colours",
        "key_tolerance",
        "key_weight",
        "interpolation_weight",
        "self_reconstruction_weight",
        "interpolation_trains_decoder",
        "latent_interpolation_weight",
        "freeze_encoder_after",
    ),
    data="windows",
    schema="trl_staterep.configs:LinearisedModel",
)


def warm_start_weights(
    encoder: nn.Module, decoder: nn.Module, source_encoder: nn.Module, source_decoder: nn.Module
) -> dict[str, int]:
    """Copy a trained autoencoder's weights into a same-architecture encoder and decoder.

    Every tensor of ``encoder`` / ``decoder``'s ``state_dict`` (batch-norm statistics
    included) is taken from the source module's tensor of the same name and shape. A
    deterministic encoder's head ``head.fc`` takes a stochastic source's mean head
    ``head.loc`` (its ``head.log_var`` is dropped), so a plain VAE (Gaussian head) can start
    a linearised model (``deterministic=True``, a plain head) from its posterior means. Used
    to warm-start a linearised image model from a plain VAE whose code carries a small object
    (issue 13 item 4).

    Args:
        encoder: the encoder to initialise (changed in place).
        decoder: the decoder to initialise (changed in place).
        source_encoder: the trained encoder (e.g. ``load_encoder(path)``).
        source_decoder: the trained decoder (e.g. ``load_decoder(path)``).

    Returns:
        ``{"encoder": tensors copied, "decoder": tensors copied}``.

    Raises:
        ValueError: a tensor of the target has no counterpart of the same shape in the source
            (another architecture).

    Example:
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "conv", "latent_dim": 4, "image_size": 16}
        >>> vae = build_encoder({**cfg, "stochastic": True}), build_decoder(cfg)
        >>> enc, dec = build_encoder({**cfg, "stochastic": False}), build_decoder(cfg)
        >>> n = warm_start_weights(enc, dec, *vae)
        >>> bool(torch.equal(enc.head.fc.weight, vae[0].head.loc.weight))
        True
    """

    def copy(target: nn.Module, source: nn.Module, what: str) -> int:
        src = source.state_dict()
        new = {}
        for name, value in target.state_dict().items():
            cand = src.get(name)
            if cand is None and name.startswith("head.fc."):
                cand = src.get("head.loc." + name[len("head.fc.") :])
            if cand is None or cand.shape != value.shape:
                raise ValueError(
                    f"warm_start_weights: the source {what} has no tensor {name!r} of shape "
                    f"{list(value.shape)} (got {None if cand is None else list(cand.shape)}); "
                    "the source must have the target's architecture (same family, width, depth, "
                    "latent size and norm)."
                )
            new[name] = cand.detach().clone()
        target.load_state_dict(new)
        return len(new)

    return {
        "encoder": copy(encoder, source_encoder, "encoder"),
        "decoder": copy(decoder, source_decoder, "decoder"),
    }


def fit_frame_decoder(
    encoder: nn.Module,
    decoder: nn.Module,
    frames: torch.Tensor,
    *,
    steps: int,
    batch_size: int = 128,
    lr: float = 1e-3,
    seed: int = 0,
    recon_weighting: str = "none",
    recon_weight: float = 0.0,
    key_colours: Sequence[Sequence[float]] | None = None,
    key_tolerance: float = 100.0,
    key_weight: float = 0.0,
    checkpoint: str | Path | None = None,
    checkpoint_every: int = 250,
    chunk: int = 512,
) -> dict[str, float]:
    """Fit a decoder to a frozen image encoder's codes of real frames (plain autoencoding).

    The encoder is not changed (it runs in eval mode under ``no_grad``; its codes of
    ``frames`` are computed once). The decoder, trained from its current weights, minimises
    the Bernoulli NLL of each frame from its own code, plus the optional foreground term of
    :class:`~trl_staterep.objectives.VAELoss` (``recon_weighting`` / ``recon_weight``) and the
    colour-key term of :class:`LinearisedVAELoss` (``key_*``). With a linearised encoder this
    gives a *frame decoder* for its latent: the interpolation term of Algorithm 1 trains the
    joint decoder towards the average of the frames a lerp code stands for (a smear where
    timings vary), this one only ever sees real frames' codes.

    Args:
        encoder: a frozen image encoder ``[N, 3, H, W] -> [N, d]`` (float in [0, 1]).
        decoder: a decoder ``[N, d] -> [N, 3, H, W]`` of logits, trained in place.
        frames: uint8 ``[M, H, W, 3]`` or float ``[M, 3, H, W]`` training frames.
        steps: optimiser steps to reach (>= 1).
        batch_size: frames per step.
        lr: Adam's learning rate.
        seed: seed of the batch draws.
        recon_weighting: ``"none"``, ``"foreground"`` or ``"edges"`` (``pixel_weights``).
        recon_weight: weight of that term (>= 0).
        key_colours: RGB triples (0-255) for the colour-key term, or None.
        key_tolerance: colour distance of the key weight's edge (0-255 scale).
        key_weight: weight of the colour-key term (>= 0; needs ``key_colours``).
        checkpoint: a file to save the decoder, the optimiser and the step to every
            ``checkpoint_every`` steps and at the end; an existing one is resumed from.
        checkpoint_every: steps between checkpoints.
        chunk: frames per encoder call.

    Returns:
        ``steps``, ``loss`` (the last step's total) and its terms, ``wall_time_s`` (this call),
        ``resumed_from`` (the step a checkpoint gave, else 0).

    Example:
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "conv", "latent_dim": 4, "image_size": 16}
        >>> enc, dec = build_encoder(cfg).eval(), build_decoder(cfg)
        >>> frames = torch.randint(0, 256, (20, 16, 16, 3), dtype=torch.uint8)
        >>> out = fit_frame_decoder(enc, dec, frames, steps=2, batch_size=4)
        >>> out["steps"]
        2
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"fit_frame_decoder: steps must be an int >= 1, got {steps!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"fit_frame_decoder: batch_size must be an int >= 1, got {batch_size!r}")
    if recon_weighting not in RECON_WEIGHTINGS:
        raise ValueError(
            f"fit_frame_decoder: recon_weighting must be one of {list(RECON_WEIGHTINGS)}, got "
            f"{recon_weighting!r}"
        )
    if not (
        isinstance(recon_weight, (int, float)) and math.isfinite(recon_weight) and recon_weight >= 0
    ):
        raise ValueError(
            f"fit_frame_decoder: recon_weight must be a number >= 0, got {recon_weight!r}"
        )
    colours, key_tolerance, key_weight = _check_key_options(
        "fit_frame_decoder", key_colours, key_tolerance, key_weight
    )
    if frames.ndim != 4 or len(frames) == 0:
        raise ValueError(
            f"fit_frame_decoder: frames must be [M, H, W, 3] uint8 or [M, 3, H, W] float, got "
            f"{list(frames.shape)}"
        )
    t0 = time.perf_counter()
    with eval_mode(encoder), torch.no_grad():
        codes = torch.cat(
            [
                encoder(to_float_chw(frames[i : i + chunk], key="frames"))
                for i in range(0, len(frames), chunk)
            ]
        )
    opt = torch.optim.Adam(decoder.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(int(seed))
    start = 0
    path = Path(checkpoint) if checkpoint is not None else None
    if path is not None and path.is_file():
        state = torch.load(path, map_location="cpu", weights_only=False)
        decoder.load_state_dict(state["decoder"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["generator"])
        start = int(state["step"])

    def save(step: int) -> None:
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(
            {
                "decoder": decoder.state_dict(),
                "optimizer": opt.state_dict(),
                "generator": gen.get_state(),
                "step": step,
            },
            tmp,
        )
        tmp.replace(path)

    decoder.train()
    terms: dict[str, float] = {}
    for step in range(start, steps):
        idx = torch.randint(len(frames), (batch_size,), generator=gen)
        x = to_float_chw(frames[idx], key="frames")
        logits = decoder(codes[idx])
        nll = F.binary_cross_entropy_with_logits(logits, x, reduction="none")
        parts = {"loss_reconstruction": nll.sum((-3, -2, -1)).mean()}
        if recon_weighting != "none" and recon_weight > 0:
            m = pixel_weights(x, recon_weighting)
            parts["loss_weighted_reconstruction"] = (
                recon_weight * (m * nll).sum((-3, -2, -1)).mean()
            )
        if key_weight > 0:
            k = colour_key_weights(x, colours, key_tolerance)
            parts["loss_key_reconstruction"] = key_weight * (k * nll).sum((-3, -2, -1)).mean()
        total = sum(parts.values())
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if (step + 1) % checkpoint_every == 0 or step + 1 == steps:
            terms = {k: float(v.detach()) for k, v in parts.items()}
            terms["loss"] = float(total.detach())
            save(step + 1)
    decoder.eval()
    return {"steps": steps, **terms, "wall_time_s": time.perf_counter() - t0, "resumed_from": start}
