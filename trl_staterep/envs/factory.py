"""Build the TorchRL environments the recipes use."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch

_NAMES = {
    "PointMassPush": "trl_staterep/PointMassPush-v0",
    "KukaGrasp": "trl_staterep/KukaGrasp-v0",
    "BoxStacking": "trl_staterep/BoxStacking-v0",
}


def resolve_env_id(name: str) -> str:
    """Map a short name (``"KukaGrasp"``) or a full id to the registered gymnasium id."""
    if name in _NAMES:
        return _NAMES[name]
    if name in _NAMES.values():
        return name
    raise ValueError(
        f"make_env: unknown env name {name!r}; expected one of {sorted(_NAMES)} "
        f"or a full id in {sorted(_NAMES.values())}"
    )


def _constructor_kwargs(pixels: bool, image_size: int | None, env_kwargs: dict) -> dict:
    """The gymnasium constructor's arguments, the same for both batched forms."""
    kwargs = dict(env_kwargs)
    if image_size is not None:
        kwargs["image_size"] = image_size
    if pixels:
        kwargs.setdefault("render_mode", "rgb_array")
    return kwargs


def _gym_env_factory(
    env_id: str, pixels: bool, image_size: int | None, device: str | torch.device, env_kwargs: dict
) -> Callable[[], Any]:
    def factory():
        # Imported inside the factory so spawned ParallelEnv workers register our ids.
        from torchrl.envs import GymEnv

        import trl_staterep  # noqa: F401

        kwargs = _constructor_kwargs(pixels, image_size, env_kwargs)
        return GymEnv(env_id, from_pixels=pixels, pixels_only=False, device=device, **kwargs)

    return factory


def _vector_copy_factory(
    env_id: str, pixels: bool, image_size: int | None, env_kwargs: dict
) -> Callable[[], Any]:
    """One gymnasium copy for :class:`~trl_staterep.envs.batched.SyncVectorGymEnv`: what
    ``_gym_env_factory``'s ``GymEnv`` wraps (gymnasium >= 1.1: ``AddRenderObservation``)."""

    def factory():
        from torchrl.envs.libs.gym import _is_from_pixels

        import trl_staterep  # noqa: F401

        kwargs = _constructor_kwargs(pixels, image_size, env_kwargs)
        env = gym.make(env_id, **kwargs)

        if isinstance(env.observation_space, gym.spaces.Box) and _is_from_pixels(env):
            # GymEnv names an image observation (KukaGrasp's) "pixels" and renders nothing
            return _PixelsEntry(env)
        if pixels and not _is_from_pixels(env):
            return gym.wrappers.AddRenderObservation(env, render_only=False)
        return env

    return factory


class _PixelsEntry(gym.ObservationWrapper):
    """An image observation as ``{"pixels": image}``, the key ``GymEnv`` gives it."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict({"pixels": env.observation_space})

    def observation(self, observation):
        return {"pixels": observation}


def make_env(
    name: str,
    *,
    pixels: bool = True,
    image_size: int | None = None,
    num_workers: int = 1,
    parallel: bool = True,
    vector: bool = True,
    device: str | torch.device = "cpu",
    **env_kwargs: Any,
):
    """Build a TorchRL env for one of our gymnasium environments.

    Args:
        name: ``"PointMassPush"``, ``"KukaGrasp"``, ``"BoxStacking"`` or its full id
            (``"trl_staterep/KukaGrasp-v0"``); any other env id is refused: build it with
            ``torchrl.envs.GymEnv(id, from_pixels=True, pixels_only=False)``.
        pixels: add the rendered image under ``"pixels"`` (uint8, HWC) beside the state keys.
        image_size: side of the square image; ``None`` keeps the env's default.
        num_workers: number of env copies; more than one gives a batched env.
        parallel: with ``num_workers > 1``, ``ParallelEnv`` (one process each) if True,
            else a serial batched env (next argument).
        vector: the serial form: a gymnasium ``SyncVectorEnv`` behind one ``GymWrapper``
            (:class:`~trl_staterep.envs.batched.SyncVectorGymEnv`: the same specs, rollouts
            and seeds as a ``SerialEnv`` of the copies, ~2x faster to step) if True, else
            TorchRL's ``SerialEnv`` of ``GymEnv`` copies.
        device: device of the returned tensordicts.
        **env_kwargs: forwarded to the gymnasium constructor (e.g. ``max_steps=20``).

    Returns:
        A TorchRL ``EnvBase``: ``GymEnv``, or with ``num_workers > 1`` a
        ``SyncVectorGymEnv``, ``SerialEnv`` or ``ParallelEnv``; the last two close without
        raising torch's thread count (:mod:`trl_staterep.envs.batched`: TorchRL's own do,
        which made 4-env collection ~12x slower on a loaded machine).

    Example:
        >>> from trl_staterep.envs import make_env
        >>> env = make_env("PointMassPush", image_size=32)
        >>> td = env.rollout(3)
        >>> td["next", "pixels"].shape
        torch.Size([3, 32, 32, 3])
    """
    from torchrl.envs import EnvCreator

    from trl_staterep.envs.batched import (
        KeepThreadsParallelEnv,
        KeepThreadsSerialEnv,
        SyncVectorGymEnv,
    )

    env_id = resolve_env_id(name)
    if not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"make_env: num_workers must be an int >= 1, got {num_workers!r}")
    if not isinstance(vector, bool):
        raise ValueError(f"make_env: vector must be a bool, got {vector!r}")
    if image_size is not None and (not isinstance(image_size, int) or image_size < 8):
        raise ValueError(f"make_env: image_size must be an int >= 8 or None, got {image_size!r}")
    factory = _gym_env_factory(env_id, pixels, image_size, device, env_kwargs)
    if num_workers == 1:
        return factory()
    if parallel:
        return KeepThreadsParallelEnv(num_workers, EnvCreator(factory), device=device)
    if vector:
        copy = _vector_copy_factory(env_id, pixels, image_size, env_kwargs)
        return SyncVectorGymEnv([copy] * num_workers, device=device)
    return KeepThreadsSerialEnv(num_workers, factory, device=device)
