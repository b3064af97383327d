"""Training of encoders: the loop, its data, and its pictures.

- :func:`train_encoder` - the checkpointed, resumable training loop for any representation
  loss (``VAELoss``, ``LinearisedVAELoss``, ``ActionContrastiveLoss``, ``ContrastiveLoss``).
- :func:`make_training_data` - builds (by :mod:`trl_staterep.data`'s collectors) or opens a
  dataset and serves loss-ready batches (:class:`FrameData`, :class:`WindowData`, :class:`PairData`);
  :class:`MixedData` serves several of them in each batch (multi-task training).
- :func:`make_loss`, :func:`encoder_config`, :func:`make_optimizer` - from configs to modules;
  :func:`check_optimizer` refuses a spec before anything runs, naming its config keys
  (Adam/AdamW of small models on CPU run flat: :class:`~trl_staterep.training.flat.FlatOptimizer`).
- :mod:`trl_staterep.training.visuals` - reconstruction, interpolation and latent PNGs.
"""

from trl_staterep.lazy import lazy_exports

# Every name loads on first use: ``trl_staterep.training.flat`` (the optimiser that
# ``rl.update`` builds for PPO) must not pull in the datasets, the losses and the planners
# (networkx, scipy) with this package, which cost a first ``train_ppo`` 0.6 s
# (``results/ppo_speed_session16.md``).
_LAZY = {
    **dict.fromkeys(
        [
            "DATASETS",
            "EncoderData",
            "FrameData",
            "PairData",
            "WindowData",
            "describe",
            "make_training_data",
        ],
        "trl_staterep.training.datasets",
    ),
    **dict.fromkeys(
        [
            "RESUME_NEUTRAL_KEYS",
            "TrainResult",
            "check_optimizer",
            "check_resume_config",
            "check_resume_run",
            "encoder_config",
            "find_checkpoints",
            "fit_objective_to_training",
            "make_loss",
            "make_optimizer",
            "train_encoder",
            "train_step",
            "training_units",
        ],
        "trl_staterep.training.encoder",
    ),
    "FlatOptimizer": "trl_staterep.training.flat",
    "MixedData": "trl_staterep.training.mixed",
}

__all__ = [
    "DATASETS",
    "EncoderData",
    "FlatOptimizer",
    "FrameData",
    "MixedData",
    "PairData",
    "RESUME_NEUTRAL_KEYS",
    "TrainResult",
    "WindowData",
    "box_stacking_pairs",
    "check_optimizer",
    "check_resume_config",
    "check_resume_run",
    "collect_frames",
    "describe",
    "encoder_config",
    "find_checkpoints",
    "fit_objective_to_training",
    "make_loss",
    "make_optimizer",
    "make_training_data",
    "point_mass_trajectories",
    "train_encoder",
    "train_step",
    "training_units",
]

# Collectors moved to trl_staterep.data; kept importable from here (loaded on first use).
_FROM_DATA = {
    "collect_frames": "trl_staterep.data.frames",
    "point_mass_trajectories": "trl_staterep.data.expert",
    "box_stacking_pairs": "trl_staterep.data.box_stacking",
}


__getattr__ = lazy_exports(__name__, {**_LAZY, **_FROM_DATA})
