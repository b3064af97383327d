"""Shared machinery of the representation losses.

* :class:`RepresentationLoss` - the TorchRL ``LossModule`` base: a ``global_step`` that
  drives coefficient schedules (saved in ``state_dict``), ``set_keys`` validation, input
  checks that name the offending key, and encoding/decoding over any batch dims.
* :class:`ReconstructionTerm` - Bernoulli or fixed-variance Gaussian negative
  log-likelihood, plus the optional SSIM / feature content term.
* :func:`gaussian_kl` - closed-form KL(N(loc, scale^2) || N(0, I)).
* :func:`check_finite` (from :mod:`trl_staterep.validation`) - what a training loop calls on a loss output to stop on NaN/inf
  with a message naming the term, the step and the last good checkpoint.

Conventions shared by every loss: per-sample terms are *summed* over data dimensions
(pixels, state entries) and latent dimensions, then averaged over the batch
(``reduction="mean"``, or summed with ``"sum"``), so ``beta`` has its usual meaning
relative to a per-sample log-likelihood. Outputs are a TensorDict of scalars: ``loss_*``
entries (to be summed by the caller) and detached diagnostics without the prefix.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import LossModule
from torchrl.objectives import common as _torchrl_loss_common

from trl_staterep.modules.encoder import encode_posterior
from trl_staterep.modules.inputs import to_float_chw
from trl_staterep.modules.inputs import weights_dtype as _weights_dtype
from trl_staterep.objectives.schedules import ScheduleLike, make_schedule
from trl_staterep.objectives.ssim import RandomFeatureNet, feature_distance, ssim
from trl_staterep.validation import check_finite  # noqa: F401  (the one finiteness check, re-exported)

#: TorchRL's target-network check, a forward pre-hook on every ``LossModule`` (None if absent).
_TARGET_NET_PREHOOK = getattr(_torchrl_loss_common, "_updater_check_forward_prehook", None)

LIKELIHOODS = ("bernoulli", "gaussian")
CONTENTS = ("ssim", "features")
REDUCTIONS = ("mean", "sum")


def gaussian_kl(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``KL(N(loc, diag(scale^2)) || N(0, I))`` summed over the last dim.

    Example:
        >>> gaussian_kl(torch.zeros(2, 4), torch.ones(2, 4))
        tensor([0., 0.])
    """
    var = scale**2
    return 0.5 * (loc**2 + var - 1.0 - torch.log(var)).sum(-1)


def _key_name(key: NestedKey) -> str:
    return key if isinstance(key, str) else ".".join(key)


def _check_key_value(name: str, value: Any) -> None:
    ok = isinstance(value, str) or (
        isinstance(value, tuple) and len(value) > 0 and all(isinstance(v, str) for v in value)
    )
    if not ok:
        raise ValueError(
            f"set_keys({name}=...) needs a str or a tuple of str (a NestedKey), got {value!r}."
        )


def get_input(
    owner: str, td: TensorDictBase, key: NestedKey, expected: str, missing: str | None = None
) -> tuple[torch.Tensor, str]:
    """``td[key]`` and its printable name; a missing key or a non-tensor is an error
    naming ``owner`` and the key (``missing``: what the KeyError says after it; default:
    the keys there are and how to rename)."""
    x = td.get(key, None)
    name = _key_name(key)
    if x is None:
        if missing is None:
            missing = (
                f"not found in the input tensordict (keys: "
                f"{[_key_name(k) for k in td.keys(True, True)]}); rename with set_keys()."
            )
        raise KeyError(f"{owner}: key {name!r} {missing}")
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{owner}: {name!r} must be a tensor{expected}, got {type(x).__name__}.")
    return x, name


