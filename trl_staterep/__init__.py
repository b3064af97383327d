"""trl_staterep: state representation learning for reinforcement learning on TorchRL.

Importing the package registers the gymnasium environments
(``trl_staterep/PointMassPush-v0``, ``trl_staterep/KukaGrasp-v0``,
``trl_staterep/BoxStacking-v0``) so that ``gymnasium.make`` and TorchRL's ``GymEnv``
find them, also in spawned worker processes.
"""

from trl_staterep import envs  # noqa: F401  (registers the environments)

__version__ = "0.1.0"
