"""Compatibility module: PPO now lives in one module per concept.

- :mod:`trl_staterep.rl.config` -- ``PPOConfig``, ``resolve_device``;
- :mod:`trl_staterep.rl.collection` -- collectors (Ray included), the episode-statistics env
  factory, episode statistics;
- :mod:`trl_staterep.rl.advantage` -- ``StepValues``, GAE;
- :mod:`trl_staterep.rl.update` -- ``PPOUpdate`` (the update step, the one place deciding
  where gradients go), ``RepresentationAuxLoss``, ``make_ppo_loss``;
- :mod:`trl_staterep.rl.loop` -- ``train_ppo``, checkpoints and resume.

``from trl_staterep.rl.ppo import ...`` keeps working for the public names below.
"""

from trl_staterep.rl.advantage import StepValues, make_gae
from trl_staterep.rl.collection import EpisodeStatsEnvFactory, add_episode_stats
from trl_staterep.rl.config import PPOConfig, resolve_device
from trl_staterep.rl.loop import CHECKPOINT_NAME, PPOResult, load_ppo_checkpoint, train_ppo
from trl_staterep.rl.update import PPOUpdate, RepresentationAuxLoss, make_ppo_loss

__all__ = [
    "CHECKPOINT_NAME",
    "EpisodeStatsEnvFactory",
    "PPOConfig",
    "PPOResult",
    "PPOUpdate",
    "RepresentationAuxLoss",
    "StepValues",
    "add_episode_stats",
    "load_ppo_checkpoint",
    "make_gae",
    "make_ppo_loss",
    "resolve_device",
    "train_ppo",
]
