"""TorchRL's batched envs with one fix: closing one leaves torch's thread count as it was.

TorchRL 0.15's ``BatchedEnvBase.close`` calls ``torch.set_num_threads(min(T0, n + workers))``,
where ``T0`` is torch's thread count when torchrl was first imported and ``n`` the current
one. A caller's ``torch.set_num_threads(1)`` made after that import (every recipe's
``num_threads=1``, every benchmark's ``--threads 1``) is therefore undone by the first close
of a ``SerialEnv`` of 4, and a ``Collector`` closes its env as soon as its last batch is
collected. On a loaded machine the extra OpenMP thread then waits for a busy core in every
op above torch's grain size (a 4-env batch of 64 px frames is 49k elements): 4-env
collection fell from ~5,000 to ~300 frames/s, while 1 env, below the grain size, did not
move (session 9, ``results/ppo_sb3_benchmark.md``).

:class:`KeepThreadsSerialEnv` and :class:`KeepThreadsParallelEnv` restore, on ``close``,
the count the caller had: the one before ``_start_workers`` (``ParallelEnv`` lowers the
main process's count on purpose while its workers run) or, if the caller changed it since,
the caller's. Everything else (steps, resets, seeds, outputs) is TorchRL's.

:class:`SyncVectorGymEnv` is the faster form of a ``SerialEnv`` of ``GymEnv`` copies: one
gymnasium ``SyncVectorEnv`` (auto-reset disabled, so done copies are reset by TorchRL's
``_reset`` mask, as in ``SerialEnv``) behind one ``GymWrapper``. The copies step in one
Python loop inside gymnasium and TorchRL reads one batched result per step, instead of a
``GymEnv`` step and a tensordict per copy plus ``SerialEnv``'s stacking. It seeds the
copies with ``SerialEnv``'s chain (copy ``i`` gets ``seed_i``, ``seed_{i+1} =
seed_generator(seed_i)``, and ``set_seed`` returns the next one), so its specs, rollouts,
resets and returned seeds equal a ``SerialEnv``'s of the same copies
(``tests/test_batched_env_threads.py``). :func:`~trl_staterep.envs.make_env` builds these
(``parallel=False``, ``vector=True``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torchrl._utils import seed_generator
from torchrl.envs import GymWrapper, ParallelEnv, SerialEnv

__all__ = ["KeepThreadsParallelEnv", "KeepThreadsSerialEnv", "SyncVectorGymEnv"]


class _KeepTorchThreads:
    """The ``close`` fix of this module, as a mixin before a TorchRL batched env class."""

    def _start_workers(self) -> None:
        before = torch.get_num_threads()
        super()._start_workers()
        # __dict__: EnvBase routes attribute writes through its spec machinery.
        self.__dict__["_threads_around_start"] = (before, torch.get_num_threads())

    def close(self, *args: Any, **kwargs: Any) -> None:
        at_close = torch.get_num_threads()
        around_start = self.__dict__.pop("_threads_around_start", None)
        try:
            super().close(*args, **kwargs)
        finally:
            target = at_close
            if around_start is not None and at_close == around_start[1]:
                target = around_start[0]  # unchanged since the start: the caller's count
            if torch.get_num_threads() != target:
                torch.set_num_threads(target)


class KeepThreadsSerialEnv(_KeepTorchThreads, SerialEnv):
    """TorchRL's ``SerialEnv``; ``close`` keeps torch's thread count (module docstring).

    Example:
        >>> import torch
        >>> from torchrl.envs import GymEnv
        >>> import trl_staterep  # noqa: F401
        >>> threads = torch.get_num_threads()
        >>> env = KeepThreadsSerialEnv(2, lambda: GymEnv("trl_staterep/PointMassPush-v0"))
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([2, 3, 8])
        >>> env.close()
        >>> torch.get_num_threads() == threads
        True
    """


class KeepThreadsParallelEnv(_KeepTorchThreads, ParallelEnv):
    """TorchRL's ``ParallelEnv``; ``close`` restores torch's thread count (module docstring)."""


class SyncVectorGymEnv(GymWrapper):
    """N gymnasium envs as one TorchRL env of batch ``[N]``, equal to a ``SerialEnv`` of
    ``GymEnv`` copies of them (module docstring) and ~2x faster to step.

    Args:
        env_fns: one callable per copy, each returning a gymnasium env (e.g. ``gym.make(id)``,
            with ``gymnasium.wrappers.AddRenderObservation(env, render_only=False)`` for the
            ``"pixels"`` entry that ``GymEnv(from_pixels=True, pixels_only=False)`` adds).
        device: device of the tensordicts.

    Example:
        >>> import gymnasium as gym
        >>> from torchrl.envs import GymEnv
        >>> import trl_staterep  # noqa: F401
        >>> name = "trl_staterep/PointMassPush-v0"
        >>> env = SyncVectorGymEnv([lambda: gym.make(name)] * 3)
        >>> env.batch_size
        torch.Size([3])
        >>> env.set_seed(0) == SerialEnv(3, lambda: GymEnv(name)).set_seed(0)
        True
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], Any]],
        device: str | torch.device = "cpu",
        **kwargs: Any,
    ):
        import gymnasium as gym

        if not isinstance(env_fns, Sequence) or not env_fns or not all(map(callable, env_fns)):
            raise ValueError(
                f"SyncVectorGymEnv: env_fns must be a non-empty list of callables returning "
                f"gymnasium envs, got {env_fns!r}"
            )
        vec = gym.vector.SyncVectorEnv(
            list(env_fns), autoreset_mode=gym.vector.AutoresetMode.DISABLED
        )
        # kwargs: what GymWrapper's metaclass adds (_torchrl_native_autoreset_requested)
        super().__init__(vec, device=device, **kwargs)

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seed copy ``i`` with ``SerialEnv``'s ``seed_i`` (one reset of every copy, as
        ``SerialEnv``'s ``GymEnv.set_seed`` does); returns the seed after the last copy."""
        if seed is None:
            return super().set_seed(None, static_seed=static_seed)
        seeds = []
        for _ in range(self.batch_size[0]):
            seeds.append(int(seed))
            if not static_seed:
                seed = seed_generator(seed)
        self.reset(seed=seeds)
        return seed
