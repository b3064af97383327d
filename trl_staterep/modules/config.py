"""One configuration object for every encoder / decoder family.

A single flat dataclass keeps Hydra configs, checkpoints and error messages simple:
``EncoderConfig(family="conv", latent_dim=32, image_size=64)`` builds a convolutional
VAE encoder, and the same config builds its mirrored decoder.

The family-specific parts (defaults for the fields left at ``None``, accepted inputs, the
smallest image, extra checks) come from each family's entry in
:mod:`trl_staterep.modules.registry`; this module names no family. A new family adds no
field here: it reads the shared ones (``width``, ``depth``, ``activation``, ``norm``...).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from trl_staterep.modules.registry import (
    decoder_family_names,
    encoder_family,
    encoder_family_names,
    is_registered,
)

ACTIVATIONS = ("relu", "elu", "leaky_relu", "silu", "tanh")
NORMS = ("none", "batch")
SCALE_MAPPINGS = ("exp", "softplus")
OUTPUT_ACTIVATIONS = ("none", "relu", "tanh")
DECODER_OUTPUTS = ("logits", "mean")
POOLS = ("flatten", "avg", "ceil")


def __getattr__(name: str) -> Any:
    # FAMILIES / DECODER_FAMILIES stay importable, read from the registry when asked for.
    if name == "FAMILIES":
        return encoder_family_names()
    if name == "DECODER_FAMILIES":
        return decoder_family_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class EncoderConfig:
    """Architecture of an encoder (and of the decoder that mirrors it).

    Args:
        family: a registered family (:func:`~trl_staterep.modules.registry.
            encoder_family_names`): ``"conv"`` (strided convolutions), ``"resnet18"``
            (ResNet-18-style basic blocks), ``"siamese"`` (write-up 002's small contrastive
            net), ``"mlp"``, or one a module registered.
        latent_dim: size of the latent code.
        stochastic: ``True`` for a Gaussian latent head (mean and scale), ``False`` for a
            deterministic code. ``None``: deterministic for siamese, Gaussian otherwise.
        image_size: side of the square input image (image input). Any size from 32 to 256
            builds with every image family; ``conv`` also accepts smaller images. One
            caveat: ``resnet18`` at 32 (depth 4) ends in a 1x1 map, where batch norm in
            train mode cannot take a batch of one image (an error says so): train it on
            batches of >= 2, run single frames in eval mode (or ``freeze_batchnorm``), or
            use 33 and up (write-up 001: 48).
        channels: image channels.
        input_dim: length of the input vector (vector input, ``family="mlp"``).
        width: base width: channels of the first conv layer (conv: 32, resnet18: 64,
            siamese: 32) or hidden units (mlp: 256). ``None`` takes the family default.
        depth: conv: number of stride-2 layers (``None``: until the map is <= 4 pixels);
            resnet18: number of stages (4 = ResNet-18, 2 = write-up 002's "two layer deep
            ResNet"); mlp: number of hidden layers (2); siamese: ignored (always 2 convs).
        max_width: conv: cap on the channel count, which doubles per layer.
        blocks_per_stage: resnet18: basic blocks per stage (2 = ResNet-18).
        activation: hidden activation.
        norm: ``"batch"`` or ``"none"`` (default: batch for resnet18, none otherwise).
        pool: resnet18: ``"flatten"`` keeps the spatial map (write-up 001: ResNet-18
            without avgpool/fc, 512x2x2 = 2048 features on 48x48) or ``"avg"`` pools it;
            siamese: ``"flatten"`` (the write-up's ``MaxPool(7x7)``, which drops the map's
            last ``size mod 7`` rows and columns) or ``"ceil"`` (a last partial window: the
            whole image is seen). Other families ignore it.
        scale_mapping: Gaussian head: ``"exp"`` (scale = exp(log_var / 2), the write-ups'
            log-variance head) or ``"softplus"`` (scale = softplus(raw) + 1e-4).
        output_activation: deterministic head only: ``"none"``, ``"relu"`` (write-up 002's
            Siamese ``FC(12, relu)``) or ``"tanh"``. ``None``: relu for siamese, else none.
        normalize: deterministic head only: L2-normalise the code (the follow-up code's
            Siamese embedding).
        decoder_family: family of the decoder ``build_decoder`` makes (``None``: the same as
            ``family``; ``"conv"`` for siamese).
        decoder_width: decoder width (``None``: the encoder's width when the families match,
            else the decoder family's default).
        decoder_depth: decoder depth (same rule as ``decoder_width``).
        decoder_output: ``"logits"`` (Bernoulli likelihood; images default) or ``"mean"``
            (Gaussian likelihood; vectors default).

    Example:
        >>> cfg = EncoderConfig(family="conv", latent_dim=16, image_size=32)
        >>> cfg.input_spec()["shape"]
        [3, 32, 32]
        >>> EncoderConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    family: str = "conv"
    latent_dim: int = 32
    stochastic: bool | None = None
    image_size: int | None = None
    channels: int = 3
    input_dim: int | None = None
    width: int | None = None
    depth: int | None = None
    max_width: int = 256
    blocks_per_stage: int = 2
    activation: str = "relu"
    norm: str | None = None
    pool: str = "flatten"
    scale_mapping: str = "exp"
    output_activation: str | None = None
    normalize: bool = False
    decoder_family: str | None = None
    decoder_width: int | None = None
    decoder_depth: int | None = None
    decoder_output: str | None = None

    def __post_init__(self) -> None:
        if self.stochastic is None and is_registered(self.family):
            self.stochastic = encoder_family(self.family).stochastic
        self._validate()
        self._resolve()

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        def choice(name: str, allowed: tuple[str, ...], allow_none: bool = False) -> None:
            value = getattr(self, name)
            if value is None and allow_none:
                return
            if value not in allowed:
                raise ValueError(
                    f"EncoderConfig.{name} must be one of {list(allowed)}, got {value!r}."
                )

        def positive_int(name: str, allow_none: bool = False, minimum: int = 1) -> None:
            value = getattr(self, name)
            if value is None and allow_none:
                return
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(
                    f"EncoderConfig.{name} must be an int >= {minimum}, got {value!r}."
                )

        choice("family", encoder_family_names())
        fam = encoder_family(self.family)
        decoders = decoder_family_names()
        if fam.decoder is None and fam.default_decoder is None:
            decoders = (*decoders, self.family)  # an encoder-only family: build_decoder says so
        choice("activation", ACTIVATIONS)
        choice("norm", NORMS, allow_none=True)
        choice("pool", POOLS)
        choice("scale_mapping", SCALE_MAPPINGS)
        choice("output_activation", OUTPUT_ACTIVATIONS, allow_none=True)
        choice("decoder_family", decoders, allow_none=True)
        choice("decoder_output", DECODER_OUTPUTS, allow_none=True)
        positive_int("latent_dim")
        positive_int("channels")
        positive_int("width", allow_none=True)
        positive_int("depth", allow_none=True)
        positive_int("max_width")
        positive_int("blocks_per_stage")
        positive_int("decoder_width", allow_none=True)
        positive_int("decoder_depth", allow_none=True)
        positive_int("image_size", allow_none=True, minimum=8)
        positive_int("input_dim", allow_none=True)
        for name in ("stochastic", "normalize"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"EncoderConfig.{name} must be a bool, got {getattr(self, name)!r}."
                )
        if (self.image_size is None) == (self.input_dim is None):
            raise ValueError(
                "EncoderConfig needs exactly one input description: image_size (square image "
                f"side, with channels) or input_dim (vector length); got image_size="
                f"{self.image_size!r}, input_dim={self.input_dim!r}."
            )
        if self.input_dim is not None and "vector" not in fam.inputs:
            raise ValueError(
                f"EncoderConfig.family={self.family!r} needs image input (image_size); vector "
                f"input (input_dim) works with family={_vector_families()} only."
            )
        if self.image_size is not None and "image" not in fam.inputs:
            raise ValueError(
                f"EncoderConfig.family={self.family!r} needs vector input (input_dim), got "
                f"image_size={self.image_size!r}."
            )
        if self.image_size is not None and self.image_size < fam.min_image_size:
            raise ValueError(
                f"EncoderConfig.image_size={self.image_size} is too small for {self.family} "
                f"(needs >= {fam.min_image_size})."
            )
        if self.stochastic and (self.normalize or self.output_activation not in (None, "none")):
            raise ValueError(
                "EncoderConfig.normalize / output_activation apply to deterministic encoders only "
                "(stochastic=False); a Gaussian head's mean is unconstrained."
            )
        if (
            self.decoder_family is not None
            and self.input_dim is not None
            and "vector" not in encoder_family(self.decoder_family).inputs
        ):
            raise ValueError(
                f"EncoderConfig.decoder_family={self.decoder_family!r} needs image output; vector "
                f"input decodes with decoder_family={_vector_families(decoders=True)}."
            )
        if fam.validate is not None:
            fam.validate(self)

    def _resolve(self) -> None:
        # Fill family defaults (idempotent: only None fields change), so that a config and its
        # round-trip compare equal and a checkpoint records the sizes actually built.
        fam = encoder_family(self.family)
        if self.width is None:
            self.width = fam.width
        if self.depth is None:
            self.depth = fam.default_depth(self)
        if self.norm is None:
            self.norm = fam.norm
        if self.output_activation is None:
            self.output_activation = "none" if self.stochastic else fam.output_activation
        if fam.resolve is not None:
            fam.resolve(self)
        if self.decoder_family is None:
            self.decoder_family = fam.default_decoder or self.family
        if self.decoder_family == self.family:
            dec = fam
            dec_width, dec_depth = self.width, self.depth
        else:
            dec = encoder_family(self.decoder_family)
            dec_width, dec_depth = dec.width, dec.default_depth(self)
        if self.decoder_width is None:
            self.decoder_width = dec_width
        if self.decoder_depth is None:
            self.decoder_depth = dec_depth
        if self.decoder_output is None:
            self.decoder_output = "logits" if self.image_size is not None else "mean"

    # ------------------------------------------------------------------ conversions
    @property
    def is_image(self) -> bool:
        """Whether the input is an image (``image_size`` set) rather than a vector."""
        return self.image_size is not None

    def input_shape(self) -> list[int]:
        """Shape of one input sample: ``[C, H, W]`` or ``[D]``."""
        if self.is_image:
            return [self.channels, self.image_size, self.image_size]
        return [self.input_dim]

    def input_spec(self) -> dict[str, Any]:
        """The input an encoder built from this config expects (JSON-serialisable)."""
        if self.is_image:
            return {
                "kind": "image",
                "shape": self.input_shape(),
                "dtype": "float32",
                "value_range": [0.0, 1.0],
                "layout": "CHW",
            }
        return {
            "kind": "vector",
            "shape": self.input_shape(),
            "dtype": "float32",
            "value_range": None,
        }

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict of every public field (defaults resolved)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if not f.name.startswith("_")
        }

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | EncoderConfig) -> EncoderConfig:
        """Builds a config from a mapping (e.g. a Hydra ``DictConfig``), rejecting unknown keys.

        Raises:
            ValueError: an unknown key, naming it and the accepted ones.
        """
        if isinstance(cfg, EncoderConfig):
            return cfg
        if not isinstance(cfg, Mapping):
            # OmegaConf DictConfig is a Mapping; anything else is a usage error.
            raise TypeError(
                f"Encoder config must be a mapping or EncoderConfig, got {type(cfg).__name__}."
            )
        names = {f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(cfg) - names)
        if unknown:
            raise ValueError(
                f"Unknown encoder config field(s) {unknown}; accepted: {sorted(names)}."
            )
        return cls(**{k: cfg[k] for k in cfg})

    def diff(self, other: EncoderConfig | Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
        """Fields whose values differ: ``{name: (self_value, other_value)}``."""
        other = EncoderConfig.from_dict(other)
        mine, theirs = self.to_dict(), other.to_dict()
        return {k: (mine[k], theirs[k]) for k in mine if mine[k] != theirs[k]}


def _vector_families(decoders: bool = False) -> str:
    # "'mlp'" while mlp is the one vector family (the message as it always read), else a list.
    names = decoder_family_names() if decoders else encoder_family_names()
    found = [n for n in names if "vector" in encoder_family(n).inputs]
    return repr(found[0]) if len(found) == 1 else f"one of {found}"
