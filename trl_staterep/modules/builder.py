"""``build_encoder`` / ``build_decoder``: any registered family from one config.

The trunk and the decoder come from the family's entry in
:mod:`trl_staterep.modules.registry` (each family file registers its own); the latent head
(:class:`GaussianHead` or :class:`DeterministicHead`) is the same for every family.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import nn

from trl_staterep.modules.config import EncoderConfig
from trl_staterep.modules.encoder import StateDecoder, StateEncoder
from trl_staterep.modules.gaussian import DeterministicHead, GaussianHead
from trl_staterep.modules.registry import decoder_family_names, encoder_family

ConfigLike = EncoderConfig | Mapping[str, Any]


def build_encoder(cfg: ConfigLike) -> StateEncoder:
    """Builds a :class:`StateEncoder` of any family from a config.

    Args:
        cfg: an :class:`EncoderConfig` or a mapping of its fields (a Hydra ``DictConfig``
            works); unknown fields raise ``ValueError``.

    Returns:
        The encoder; ``encoder.config`` holds the resolved config (family defaults filled
        in), ``encoder.input_spec`` what it expects.

    Example:
        >>> enc = build_encoder({"family": "resnet18", "latent_dim": 10, "image_size": 48})
        >>> enc.trunk.out_features, enc.stochastic
        (2048, True)
        >>> enc = build_encoder({"family": "mlp", "latent_dim": 5, "input_dim": 8, "stochastic": False})
    """
    cfg = EncoderConfig.from_dict(cfg)
    trunk = encoder_family(cfg.family).trunk(cfg)
    if cfg.stochastic:
        head: nn.Module = GaussianHead(trunk.out_features, cfg.latent_dim, cfg.scale_mapping)
    else:
        head = DeterministicHead(
            trunk.out_features, cfg.latent_dim, cfg.output_activation, cfg.normalize
        )
    return StateEncoder(trunk, head, cfg.to_dict(), cfg.input_spec())


def build_decoder(cfg: ConfigLike) -> StateDecoder:
    """Builds the decoder that mirrors the encoder of the same config.

    The decoder family is ``cfg.decoder_family`` (default: the encoder's; conv for
    siamese), sized by ``decoder_width`` / ``decoder_depth``; it outputs
    logits (``decoder_output="logits"``, images by default) or means (``"mean"``, vectors).

    Args:
        cfg: an :class:`EncoderConfig` or a mapping of its fields.

    Example:
        >>> import torch
        >>> dec = build_decoder({"family": "conv", "latent_dim": 8, "image_size": 48})
        >>> dec(torch.zeros(2, 8)).shape
        torch.Size([2, 3, 48, 48])
        >>> dec = build_decoder({"family": "mlp", "latent_dim": 4, "input_dim": 8})
        >>> dec.output_type
        'mean'
    """
    cfg = EncoderConfig.from_dict(cfg)
    family = encoder_family(cfg.decoder_family)
    if family.decoder is None:
        raise ValueError(
            f"EncoderConfig.decoder_family={cfg.decoder_family!r} has no decoder; set "
            f"decoder_family to one of {list(decoder_family_names())}."
        )
    net = family.decoder(cfg)
    return StateDecoder(net, cfg.to_dict(), cfg.input_spec(), cfg.decoder_output, cfg.latent_dim)
