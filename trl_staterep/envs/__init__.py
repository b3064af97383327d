"""Environments: PointMassPush (pymunk), KukaGrasp (pybullet), BoxStacking (pybullet renderer).

The ids are registered here with string entry points, so importing this package is cheap
(pymunk and pybullet load only when an env is made) and every process that imports
``trl_staterep`` -- including TorchRL ``ParallelEnv`` workers -- sees them.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_IDS = {
    "PointMassPush": "trl_staterep/PointMassPush-v0",
    "KukaGrasp": "trl_staterep/KukaGrasp-v0",
    "BoxStacking": "trl_staterep/BoxStacking-v0",
}

_ENTRY_POINTS = {
    "trl_staterep/PointMassPush-v0": ("trl_staterep.envs.point_mass:PointMassPushEnv", 200),
    "trl_staterep/KukaGrasp-v0": ("trl_staterep.envs.kuka:KukaGraspEnv", None),
    # BoxStackingEnv truncates by its own max_steps (50): a TimeLimit here cut larger ones.
    "trl_staterep/BoxStacking-v0": ("trl_staterep.envs.box_stacking:BoxStackingEnv", None),
}


def _register() -> None:
    for env_id, (entry_point, max_steps) in _ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)


_register()

from trl_staterep.envs.factory import make_env  # noqa: E402

__all__ = ["ENV_IDS", "make_env"]