def read_input(
    td: TensorDictBase,
    key: NestedKey,
    spec: Mapping[str, Any] | None,
    *,
    owner: str,
    encoder: nn.Module | None,
    validate: bool = True,
    value_range: tuple[float, float] | None = None,
    image: bool | None = None,
) -> torch.Tensor:
    """``td[key]`` checked and converted as every loss reads its inputs (and
    :func:`~trl_staterep.objectives.estimate_margin` its pairs).

    uint8 frames go through the package's one conversion to float CHW; the result must be
    a float tensor of ``spec``'s event shape (when given), free of NaN/inf and within the
    value range (``value_range``, else ``spec``'s) when ``validate``; it comes back in the
    dtype of ``encoder``'s weights. Errors start with ``owner`` and name the key and the
    expected form.
    """
    # ``image=False`` marks a value input (a progress fraction), which must never meet
    # the uint8-frame conversion; by default a key without a spec may hold frames.
    is_image = (spec is None or spec.get("kind") == "image") if image is None else image
    expected = (
        "uint8 HWC [*batch, H, W, C] or float CHW [*batch, C, H, W] in [0, 1]"
        if (spec and spec.get("kind") == "image" and image is not False)
        else "a float tensor"
        + (
            ""
            if image is not False or value_range is None
            else f" in [{value_range[0]}, {value_range[1]}]"
        )
    )
    x, name = get_input(owner, td, key, f" ({expected})")
    if x.ndim and x.numel() == 0:
        # the batch mean of nothing: every loss term would be NaN, and the step with it.
        # Any empty axis, not only the first: 2 envs x 0 steps is [2, 0, ...].
        raise ValueError(
            f"{owner}: {name!r} holds an empty batch (shape "
            f"{list(x.shape)}); a loss needs at least one sample."
        )
    if x.dtype == torch.uint8 and is_image:
        # Env / collector frames: the package's one conversion (as EncoderTransform's).
        shape = None if spec is None else tuple(spec["shape"])
        try:
            x = to_float_chw(x, key=key, expected_shape=shape, check_range=False)
        except ValueError as err:
            raise ValueError(f"{owner}: {err}") from None
    if not x.is_floating_point():
        raise TypeError(f"{owner}: {name!r} must be {expected}, got dtype {x.dtype}.")
    if spec is not None:
        shape = tuple(spec["shape"])
        n = len(shape)
        if x.ndim < n + 1 or tuple(x.shape[x.ndim - n :]) != shape:
            raise ValueError(
                f"{owner}: {name!r} must have shape [batch, ..., "
                f"{', '.join(map(str, shape))}], got {list(x.shape)}."
            )
        if value_range is None and spec.get("value_range") is not None:
            value_range = tuple(spec["value_range"])
    if validate and x.numel():
        # One fused pass: min and max propagate NaN, so both are finite iff every value
        # is (the same test as ``isfinite(x).all()``), and they are the range check's too.
        lo_t, hi_t = torch.aminmax(x)
        if x.device.type == "cpu":
            lo, hi = lo_t.item(), hi_t.item()  # two reads, no kernel
        else:  # one device sync, not two
            lo, hi = torch.stack((lo_t, hi_t)).tolist()
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{owner}: {name!r} contains NaN or inf values.")
        if value_range is not None:
            if lo < value_range[0] - 1e-6 or hi > value_range[1] + 1e-6:
                hint = " (0-255 values? divide by 255)" if hi > 1.5 else ""
                raise ValueError(
                    f"{owner}: {name!r} must lie in [{value_range[0]}, {value_range[1]}], "
                    f"got values in [{lo:.4g}, {hi:.4g}]{hint}."
                )
    # float64 data (numpy's default) or float16 meets the encoder in the dtype of its
    # weights; a parameter-free encoder (nn.Identity) keeps the data's own precision.
    dtype = _weights_dtype(encoder)
    return x if dtype is None or x.dtype == dtype else x.to(dtype)


def action_flags(
    a: torch.Tensor,
    name: NestedKey,
    batch_shape: Sequence[int],
    *,
    owner: str,
    validate: bool = True,
) -> torch.Tensor:
    """A pair batch's action flags as float ``batch_shape``: 1 = an action separates the pair.

    The one reading of the flag, for the pair losses and :func:`estimate_margin`: a trailing
    dim of 1 is dropped, and (``validate``) anything but 0 / 1 is refused, naming ``name``: a
    TorchRL ``"action"`` entry that holds the env's action ids is not a flag.

    Example:
        >>> action_flags(torch.tensor([[1], [0]]), "action", (2,), owner="demo")
        tensor([1., 0.])
    """
    batch_shape = tuple(batch_shape)
    if a.shape != batch_shape and a.shape == (*batch_shape, 1):
        a = a.squeeze(-1)
    if a.shape != batch_shape:
        raise ValueError(
            f"{owner}: {name!r} must have shape {list(batch_shape)} (or with a trailing 1), "
            f"got {list(a.shape)}."
        )
    a = a.float()
    if validate and not bool(((a == 0) | (a == 1)).all()):
        raise ValueError(f"{owner}: {name!r} must hold 0 (no action) or 1 (action) only.")
    return a


