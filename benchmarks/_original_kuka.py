"""Import pybullet's ORIGINAL ``KukaDiverseObjectEnv`` from the pybullet wheel, unmodified.

``pybullet_envs`` imports the old ``gym`` package and ``pkg_resources``, neither of which is
installed here (and ``pybullet_envs/__init__.py`` registers dozens of envs with gym). This shim
puts tiny stand-ins into ``sys.modules`` only while the original modules are imported:

* ``gym`` -> ``Env`` = ``gymnasium.Env``, ``spaces`` = ``gymnasium.spaces``,
  ``utils.seeding`` = ``gymnasium.utils.seeding`` (its ``np_random(seed)`` has the same
  ``(rng, seed)`` contract), ``__version__`` = a modern version string;
* ``pkg_resources`` -> ``parse_version`` = ``packaging.version.parse``;
* ``pybullet_envs`` and ``pybullet_envs.bullet`` -> empty packages whose ``__path__`` points at
  the wheel's folders, so ``kuka_diverse_object_gym_env.py``, ``kukaGymEnv.py`` and ``kuka.py``
  are executed exactly as shipped, without the package ``__init__`` files.

:class:`OriginalKukaEnv` adapts the old ``reset() -> obs`` / ``step() -> (obs, r, done, info)``
API to gymnasium's five-tuple and exposes the privileged object poses (read from the original's
pybullet client) in ``info``, so the same scripted policy and benchmark loop drive both envs.

The original drives pybullet's *default* client (id 0) for every call, so it must be the only
client that exists when it is built; its ``KukaGymEnv.__del__`` runs an unconditional
``p.disconnect()`` of client 0. :meth:`OriginalKukaEnv.close` therefore disconnects and parks
the instance in a module-level list, so that ``__del__`` can never disconnect a client that an
env built later was given id 0 for.

Example:
    >>> from benchmarks._original_kuka import OriginalKukaEnv
    >>> env = OriginalKukaEnv(maxSteps=2, numObjects=1)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (48, 48, 3)
    >>> env.close()
"""

from __future__ import annotations

import atexit
import importlib
import os
import random
import sys
import types
from typing import Any

import gymnasium
import numpy as np
import pybullet as p
from gymnasium.utils import seeding
from packaging.version import parse as _parse_version

_MODULE = None
_PARKED: list[Any] = []  # closed originals, kept alive so their __del__ never runs early


def _find_bullet_dir() -> str:
    import importlib.util

    spec = importlib.util.find_spec("pybullet_envs")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("pybullet_envs (shipped in the pybullet wheel) was not found")
    return os.path.join(list(spec.submodule_search_locations)[0], "bullet")


def load_original_module() -> types.ModuleType:
    """Import and return the wheel's ``kuka_diverse_object_gym_env`` module, unmodified."""
    global _MODULE
    if _MODULE is not None:
        return _MODULE
    bullet_dir = _find_bullet_dir()
    gym = types.ModuleType("gym")
    gym.Env = gymnasium.Env
    gym.spaces = gymnasium.spaces
    gym.__version__ = "0.26.2"
    gym_utils = types.ModuleType("gym.utils")
    gym_utils.seeding = seeding
    gym.utils = gym_utils
    pkg_resources = types.ModuleType("pkg_resources")
    pkg_resources.parse_version = _parse_version
    pkg = types.ModuleType("pybullet_envs")
    pkg.__path__ = [os.path.dirname(bullet_dir)]
    sub = types.ModuleType("pybullet_envs.bullet")
    sub.__path__ = [bullet_dir]
    pkg.bullet = sub
    fakes = {
        "gym": gym,
        "gym.spaces": gymnasium.spaces,
        "gym.utils": gym_utils,
        "gym.utils.seeding": seeding,
        "pkg_resources": pkg_resources,
        "pybullet_envs": pkg,
        "pybullet_envs.bullet": sub,
    }
    saved = {name: sys.modules.get(name) for name in fakes}
    sys.modules.update(fakes)
    try:
        _MODULE = importlib.import_module("pybullet_envs.bullet.kuka_diverse_object_gym_env")
    finally:
        # The imported modules keep their references to the stand-ins; nothing else sees them.
        for name, old in saved.items():
            if old is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = old
    return _MODULE


