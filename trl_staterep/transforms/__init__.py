"""TorchRL transforms: encoders on env outputs and replay-buffer samples, latent rewards.

- :class:`EncoderTransform`: pixels (uint8 HWC or float CHW) or vectors -> ``latent``, on
  reset and step, frozen by default (with its own copy of the encoder), trainable on
  replay-buffer samples; it runs the encoder's one TensorDict view,
  :class:`~trl_staterep.modules.EncoderModule`.
- :class:`LatentDistanceReward`: dense reward from the latent distance to a goal
  observation, potential-based by default (``gamma=`` the agent's discount keeps the optimal
  policy), added to the env reward.
- :class:`Resize`: torchvision-free resize for uint8 HWC and float CHW images.
"""

from trl_staterep.transforms.encoder import EncoderTransform
from trl_staterep.transforms.image import Resize, image_event_shape, to_float_chw
from trl_staterep.transforms.latent_reward import LatentDistanceReward

__all__ = [
    "EncoderTransform",
    "LatentDistanceReward",
    "Resize",
    "image_event_shape",
    "to_float_chw",
]
