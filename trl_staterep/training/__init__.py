"""Training of encoders: the loop, its data, and its pictures.

- :func:`train_encoder` - the checkpointed, resumable training loop for any representation
  loss (``VAELoss``, ``LinearisedVAELoss``, ``ActionContrastiveLoss``, ``ContrastiveLoss``).
- :func:`make_training_data` - builds (from our envs) or opens a dataset and serves
  loss-ready batches (:class:`FrameData`, :class:`WindowData`, :class:`PairData`).
- :func:`make_loss`, :func:`encoder_config`, :func:`make_optimizer` - from configs to modules.
- :mod:`trl_staterep.training.visuals` - reconstruction, interpolation and latent PNGs.
"""

from trl_staterep.training.datasets import (
    DATASETS,
    EncoderData,
    FrameData,
    PairData,
    WindowData,
    box_stacking_pairs,
    collect_frames,
    describe,
    make_training_data,
    point_mass_trajectories,
)
from trl_staterep.training.encoder import (
    TrainResult,
    encoder_config,
    find_checkpoints,
    make_loss,
    make_optimizer,
    train_encoder,
    train_step,
)

__all__ = [
    "DATASETS",
    "EncoderData",
    "FrameData",
    "PairData",
    "TrainResult",
    "WindowData",
    "box_stacking_pairs",
    "collect_frames",
    "describe",
    "encoder_config",
    "find_checkpoints",
    "make_loss",
    "make_optimizer",
    "make_training_data",
    "point_mass_trajectories",
    "train_encoder",
    "train_step",
]
