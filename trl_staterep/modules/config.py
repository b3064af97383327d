"""One configuration object for every encoder / decoder family.

A single flat dataclass keeps Hydra configs, checkpoints and error messages simple:
``EncoderConfig(family="conv", latent_dim=32, image_size=64)`` builds a convolutional
VAE encoder, and the same config builds its mirrored decoder.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from trl_staterep.modules.common import auto_conv_depth

FAMILIES = ("conv", "resnet18", "siamese", "mlp")
DECODER_FAMILIES = ("conv", "resnet18", "mlp")
ACTIVATIONS = ("relu", "elu", "leaky_relu", "silu", "tanh")
NORMS = ("none", "batch")
SCALE_MAPPINGS = ("exp", "softplus")
OUTPUT_ACTIVATIONS = ("none", "relu", "tanh")
DECODER_OUTPUTS = ("logits", "mean")
POOLS = ("flatten", "avg")

# Family defaults for the size fields left at None: (width, depth).
_DEFAULT_SIZES: dict[str, tuple[int, int | None]] = {
    "conv": (32, None),  # depth None: halve until the feature map is <= 4 pixels (auto_conv_depth)
    "resnet18": (64, 4),  # 4 stages of `blocks_per_stage` basic blocks: ResNet-18
    "siamese": (32, 2),  # the write-up's two 4x4 convolutions
    "mlp": (256, 2),
}
_DEFAULT_NORM = {"conv": "none", "resnet18": "batch", "siamese": "none", "mlp": "none"}


@dataclass
class EncoderConfig:
    """Architecture of an encoder (and of the decoder that mirrors it).

    Args:
        family: ``"conv"`` (strided convolutions), ``"resnet18"`` (ResNet-18-style basic
            blocks), ``"siamese"`` (write-up 002's small contrastive net) or ``"mlp"``.
        latent_dim: size of the latent code.
        stochastic: ``True`` for a Gaussian latent head (mean and scale), ``False`` for a
            deterministic code. ``None``: deterministic for siamese, Gaussian otherwise.
        image_size: side of the square input image (image input). Any size from 32 to 256
            is supported by every image family; ``conv`` also accepts smaller images.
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
        pool: resnet18 only: ``"flatten"`` keeps the spatial map (write-up 001: ResNet-18
            without avgpool/fc, 512x2x2 = 2048 features on 48x48) or ``"avg"`` pools it.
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
        if self.stochastic is None and self.family in FAMILIES:
            self.stochastic = self.family != "siamese"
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

        choice("family", FAMILIES)
        choice("activation", ACTIVATIONS)
        choice("norm", NORMS, allow_none=True)
        choice("pool", POOLS)
        choice("scale_mapping", SCALE_MAPPINGS)
        choice("output_activation", OUTPUT_ACTIVATIONS, allow_none=True)
        choice("decoder_family", DECODER_FAMILIES, allow_none=True)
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
        if self.input_dim is not None and self.family != "mlp":
            raise ValueError(
                f"EncoderConfig.family={self.family!r} needs image input (image_size); vector "
                "input (input_dim) works with family='mlp' only."
            )
        if self.family == "resnet18" and self.image_size is not None and self.image_size < 32:
            raise ValueError(
                f"EncoderConfig.image_size={self.image_size} is too small for resnet18 (needs >= 32)."
            )
        if self.family == "siamese" and self.image_size is not None and self.image_size < 32:
            raise ValueError(
                f"EncoderConfig.image_size={self.image_size} is too small for siamese (needs >= 32)."
            )
        if self.stochastic and (self.normalize or self.output_activation not in (None, "none")):
            raise ValueError(
                "EncoderConfig.normalize / output_activation apply to deterministic encoders only "
                "(stochastic=False); a Gaussian head's mean is unconstrained."
            )
        if (
            self.decoder_family is not None
            and self.input_dim is not None
            and self.decoder_family != "mlp"
        ):
            raise ValueError(
                f"EncoderConfig.decoder_family={self.decoder_family!r} needs image output; vector "
                "input decodes with decoder_family='mlp'."
            )

    def _resolve(self) -> None:
        # Fill family defaults (idempotent: only None fields change), so that a config and its
        # round-trip compare equal and a checkpoint records the sizes actually built.
        width, depth = _DEFAULT_SIZES[self.family]
        if self.width is None:
            self.width = width
        if self.depth is None:
            self.depth = auto_conv_depth(self.image_size) if self.family == "conv" else depth
        if self.family == "siamese":
            self.depth = 2
        if self.norm is None:
            self.norm = _DEFAULT_NORM[self.family]
        if self.output_activation is None:
            self.output_activation = (
                "relu" if (self.family == "siamese" and not self.stochastic) else "none"
            )
        if self.decoder_family is None:
            self.decoder_family = "conv" if self.family == "siamese" else self.family
            if self.input_dim is not None:
                self.decoder_family = "mlp"
        if self.decoder_width is None:
            self.decoder_width = (
                self.width
                if self.decoder_family == self.family
                else _DEFAULT_SIZES[self.decoder_family][0]
            )
        if self.decoder_depth is None:
            if self.decoder_family == self.family:
                self.decoder_depth = self.depth
            elif self.decoder_family == "conv":
                self.decoder_depth = auto_conv_depth(self.image_size)
            else:
                self.decoder_depth = _DEFAULT_SIZES[self.decoder_family][1]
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
