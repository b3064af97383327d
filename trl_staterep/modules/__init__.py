"""Encoders and decoders as TensorDict modules, built from one config, saved as one checkpoint.

Families: ``conv`` (square images 32-256), ``resnet18`` (basic blocks, no torchvision),
``siamese`` (write-up 002's net), ``mlp`` (state vectors). Each family file registers itself
in :mod:`~trl_staterep.modules.registry` (:func:`register_encoder_family`); importing this
package imports them all. Adding a family is one module calling it (see the registry's
docstring); the builders and :class:`EncoderConfig` read the registry. Encoders take env frames (uint8
HWC) or float CHW images in ``[0, 1]`` and are TensorDict modules; :class:`EncoderModule` is
their one TensorDict view. :func:`build_encoder` and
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
from trl_staterep.modules.encoder import (
    EncoderModule,
    StateDecoder,
    StateEncoder,
    encode_posterior,
)
from trl_staterep.modules.gaussian import DeterministicHead, GaussianHead
from trl_staterep.modules.inputs import encoder_input, image_event_shape, to_float_chw
from trl_staterep.modules.mlp import MLPDecoder, MLPEncoder
from trl_staterep.modules.registry import (
    EncoderFamily,
    decoder_family_names,
    encoder_family,
    encoder_family_names,
    register_encoder_family,
    unregister_encoder_family,
)
from trl_staterep.modules.resnet import BasicBlock, ResNetDecoder, ResNetEncoder
from trl_staterep.modules.siamese import SiameseEncoder

__all__ = [
    "BasicBlock",
    "ConvDecoder",
    "ConvEncoder",
    "DeterministicHead",
    "EncoderConfig",
    "EncoderFamily",
    "EncoderModule",
    "GaussianHead",
    "MLPDecoder",
    "MLPEncoder",
    "ResNetDecoder",
    "ResNetEncoder",
    "SiameseEncoder",
    "StateDecoder",
    "StateEncoder",
    "build_decoder",
    "build_encoder",
    "decoder_family_names",
    "encode_posterior",
    "encoder_family",
    "encoder_family_names",
    "encoder_input",
    "image_event_shape",
    "load_decoder",
    "load_encoder",
    "read_checkpoint",
    "register_encoder_family",
    "save_encoder",
    "to_float_chw",
    "unregister_encoder_family",
]
