"""trl_staterep.rl: PPO on pixels or encoder latents for continuous-action envs.

- :mod:`~trl_staterep.rl.models` -- ``make_ppo_models``: pixel CNN / raw-pixel MLP / latent
  MLP / fine-tuned shared encoder (``ActorValueOperator``), TanhNormal policies.
- :mod:`~trl_staterep.rl.config` (``PPOConfig``), :mod:`~trl_staterep.rl.collection`,
  :mod:`~trl_staterep.rl.advantage`, :mod:`~trl_staterep.rl.update` (``PPOUpdate``) and
  :mod:`~trl_staterep.rl.loop` (``train_ppo``): TorchRL ``Collector``, GAE
  each epoch, ``ClipPPOLoss``, auxiliary-loss hook, atomic checkpoints and resume.
- :mod:`~trl_staterep.rl.evaluation` -- ``evaluate_policy`` (deterministic),
  ``evaluate_gym_policy`` (reference policies on gymnasium envs) and Wilson / t / bootstrap
  intervals.
- :mod:`~trl_staterep.rl.envs` -- ``PPOEnvFactory``: picklable env (+ frozen encoder) factory.
- :mod:`~trl_staterep.rl.frames` -- frame datasets from scripted or PPO behaviour.
"""

from trl_staterep.rl.envs import PPOEnvFactory
from trl_staterep.rl.evaluation import (
    EvalResult,
    bootstrap_interval,
    evaluate_gym_policy,
    evaluate_policy,
    summarise_episodes,
    t_interval,
    wilson_interval,
)
from trl_staterep.rl.models import ARCHITECTURES, PPOModels, make_ppo_models
from trl_staterep.rl.ppo import (
    PPOConfig,
    PPOResult,
    RepresentationAuxLoss,
    load_ppo_checkpoint,
    make_ppo_loss,
    train_ppo,
)

__all__ = [
    "ARCHITECTURES",
    "EvalResult",
    "PPOConfig",
    "PPOEnvFactory",
    "PPOModels",
    "PPOResult",
    "RepresentationAuxLoss",
    "bootstrap_interval",
    "evaluate_gym_policy",
    "evaluate_policy",
    "load_ppo_checkpoint",
    "make_ppo_loss",
    "make_ppo_models",
    "summarise_episodes",
    "t_interval",
    "train_ppo",
    "wilson_interval",
]
