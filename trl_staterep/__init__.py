"""trl_staterep: state representation learning for reinforcement learning on TorchRL.

Importing the package registers the gymnasium environments
(``trl_staterep/PointMassPush-v0``, ``trl_staterep/KukaGrasp-v0``,
``trl_staterep/BoxStacking-v0``) so that ``gymnasium.make`` and TorchRL's ``GymEnv``
find them, also in spawned worker processes. It also registers every encoder family
(:mod:`trl_staterep.modules.registry`) and loss family (:mod:`trl_staterep.objectives.registry`),
so ``build_encoder`` / ``make_loss`` know them in any process that imports the package.
"""

# Imported for their registrations: the environments, the encoder and the loss families.
from trl_staterep import envs, modules, objectives  # noqa: F401

__version__ = "0.1.0"
