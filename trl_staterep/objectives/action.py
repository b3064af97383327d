"""VAE-A: beta-VAE plus write-up 002's action loss (eq. 3-4), and margin estimation."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from trl_staterep.modules.common import eval_mode
from trl_staterep.objectives.common import (
    RepresentationLoss,
    action_flags,
    encode,
    read_input,
)
from trl_staterep.objectives.registry import LossRequest, register_loss_family
from trl_staterep.objectives.schedules import ScheduleLike
from trl_staterep.objectives.vae import VAE_OPTIONS, _VAEBase

DISTANCES = ("l1", "l1_squared", "l2", "l2_squared")
ON = ("mean", "sample")


def latent_distance(z1: torch.Tensor, z2: torch.Tensor, distance: str = "l1") -> torch.Tensor:
    """Per-pair distance over the last dim: ``"l1"``, ``"l1_squared"``, ``"l2"`` or ``"l2_squared"``.

    Example:
        >>> latent_distance(torch.zeros(1, 2), torch.tensor([[3.0, 4.0]]), "l2")
        tensor([5.])
    """
    diff = z1 - z2
    if distance == "l1":
        return diff.abs().sum(-1)
    if distance == "l1_squared":
        return diff.abs().sum(-1) ** 2
    if distance == "l2":
        # Guarded sqrt: the gradient at d = 0 is 0 instead of NaN.
        sq = diff.pow(2).sum(-1)
        positive = sq > 0
        return torch.where(
            positive, torch.where(positive, sq, torch.ones_like(sq)).sqrt(), torch.zeros_like(sq)
        )
    if distance == "l2_squared":
        return diff.pow(2).sum(-1)
    raise ValueError(f"distance must be one of {list(DISTANCES)}, got {distance!r}.")


class ActionContrastiveLoss(_VAEBase):
    """VAE-A (write-up 002, eq. 3-4): ``1/2 (L_vae(x_i) + L_vae(x_j)) + gamma * L_action``.

    ``L_action = max(0, d_m - d(z_i, z_j))`` for action pairs (``a = 1``) and
    ``d(z_i, z_j)`` for no-action pairs (``a = 0``). Following the write-up, ``d`` is the
    L1 distance between the *means* (``distance="l1", on="mean"``); the follow-up code's
    squared L1 on sampled codes is ``distance="l1_squared", on="sample"``. The VAE part
    decodes reparameterised samples as :class:`~trl_staterep.objectives.VAELoss` does.

    Args:
        encoder: a :class:`~trl_staterep.modules.StateEncoder`.
        decoder: a :class:`~trl_staterep.modules.StateDecoder`.
        margin: ``d_m``, the minimum distance encouraged between action pairs. The write-up
            sets it to the mean action-pair distance of a trained beta-VAE: see
            :func:`estimate_margin`.
        gamma: action-loss weight, a number or schedule; write-up 002's is
            ``LinearSchedule(40, 100, steps=..., delay=50, before=0)`` over epochs.
        distance: ``"l1"``, ``"l1_squared"``, ``"l2"`` or ``"l2_squared"``.
        on: ``"mean"`` or ``"sample"``: which codes the distance is measured on.
        beta, likelihood, variance, deterministic, content_weight, content, feature_net,
            reduction, validate_inputs: as in :class:`~trl_staterep.objectives.VAELoss`.

    Returns (``forward``):
        ``loss_reconstruction`` and ``loss_kl`` (averaged over both images of each pair),
        ``loss_action`` (gamma-weighted), ``loss_content`` (if enabled); diagnostics
        ``distance_action`` / ``distance_no_action`` (mean distance per pair type, NaN if the
        batch has none), ``action_loss`` (unweighted), ``gamma``, ``margin``, ``kl``,
        ``beta``, ``mse``, ``latent_scale``.

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_decoder, build_encoder
        >>> cfg = {"family": "conv", "latent_dim": 12, "image_size": 32}
        >>> loss = ActionContrastiveLoss(build_encoder(cfg), build_decoder(cfg), margin=10.0, gamma=40.0)
        >>> td = TensorDict({"image1": torch.rand(4, 3, 32, 32), "image2": torch.rand(4, 3, 32, 32),
        ...     "action": torch.tensor([1, 0, 1, 0])}, [4])
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_action', 'loss_kl', 'loss_reconstruction']
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys.

        Attributes:
            image1: first observation of each pair.
            image2: second observation of each pair.
            action: 1 if an action separates the two, 0 if not.
        """

        image1: NestedKey = "image1"
        image2: NestedKey = "image2"
        action: NestedKey = "action"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        encoder: nn.Module,
        decoder: nn.Module,
        *,
        margin: float,
        gamma: ScheduleLike = 1.0,
        distance: str = "l1",
        on: str = "mean",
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
        if distance not in DISTANCES:
            raise ValueError(f"distance must be one of {list(DISTANCES)}, got {distance!r}.")
        if on not in ON:
            raise ValueError(f"on must be one of {list(ON)}, got {on!r}.")
        self.distance = distance
        self.on = on
        self.margin = margin
        self.gamma_schedule = self._make_schedule(gamma, "gamma")

    @property
    def margin(self) -> float:
        """``d_m``; assign a new value after :func:`estimate_margin`."""
        return self._margin

    @margin.setter
    def margin(self, value: float) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
            raise ValueError(
                f"margin (d_m) must be a number >= 0, got {value!r}; estimate it with estimate_margin()."
            )
        self._margin = float(value)

    @property
    def gamma(self) -> float:
        """The action-loss weight at the current ``global_step``."""
        return self._value(self.gamma_schedule, "gamma")

    def _output_keys(self) -> list[str]:
        losses, diagnostics = self._vae_output_keys(self._encoder_gives_scale())
        pairs = ["action_loss", "distance_action", "distance_no_action", "gamma", "margin"]
        return [*losses, "loss_action", *diagnostics, *pairs]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        spec = getattr(self.encoder, "input_spec", None)
        rng = self._target_range()
        x1 = self._read(tensordict, keys.image1, spec, rng)
        x2 = self._read(tensordict, keys.image2, spec, rng)
        if x1.shape != x2.shape:
            raise ValueError(
                f"ActionContrastiveLoss: {keys.image1!r} {list(x1.shape)} and {keys.image2!r} "
                f"{list(x2.shape)} differ in shape."
            )
        event_ndim = self._event_ndim(self.encoder, x1, tensordict.batch_dims, keys.image1)
        batch = x1.shape[: x1.ndim - event_ndim]
        a = self._read_action(tensordict, keys.action, batch)
        beta, gamma = self.beta, self.gamma

        # Both images in one pass; the mean over the 2B samples is 1/2 (L_vae(x_i) + L_vae(x_j)).
        terms = self._vae_terms(torch.stack([x1, x2], 0), event_ndim, beta)
        if self.reduction == "sum":
            # A sum over the 2B images would be 2 (L_vae(x_i) + L_vae(x_j)) per pair, twice
            # the VAE weight against gamma * L_action; the pair's half-sum keeps the loss's form.
            for name in ("nll", "kl", "content"):
                if name in terms:
                    terms[name] = 0.5 * (terms[name][0] + terms[name][1])
        codes = terms["loc"] if self.on == "mean" else terms["z"]
        d = latent_distance(codes[0], codes[1], self.distance)
        per_pair = a * torch.relu(self.margin - d) + (1 - a) * d
        out = self._vae_output(terms, beta)
        action_loss = self._reduce(per_pair)
        out["loss_action"] = gamma * action_loss
        out["action_loss"] = action_loss.detach()
        out.update(_pair_distances(d, a))
        out["gamma"] = torch.tensor(gamma, device=d.device)
        out["margin"] = torch.tensor(self.margin, device=d.device)
        return TensorDict(out, batch_size=[])


def _pair_distances(d: torch.Tensor, a: torch.Tensor) -> dict[str, torch.Tensor]:
    d = d.detach()
    n_act = a.sum()
    n_none = (1 - a).sum()
    nan = torch.full((), float("nan"), device=d.device)
    # torch.where instead of `if n > 0`: no device sync.
    return {
        "distance_action": torch.where(n_act > 0, (d * a).sum() / n_act.clamp_min(1), nan),
        "distance_no_action": torch.where(
            n_none > 0, (d * (1 - a)).sum() / n_none.clamp_min(1), nan
        ),
    }


@torch.no_grad()
def estimate_margin(
    encoder: nn.Module,
    pairs: TensorDictBase | Iterable[TensorDictBase],
    distance: str = "l1",
    keys: tuple[NestedKey, NestedKey, NestedKey] = ("image1", "image2", "action"),
    batch_size: int = 256,
) -> float:
    """``d_m`` as write-up 002 sets it: the mean action-pair distance under a reference encoder.

    Args:
        encoder: the reference model (e.g. a trained beta-VAE's encoder); its means are used,
            in eval mode (its mode is restored afterwards).
        pairs: a TensorDict of pairs (split into chunks of ``batch_size``) or an iterable of
            TensorDicts (a DataLoader, replay-buffer batches...).
        distance: as in :class:`ActionContrastiveLoss`.
        keys: names of the first image, second image and action entries.
        batch_size: chunk size when ``pairs`` is one TensorDict.

    Returns:
        The mean distance over action pairs (``a == 1``).

    Raises:
        KeyError, TypeError, ValueError: a missing key, or frames the losses would refuse
            (read as :class:`ContrastiveLoss` reads them: uint8 HWC or float CHW in
            ``[0, 1]`` of the encoder's ``input_spec``, no NaN/inf), each naming the key.
        ValueError: no action pair was seen, or the margin is not finite.

    Example:
        >>> from tensordict import TensorDict
        >>> from trl_staterep.modules import build_encoder
        >>> enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
        >>> td = TensorDict({"image1": torch.rand(8, 3), "image2": torch.rand(8, 3),
        ...     "action": torch.ones(8)}, [8])
        >>> estimate_margin(enc, td) > 0
        True
    """
    if distance not in DISTANCES:
        raise ValueError(f"distance must be one of {list(DISTANCES)}, got {distance!r}.")
    k1, k2, ka = keys
    if isinstance(pairs, TensorDictBase):
        if pairs.batch_dims == 0:
            raise ValueError("estimate_margin: pairs must have a batch dimension.")
        pairs = pairs.reshape(-1).split(batch_size)
    spec = getattr(encoder, "input_spec", None)
    total, count = 0.0, 0
    with eval_mode(encoder):
        for td in pairs:
            for k in (k1, k2, ka):
                if td.get(k, None) is None:
                    raise KeyError(
                        f"estimate_margin: key {k!r} not found in the pairs (keys: {list(td.keys())})."
                    )
            # The pairs are read as the losses read them (ContrastiveLoss's check): uint8 HWC
            # frames converted, float frames checked for layout, shape, range and NaN, both
            # in the encoder's dtype. Unchecked, 0-255 floats gave a margin ~150x too large.
            x1, x2 = (
                read_input(td, k, spec, owner="estimate_margin", encoder=encoder) for k in (k1, k2)
            )
            if x1.shape != x2.shape:
                raise ValueError(
                    f"estimate_margin: {k1!r} {list(x1.shape)} and {k2!r} {list(x2.shape)} "
                    f"differ in shape."
                )
            event_ndim = RepresentationLoss._event_ndim(encoder, x1, td.batch_dims, k1)
            loc1, _ = encode(encoder, x1, event_ndim)
            loc2, _ = encode(encoder, x2, event_ndim)
            # the loss's own reading of the flag: action ids or fractions are refused
            a = action_flags(td.get(ka), ka, loc1.shape[:-1], owner="estimate_margin").bool()
            d = latent_distance(loc1, loc2, distance)
            total += float(d[a].sum())
            count += int(a.sum())
    if count == 0:
        raise ValueError("estimate_margin: the pairs hold no action pair (action == 1).")
    margin = total / count
    if not math.isfinite(margin):
        raise ValueError(
            f"estimate_margin: the mean action-pair {distance} distance is {margin} (the "
            f"encoder gave non-finite codes); a margin must be a finite number >= 0."
        )
    return margin


def _build_vae_a(req: LossRequest) -> ActionContrastiveLoss:
    options = dict(req.options)
    margin = options.pop("margin", None)
    if margin is None or margin == "auto":
        if req.auto_margin is None:
            raise ValueError("vae_a: margin='auto' needs make_loss's reference-encoder estimate.")
        margin = req.auto_margin(options.get("distance", "l1"))
    elif isinstance(margin, str):
        raise ValueError(f"model.margin must be a number or 'auto', got {margin!r}.")
    return ActionContrastiveLoss(req.encoder, req.decoder, margin=float(margin), **options)


register_loss_family(
    "vae_a",
    _build_vae_a,
    options=(*VAE_OPTIONS, "margin", "gamma", "distance", "on"),
    data="pairs",
    schema="trl_staterep.configs:VAEAModel",
)
