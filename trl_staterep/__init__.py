"""trl_staterep: state representation learning for reinforcement learning on TorchRL.

Importing the package registers the gymnasium environments
(``trl_staterep/PointMassPush-v0``, ``trl_staterep/KukaGrasp-v0``,
``trl_staterep/BoxStacking-v0``) so that ``gymnasium.make`` and TorchRL's ``GymEnv``
find them, also in spawned worker processes. The encoder and loss families register
themselves when :mod:`trl_staterep.modules` / :mod:`trl_staterep.objectives` are imported,
which importing either registry (or anything that builds an encoder or a loss) does first,
so the package import itself stays light (no torchrl for a plain ``gymnasium.make``).
"""

# Imported for its registrations: the environments.
from trl_staterep import envs  # noqa: F401

__version__ = "0.1.0"
