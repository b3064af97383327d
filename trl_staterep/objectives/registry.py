"""The loss-family registry: each loss file registers its name, options, data and builder.

:func:`~trl_staterep.training.make_loss` (a ``model`` config node -> a loss module),
:func:`~trl_staterep.training.make_training_data` (which batches a loss trains on) and
:func:`~trl_staterep.configs.register_configs` (the ``model`` group's Hydra schemas) read
this registry; none of them names a loss. ``import trl_staterep`` imports every built-in loss
file, so the registry is complete in spawned worker processes too.

To add a loss, write one file (say ``objectives/tiny.py``) with the ``LossModule`` (its
outputs' ``loss_*`` terms are summed by the training loop), one call at its bottom::

    register_loss_family(
        "tiny",
        build=lambda req: TinyLoss(req.encoder, req.decoder, **req.options),
        options=("weight",),
        data="frames",
    )

and one yaml ``recipes/configs/train_encoder/model/tiny.yaml`` holding ``loss: tiny`` and
its options (a ``schema=`` dataclass makes Hydra type-check them). ``tests/test_registry.py``
does exactly this.

Example:
    >>> import trl_staterep
    >>> loss_family_names()
    ('vae', 'vae_a', 'contrastive', 'linearised')
    >>> loss_family("vae_a").data, loss_family("contrastive").needs_decoder
    ('pairs', False)
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from tensordict import TensorDictBase
from torch import nn

__all__ = [
    "DATA_KINDS",
    "LossFamily",
    "LossRequest",
    "loss_family",
    "loss_family_names",
    "register_loss_family",
    "unregister_loss_family",
]

#: The batch kinds a loss can train on (``training.datasets``): single frames
#: (``FrameData``, also the frames of a pair dataset), trajectory windows (``WindowData``)
#: and observation pairs with their action labels (``PairData``).
DATA_KINDS = ("frames", "windows", "pairs")


@dataclass
class LossRequest:
    """What a loss family's ``build`` gets from :func:`~trl_staterep.training.make_loss`.

    Attributes:
        encoder: the encoder.
        decoder: the decoder (``None`` for families with ``needs_decoder=False``).
        options: the model node's options for this loss, plain Python values, ``None``
            values left out (``None`` means "the loss's default").
        model: the whole model node (for run-level keys such as ``margin_reference``).
        frame_key: the observation key of frame batches.
        margin_pairs: loss-ready pair batches (for estimating a margin), or ``None``.
        auto_margin: ``distance -> float``: write-up 002's d_m under the model's reference
            encoder, estimated on ``margin_pairs`` (raises a clear error when either is
            missing).
    """

    encoder: nn.Module
    decoder: nn.Module | None
    options: dict[str, Any]
    model: Mapping[str, Any] = field(default_factory=dict)
    frame_key: str = "pixels"
    margin_pairs: Iterable[TensorDictBase] | None = None
    auto_margin: Callable[[str], float] | None = None


@dataclass(frozen=True)
class LossFamily:
    """One registered loss family.

    Attributes:
        name: the ``model.loss`` value.
        build: ``LossRequest -> nn.Module``.
        options: the model-node keys this loss accepts (others raise).
        data: the batches it trains on, one of :data:`DATA_KINDS`.
        needs_decoder: whether ``make_loss`` must be given a decoder.
        schema: the ``model`` node's structured config: a dataclass, or a lazy
            ``"module:Name"`` reference (built-ins point into :mod:`trl_staterep.configs`);
            ``None``: no Hydra schema (the yaml is taken as written).
    """

    name: str
    build: Callable[[LossRequest], nn.Module]
    options: tuple[str, ...]
    data: str
    needs_decoder: bool = True
    schema: type | str | None = None

    def schema_class(self) -> type | None:
        """The schema dataclass (a ``"module:Name"`` reference is imported now)."""
        if isinstance(self.schema, str):
            module, _, name = self.schema.partition(":")
            return getattr(importlib.import_module(module), name)
        return self.schema


_LOSSES: dict[str, LossFamily] = {}


def register_loss_family(
    name: str,
    build: Callable[[LossRequest], nn.Module],
    *,
    options: Iterable[str],
    data: str,
    needs_decoder: bool = True,
    schema: type | str | None = None,
) -> LossFamily:
    """Registers a loss family under ``name`` (see the module docstring for a recipe).

    Args:
        name: the ``model.loss`` value.
        build: makes the loss module from a :class:`LossRequest`.
        options: the model-node keys it accepts.
        data: which batches it trains on: one of :data:`DATA_KINDS`.
        needs_decoder: whether it needs a decoder.
        schema: the ``model`` node's dataclass (or ``"module:Name"``), or ``None``.

    Returns:
        The registered :class:`LossFamily`.

    Raises:
        ValueError: ``name`` is taken by another loss (re-importing the same module
            re-registers it silently), or ``data`` is not a known batch kind.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"loss family name must be a non-empty string, got {name!r}.")
    if data not in DATA_KINDS:
        raise ValueError(
            f"loss family {name!r}: data must be one of {list(DATA_KINDS)}, got {data!r}."
        )
    old = _LOSSES.get(name)
    if old is not None and (old.build.__module__, old.build.__qualname__) != (
        build.__module__,
        build.__qualname__,
    ):
        raise ValueError(
            f"loss family {name!r} is already registered (by {old.build.__module__}); "
            "unregister_loss_family it first or pick another name."
        )
    family = LossFamily(name, build, tuple(options), data, bool(needs_decoder), schema)
    _LOSSES[name] = family
    return family


def unregister_loss_family(name: str) -> None:
    """Removes a registered loss family (tests and plugins clean up with it)."""
    loss_family(name)
    del _LOSSES[name]


def loss_family(name: str, owner: str = "model.loss") -> LossFamily:
    """The registered loss family ``name``.

    Raises:
        ValueError: an unknown name, listing the registered ones (sorted).
    """
    if not isinstance(name, str) or name not in _LOSSES:
        raise ValueError(f"{owner} must be one of {sorted(_LOSSES)}, got {name!r}.")
    return _LOSSES[name]


def loss_family_names() -> tuple[str, ...]:
    """Every registered loss family, in registration order."""
    return tuple(_LOSSES)
