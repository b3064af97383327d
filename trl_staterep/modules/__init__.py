"""Encoders and decoders as TensorDict modules, built from one config, saved as one checkpoint.

Families: ``conv`` (square images 32-256), ``resnet18`` (basic blocks, no torchvision),
``siamese`` (write-up 002's net), ``mlp`` (state vectors). :func:`build_encoder` and
:func:`build_decoder` take an :class:`EncoderConfig`; :func:`save_encoder` /
:func:`load_encoder` keep weights, config and input spec together.
"""

from trl_staterep.modules.builder import build_decoder, build_encoder
from trl_staterep.modules.checkpoint import (
    load_decoder,
    load_encoder,
    read_checkpoint,
    save_encoder,
)
from trl_staterep.modules.config import EncoderConfig
from trl_staterep.modules.conv import ConvDecoder, ConvEncoder
from trl_staterep.modules.encoder import LatentModule, StateDecoder, StateEncoder, check_input
from trl_staterep.modules.gaussian import DeterministicHead, GaussianHead
from trl_staterep.modules.mlp import MLPDecoder, MLPEncoder
from trl_staterep.modules.resnet import BasicBlock, ResNetDecoder, ResNetEncoder
from trl_staterep.modules.siamese import SiameseEncoder

__all__ = [
    "BasicBlock",
    "ConvDecoder",
    "ConvEncoder",
    "DeterministicHead",
    "EncoderConfig",
    "GaussianHead",
    "LatentModule",
    "MLPDecoder",
    "MLPEncoder",
    "ResNetDecoder",
    "ResNetEncoder",
    "SiameseEncoder",
    "StateDecoder",
    "StateEncoder",
    "build_decoder",
    "build_encoder",
    "check_input",
    "load_decoder",
    "load_encoder",
    "read_checkpoint",
    "save_encoder",
]