class RepresentationLoss(LossModule):
    """Base class of the representation losses (a TorchRL ``LossModule``).

    Subclasses define a nested ``_AcceptedKeys`` dataclass and ``default_keys``; this base
    adds the global step for schedules, validation helpers and batch handling.

    ``LossModule.forward`` runs under ``set_exploration_type(self.deterministic_sampling_mode)``;
    here that mode is RANDOM, and the losses draw their samples themselves with the
    reparameterisation trick, so they sample whether or not the caller set a mode.
    """

    deterministic_sampling_mode = ExplorationType.RANDOM

    def __init__(self, *, reduction: str = "mean", validate_inputs: bool = True) -> None:
        super().__init__()
        if reduction not in REDUCTIONS:
            raise ValueError(f"reduction must be one of {list(REDUCTIONS)}, got {reduction!r}.")
        self.reduction = reduction
        self.validate_inputs = bool(validate_inputs)
        self._global_step = 0
        # TorchRL's forward pre-hook warns about target networks without an updater; these
        # losses have none (``_has_update_associated`` stays empty), so it can never fire,
        # and without it ``nn.Module.__call__`` takes its fast path (tens of us a step).
        for handle, hook in list(self._forward_pre_hooks.items()):
            if hook is _TARGET_NET_PREHOOK:
                del self._forward_pre_hooks[handle]

    # ---------------------------------------------------------------- step / schedules
    @property
    def global_step(self) -> int:
        """The step that schedules are evaluated at (saved in ``state_dict``)."""
        return self._global_step

    @global_step.setter
    def global_step(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"global_step must be an int >= 0, got {value!r}.")
        self._global_step = value

    def step(self, n: int = 1) -> int:
        """Advances ``global_step`` by ``n`` (per batch or per epoch: the loop decides)."""
        value = self._global_step + int(n)
        if value < 0:
            self.global_step = value  # the setter's error
        # Straight into __dict__: nn.Module.__setattr__ costs a few us a step.
        self.__dict__["_global_step"] = value
        return value

    def get_extra_state(self) -> dict[str, Any]:
        return {"global_step": self._global_step}

    def set_extra_state(self, state: Any) -> None:
        if isinstance(state, Mapping) and "global_step" in state:
            self.global_step = int(state["global_step"])

    def _make_schedule(self, spec: ScheduleLike, name: str) -> Callable[[int], float]:
        # Loss weights are never negative: a negative beta or gamma rewards the very term
        # it should penalise, and training runs silently the wrong way.
        try:
            return make_schedule(spec, name, minimum=0.0)
        except ValueError as err:
            raise ValueError(f"{type(self).__name__}: {err}") from None

    def _value(self, schedule: Callable[[int], float], name: str) -> float:
        value = float(schedule(self._global_step))
        if not math.isfinite(value) or value < 0:
            raise ValueError(
                f"{type(self).__name__}: {name} schedule gave {value} at step "
                f"{self._global_step}; {name} must be a finite number >= 0."
            )
        return value

    # ---------------------------------------------------------------- keys
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No value estimator: nothing to forward.
        pass

    def make_value_estimator(self, value_type: Any = None, **hyperparams: Any) -> None:
        """Refused: a representation loss has no value function (TorchRL's default raised
        ``NotImplementedError: Unknown value type None``)."""
        raise NotImplementedError(
            f"{type(self).__name__} is a representation loss: it has no value function, so "
            f"there is no value estimator to make; GAE / TD(lambda) belong to the RL loss "
            f"(e.g. ClipPPOLoss.make_value_estimator)."
        )

    def set_keys(self, **kwargs) -> None:
        """Renames input keys; unknown names or non-key values raise ``ValueError``."""
        accepted = list(type(self.tensor_keys).__dataclass_fields__)
        for name, value in kwargs.items():
            if name not in accepted:
                # TorchRL's own message lists the dataclass Field objects' reprs
                raise ValueError(
                    f"{type(self).__name__}.set_keys: {name} is not an accepted tensordict "
                    f"key. Accepted keys are: {', '.join(accepted)}."
                )
            if value is not None:
                _check_key_value(name, value)
        super().set_keys(**kwargs)

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [
            getattr(keys, f)
            for f in type(keys).__dataclass_fields__
            if getattr(keys, f) is not None
        ]

    # ---------------------------------------------------------------- outputs
    def _output_keys(self) -> list[str]:
        """The entries ``forward`` writes with this loss's settings: ``loss_*`` first."""
        raise NotImplementedError

    def _encoder_gives_scale(self) -> bool:
        # A StateEncoder says whether it is Gaussian; a module with its own encode() is
        # taken to return a scale, a plain tensor -> tensor module gives none.
        encoder = self._modules.get("encoder")
        return bool(getattr(encoder, "stochastic", hasattr(encoder, "encode")))

    @property
    def out_keys(self) -> list[NestedKey]:
        """The entries ``forward`` writes (TorchRL's ``LossModule`` contract).

        The ``loss_*`` terms, then the diagnostics, as the loss's settings make them (its
        "Returns"); ``select_out_keys(...)`` keeps some of them, ``reset_out_keys()`` all.

        Example:
            >>> from tensordict import TensorDict
            >>> from trl_staterep.modules import build_decoder, build_encoder
            >>> from trl_staterep.objectives import VAELoss
            >>> cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 3}
            >>> loss = VAELoss(build_encoder(cfg), build_decoder(cfg))
            >>> loss.out_keys
            ['loss_reconstruction', 'loss_kl', 'kl', 'beta', 'mse', 'latent_scale']
            >>> td = TensorDict({"pixels": torch.rand(4, 3)}, [4])
            >>> sorted(loss.select_out_keys("loss_kl")(td).keys())
            ['loss_kl']
        """
        selected = self.__dict__.get("_selected_out_keys")
        return self._output_keys() if selected is None else list(selected)

    @out_keys.setter
    def out_keys(self, values: list[NestedKey] | None) -> None:
        self.__dict__["_selected_out_keys"] = None if values is None else list(values)

    def reset_out_keys(self) -> RepresentationLoss:
        """Undoes ``select_out_keys``: every entry is written (and listed) again."""
        super().reset_out_keys()
        self.__dict__["_selected_out_keys"] = None
        return self

    # ---------------------------------------------------------------- inputs
    def _get_tensor(
        self, td: TensorDictBase, key: NestedKey, expected: str, missing: str | None = None
    ) -> tuple[torch.Tensor, str]:
        """``td[key]`` and its printable name (:func:`get_input` in this loss's name)."""
        return get_input(type(self).__name__, td, key, expected, missing)

    def _read(
        self,
        td: TensorDictBase,
        key: NestedKey,
        spec: Mapping[str, Any] | None,
        value_range: tuple[float, float] | None = None,
        image: bool | None = None,
    ) -> torch.Tensor:
        """``td[key]`` checked and converted for this loss's encoder (:func:`read_input`)."""
        return read_input(
            td,
            key,
            spec,
            owner=type(self).__name__,
            encoder=self._modules.get("encoder"),
            validate=self.validate_inputs,
            value_range=value_range,
            image=image,
        )

    def _read_action(
        self, td: TensorDictBase, key: NestedKey, batch_shape: torch.Size
    ) -> torch.Tensor:
        a, name = self._get_tensor(
            td, key, "", missing="(1 = an action separates the pair) not found."
        )
        return action_flags(
            a, name, batch_shape, owner=type(self).__name__, validate=self.validate_inputs
        )

    @staticmethod
    def _event_ndim(
        module: nn.Module, x: torch.Tensor, batch_ndim: int = 0, key: NestedKey | None = None
    ) -> int:
        """The number of trailing (per-sample) dims of ``x``.

        The encoder's ``input_spec`` says it when there is one; for a plain ``nn.Module``
        they are the dims after the tensordict's ``batch_ndim`` batch dims (one when the
        tensordict has none), so ``[T, B, ...]`` batches are folded into one encoder call
        (:func:`encode` -> :func:`~trl_staterep.modules.encode_posterior`, the fold
        :class:`~trl_staterep.modules.EncoderModule` and ``EncoderTransform`` use) and
        unfolded after it.
        """
        spec = getattr(module, "input_spec", None)
        if spec is not None:
            return len(spec["shape"])
        batch_ndim = max(int(batch_ndim), 1)
        if x.ndim <= batch_ndim:
            name = "the input" if key is None else repr(_key_name(key))
            raise ValueError(
                f"{name} has shape {list(x.shape)}, but the tensordict has {batch_ndim} batch "
                f"dim(s): it must be [*batch, *event] with at least one event dim (the encoder "
                f"has no input_spec to say how many)."
            )
        return x.ndim - batch_ndim

    def _reduce(
        self, per_sample: torch.Tensor, weights: torch.Tensor | None = None
    ) -> torch.Tensor:
        if weights is None:
            return per_sample.mean() if self.reduction == "mean" else per_sample.sum()
        total = (per_sample * weights).sum()
        return total / weights.sum().clamp_min(1e-12) if self.reduction == "mean" else total


