"""The encoder-family registry: each family file registers itself, nothing else lists names.

:class:`~trl_staterep.modules.EncoderConfig` (defaults, checks) and
:func:`~trl_staterep.modules.build_encoder` / :func:`~trl_staterep.modules.build_decoder` read
this registry; they hold no family names. ``import trl_staterep`` imports every built-in
family module (``conv``, ``resnet18``, ``siamese``, ``mlp``), so the registry is complete in
spawned worker processes too.

To add a family, write one module (say ``modules/tiny.py``) with the trunk (``[N, *input]
-> [N, out_features]``, an ``out_features`` attribute), optionally a decoder (``[*batch,
latent_dim] -> [*batch, *input]``), and one call at its bottom::

    register_encoder_family(
        "tiny",
        trunk=lambda cfg: TinyTrunk(cfg.input_shape(), cfg.width),
        decoder=lambda cfg: TinyDecoder(cfg.latent_dim, cfg.input_shape(), cfg.decoder_width),
        width=16, depth=1,
    )

import it from ``modules/__init__.py`` (built-ins) or from wherever it is used (a test, a
plugin), then ``build_encoder({"family": "tiny", ...})`` works, and a recipe's
``model.encoder.family=tiny`` too. ``tests/test_registry.py`` does exactly this.

Example:
    >>> import trl_staterep
    >>> encoder_family_names()
    ('conv', 'mlp', 'resnet18', 'siamese')
    >>> encoder_family("resnet18").norm, decoder_family_names()
    ('batch', ('conv', 'mlp', 'resnet18'))
    >>> encoder_family("gan")
    Traceback (most recent call last):
    ...
    ValueError: EncoderConfig.family must be one of ['conv', 'mlp', 'resnet18', 'siamese'], got 'gan'.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from torch import nn

if TYPE_CHECKING:  # the config module reads this registry: no import cycle at run time
    from trl_staterep.modules.config import EncoderConfig

__all__ = [
    "EncoderFamily",
    "decoder_family_names",
    "encoder_family",
    "encoder_family_names",
    "register_encoder_family",
    "unregister_encoder_family",
]

INPUT_KINDS = ("image", "vector")


@dataclass(frozen=True)
class EncoderFamily:
    """What the builders and the config need to know about one encoder family.

    Attributes:
        name: the ``EncoderConfig.family`` value.
        trunk: ``cfg -> nn.Module``, the feature trunk (with ``out_features``) for a resolved
            config; the latent head goes on top.
        decoder: ``cfg -> nn.Module``, the decoder for a resolved config (sized by
            ``cfg.decoder_width`` / ``cfg.decoder_depth``); ``None``: the family has no
            decoder of its own (``decoder_family`` defaults to ``default_decoder``).
        width: default ``width``.
        depth: default ``depth``: an int, or ``cfg -> int`` (conv: from ``image_size``).
        norm: default ``norm``.
        stochastic: default ``stochastic``.
        output_activation: default output activation of a deterministic head.
        default_decoder: default ``decoder_family`` (``None``: this family).
        inputs: accepted inputs, ``"image"`` and/or ``"vector"``.
        min_image_size: smallest image side the trunk takes.
        resolve: ``cfg -> None``, run after the defaults are filled (e.g. a fixed depth).
        validate: ``cfg -> None``, extra checks raising ``ValueError``.
    """

    name: str
    trunk: Callable[[EncoderConfig], nn.Module]
    decoder: Callable[[EncoderConfig], nn.Module] | None = None
    width: int = 32
    depth: int | Callable[[EncoderConfig], int] = 2
    norm: str = "none"
    stochastic: bool = True
    output_activation: str = "none"
    default_decoder: str | None = None
    inputs: tuple[str, ...] = ("image",)
    min_image_size: int = 8
    resolve: Callable[[EncoderConfig], None] | None = None
    validate: Callable[[EncoderConfig], None] | None = None

    def default_depth(self, cfg: EncoderConfig) -> int:
        """The depth this family takes when ``depth`` is left at ``None``."""
        return self.depth(cfg) if callable(self.depth) else self.depth


_FAMILIES: dict[str, EncoderFamily] = {}


def register_encoder_family(
    name: str,
    trunk: Callable[[EncoderConfig], nn.Module],
    decoder: Callable[[EncoderConfig], nn.Module] | None = None,
    **defaults: object,
) -> EncoderFamily:
    """Registers an encoder family under ``name`` (see the module docstring for a recipe).

    Args:
        name: the ``family`` value configs use.
        trunk: builds the trunk from a resolved :class:`EncoderConfig`.
        decoder: builds the decoder from a resolved config (``None``: no own decoder).
        **defaults: any other :class:`EncoderFamily` field (``width``, ``depth``, ``norm``,
            ``stochastic``, ``inputs``, ``validate``...).

    Returns:
        The registered :class:`EncoderFamily`.

    Raises:
        ValueError: ``name`` is taken by another family (re-importing the same module
            re-registers it silently), or a field is malformed.
    """
    if not isinstance(name, str) or not name or name == "auto":
        raise ValueError(
            f"encoder family name must be a non-empty string other than 'auto', got {name!r}."
        )
    family = EncoderFamily(name, trunk, decoder, **defaults)  # type: ignore[arg-type]
    bad = [k for k in family.inputs if k not in INPUT_KINDS]
    if not family.inputs or bad:
        raise ValueError(
            f"encoder family {name!r}: inputs must be a non-empty subset of {list(INPUT_KINDS)}, "
            f"got {family.inputs!r}."
        )
    old = _FAMILIES.get(name)
    if old is not None and not _same_origin(old.trunk, trunk):
        raise ValueError(
            f"encoder family {name!r} is already registered (by {old.trunk.__module__}); "
            "unregister_encoder_family it first or pick another name."
        )
    _FAMILIES[name] = family
    return family


def _same_origin(a: Callable, b: Callable) -> bool:
    return (a.__module__, a.__qualname__) == (b.__module__, b.__qualname__)


def unregister_encoder_family(name: str) -> None:
    """Removes a registered family (tests and plugins clean up with it)."""
    encoder_family(name)
    del _FAMILIES[name]


def encoder_family(name: str) -> EncoderFamily:
    """The registered family ``name``.

    Raises:
        ValueError: an unknown name, listing the registered ones.
    """
    if name not in _FAMILIES:
        raise ValueError(f"EncoderConfig.family must be one of {list(_FAMILIES)}, got {name!r}.")
    return _FAMILIES[name]


def encoder_family_names() -> tuple[str, ...]:
    """Every registered family, in registration order."""
    return tuple(_FAMILIES)


def decoder_family_names() -> tuple[str, ...]:
    """The registered families that have a decoder (valid ``decoder_family`` values)."""
    return tuple(n for n, f in _FAMILIES.items() if f.decoder is not None)


def is_registered(name: object) -> bool:
    """Whether ``name`` is a registered family (any object: no error for unhashables)."""
    return isinstance(name, str) and name in _FAMILIES