class OriginalKukaEnv:
    """The original ``KukaDiverseObjectEnv`` behind a gymnasium-style API.

    Defaults are the write-up's configuration (``removeHeightHack=True``, ``maxSteps=20``,
    48x48, 5 objects); any original keyword can be passed through.

    Args:
        **kwargs: keyword arguments of ``KukaDiverseObjectEnv`` (camelCase, as the original).

    Example:
        >>> env = OriginalKukaEnv(maxSteps=1, numObjects=1)
        >>> obs, info = env.reset(seed=3)
        >>> obs, r, term, trunc, info = env.step(np.zeros(4, np.float32))
        >>> term or trunc
        True
        >>> env.close()
    """

    def __init__(self, **kwargs: Any) -> None:
        cfg = dict(renders=False, isDiscrete=False, removeHeightHack=True, maxSteps=20)
        cfg.update(kwargs)
        if p.isConnected(0):
            raise RuntimeError(
                "OriginalKukaEnv: pybullet client 0 is already in use; the original env issues "
                "every pybullet call on the default client 0, so build it before any other "
                "pybullet client (e.g. before KukaGraspEnv) and close it before building another"
            )
        module = load_original_module()
        self.env = module.KukaDiverseObjectEnv(**cfg)
        if self.env.cid != 0:
            raise RuntimeError(f"OriginalKukaEnv: expected client id 0, got {self.env.cid}")
        self.cid = self.env.cid
        self.config = cfg
        self.action_space = self.env.action_space
        self.observation_space = self.env.observation_space
        self._closed = False

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict]:
        """Seed the global ``random`` and ``np.random`` (the original's only sources) and reset."""
        if seed is not None:
            random.seed(seed)
            np.random.seed(seed)
        obs = self.env.reset()
        return np.asarray(obs, dtype=np.uint8), self._info(grasp_success=False)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Step the original; ``terminated`` = grasp attempted, ``truncated`` = step limit."""
        if self.config["isDiscrete"]:
            action = int(action)
        obs, reward, done, debug = self.env.step(action)
        terminated = bool(self.env._attempted_grasp)
        truncated = bool(done) and not terminated
        info = self._info(grasp_success=bool(debug["grasp_success"]))
        return np.asarray(obs, dtype=np.uint8), float(reward), terminated, truncated, info

    def object_positions(self) -> np.ndarray:
        """Base positions of the objects, read through the original's client, shape (n, 3)."""
        return np.array(
            [
                p.getBasePositionAndOrientation(u, physicsClientId=self.cid)[0]
                for u in self.env._objectUids
            ],
            dtype=np.float64,
        ).reshape(-1, 3)

    def object_orientations(self) -> np.ndarray:
        """Base orientations (xyzw quaternions) of the objects, shape (n, 4)."""
        return np.array(
            [
                p.getBasePositionAndOrientation(u, physicsClientId=self.cid)[1]
                for u in self.env._objectUids
            ],
            dtype=np.float64,
        ).reshape(-1, 4)

    def _info(self, grasp_success: bool) -> dict:
        kuka = self.env._kuka
        ee = p.getLinkState(kuka.kukaUid, kuka.kukaEndEffectorIndex, physicsClientId=self.cid)
        return {
            "grasp_success": grasp_success,
            "object_positions": self.object_positions(),
            "object_orientations": self.object_orientations(),
            "ee_position": np.array(ee[0], dtype=np.float64),
            "ee_orientation": np.array(ee[1], dtype=np.float64),
            "ee_target": np.array(kuka.endEffectorPos, dtype=np.float64),
            "ee_angle": float(kuka.endEffectorAngle),
            "attempted_grasp": bool(self.env._attempted_grasp),
            "step": int(self.env._env_step),
        }

    def close(self) -> None:
        """Disconnect the original's client and park the instance (see the module docstring)."""
        if self._closed:
            return
        self._closed = True
        if p.isConnected(self.cid):
            p.disconnect(physicsClientId=self.cid)
        _PARKED.append(self.env)


def _silence_parked() -> None:
    # At exit the parked originals' __del__ would call p.disconnect() on a client that is gone
    # (pybullet then prints "Not connected to physics server"): give each a live client to drop.
    while _PARKED:
        env = _PARKED.pop()
        if not p.isConnected(0):
            p.connect(p.DIRECT)
        del env


atexit.register(_silence_parked)