def encode(
    encoder: nn.Module, x: torch.Tensor, event_ndim: int
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(loc, scale | None)`` for ``x`` of shape ``[*batch, *event]`` with any encoder.

    A :class:`~trl_staterep.modules.StateEncoder` (anything with ``encode``) gives both;
    a plain ``nn.Module`` (tensor -> tensor) is treated as deterministic. ``x`` is already
    checked (:meth:`RepresentationLoss._read`); the call is the encoder view's,
    :func:`~trl_staterep.modules.encode_posterior`.
    """
    return encode_posterior(encoder, x, event_ndim)


def decode(decoder: nn.Module, z: torch.Tensor) -> torch.Tensor:
    """Decodes ``[*batch, d]`` codes with any decoder that accepts ``[N, d]``."""
    if z.ndim == 2:  # already [N, d]: no reshape views (autograd nodes) to add
        return decoder(z)
    batch = z.shape[:-1]
    out = decoder(z.reshape(-1, z.shape[-1]))
    return out.reshape(*batch, *out.shape[1:])


class ReconstructionTerm(nn.Module):
    """Per-sample reconstruction loss: negative log-likelihood plus an optional content term.

    Args:
        likelihood: ``"bernoulli"`` (decoder outputs logits; targets in [0, 1]; binary
            cross-entropy summed over elements) or ``"gaussian"`` (decoder outputs means;
            fixed variance; the full NLL ``0.5 * sum((x - mu)^2 / var + log(2 pi var))``).
        variance: the Gaussian's fixed variance (write-up 000: 0.05 on states).
        content_weight: weight of the content term (0 disables it). The term is
            ``content_weight * D * (1 - SSIM)`` or ``content_weight * D * feature_distance``
            with ``D`` the number of elements per sample, so a weight of 1 puts it on the
            scale of the summed per-element NLL.
        content: ``"ssim"`` or ``"features"`` (images only).
        feature_net: network for ``"features"`` (default: a frozen
            :class:`~trl_staterep.objectives.ssim.RandomFeatureNet`).
        channels: image channels (for the default feature net).

    Example:
        >>> term = ReconstructionTerm("gaussian", variance=0.05)
        >>> out = term(torch.zeros(4, 8), torch.zeros(4, 8))
        >>> out["nll"].shape
        torch.Size([4])
    """

    def __init__(
        self,
        likelihood: str = "bernoulli",
        variance: float = 0.05,
        content_weight: float = 0.0,
        content: str = "ssim",
        feature_net: nn.Module | None = None,
        channels: int = 3,
    ) -> None:
        super().__init__()
        if likelihood not in LIKELIHOODS:
            raise ValueError(f"likelihood must be one of {list(LIKELIHOODS)}, got {likelihood!r}.")
        if content not in CONTENTS:
            raise ValueError(f"content must be one of {list(CONTENTS)}, got {content!r}.")
        if isinstance(variance, bool) or not isinstance(variance, (int, float)) or not variance > 0:
            raise ValueError(f"variance must be a number > 0, got {variance!r}.")
        if (
            isinstance(content_weight, bool)
            or not isinstance(content_weight, (int, float))
            or content_weight < 0
        ):
            raise ValueError(f"content_weight must be a number >= 0, got {content_weight!r}.")
        self.likelihood = likelihood
        self.variance = float(variance)
        self.content_weight = float(content_weight)
        self.content = content
        self.feature_net = None
        if self.content_weight > 0 and content == "features":
            self.feature_net = (
                feature_net if feature_net is not None else RandomFeatureNet(channels)
            )

    def data_mean(self, output: torch.Tensor) -> torch.Tensor:
        """The reconstruction in data space (``sigmoid`` of Bernoulli logits)."""
        return torch.sigmoid(output) if self.likelihood == "bernoulli" else output

    def forward(
        self, output: torch.Tensor, target: torch.Tensor, event_ndim: int | None = None
    ) -> dict[str, torch.Tensor]:
        """Per-sample terms for ``output``/``target`` of shape ``[*batch, *event]``.

        Returns:
            ``{"nll": [*batch], "content": [*batch] (0 when disabled), "mse": [*batch],
            "ssim": [*batch] (only for the ssim content term)}``.
        """
        return self.terms(output, target, event_ndim)

    def terms(
        self,
        output: torch.Tensor,
        target: torch.Tensor,
        event_ndim: int | None = None,
        *,
        zero_content: bool = True,
    ) -> dict[str, torch.Tensor]:
        """:meth:`forward` without the module call; ``zero_content=False`` leaves out the
        all-zero ``"content"`` entry of a disabled content term (the losses' per-step path:
        they read it only when ``content_weight > 0``)."""
        if output.shape != target.shape:
            raise ValueError(
                f"decoder output shape {list(output.shape)} does not match the target's {list(target.shape)}."
            )
        event_ndim = target.ndim - 1 if event_ndim is None else event_ndim
        dims = tuple(range(target.ndim - event_ndim, target.ndim))
        n_elem = math.prod(target.shape[target.ndim - event_ndim :])
        if self.likelihood == "bernoulli":
            nll = F.binary_cross_entropy_with_logits(output, target, reduction="none").sum(dims)
            if self.content_weight > 0:
                mean = torch.sigmoid(output)  # the content term needs its gradient
                mse = ((mean - target) ** 2).detach().mean(dims)
            else:
                with torch.no_grad():  # a diagnostic: no autograd graph to record
                    mse = ((torch.sigmoid(output) - target) ** 2).mean(dims)
        else:
            sq = (target - output) ** 2
            nll = 0.5 * (sq / self.variance + math.log(2 * math.pi * self.variance)).sum(dims)
            # The mean is ``output`` itself, and (t - o)^2 == (o - t)^2 bit for bit: reuse it.
            mean = output
            mse = sq.detach().mean(dims)
        out = {"nll": nll, "mse": mse}
        if self.content_weight <= 0:
            if zero_content:
                out["content"] = torch.zeros_like(nll)
            return out
        if event_ndim != 3:
            raise ValueError(
                f"content term {self.content!r} needs images [*batch, C, H, W], got {list(target.shape)}."
            )
        if self.content == "ssim":
            s = ssim(mean, target)
            content = self.content_weight * n_elem * (1.0 - s)
            out["ssim"] = s.detach()
        else:
            content = (
                self.content_weight * n_elem * feature_distance(self.feature_net, mean, target)
            )
        out["content"] = content
        return out


def likelihood_for(decoder: nn.Module, likelihood: str | None) -> str:
    """Resolves the likelihood from the decoder's ``output_type`` and checks they agree."""
    output_type = getattr(decoder, "output_type", None)
    if likelihood is None:
        if output_type is None:
            raise ValueError(
                "likelihood=None needs a decoder with output_type ('logits' or 'mean'); pass "
                "likelihood='bernoulli' or 'gaussian'."
            )
        return "bernoulli" if output_type == "logits" else "gaussian"
    if likelihood not in LIKELIHOODS:
        raise ValueError(
            f"likelihood must be one of {list(LIKELIHOODS)} or None, got {likelihood!r}."
        )
    expected = {"bernoulli": "logits", "gaussian": "mean"}[likelihood]
    if output_type is not None and output_type != expected:
        raise ValueError(
            f"likelihood={likelihood!r} needs a decoder that outputs {expected}, but this decoder "
            f"outputs {output_type} (set decoder_output={expected!r} in its config)."
        )
    return likelihood
