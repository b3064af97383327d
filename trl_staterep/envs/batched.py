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
:func:`~trl_staterep.envs.make_env` builds these.
"""

from __future__ import annotations

from typing import Any

import torch
from torchrl.envs import ParallelEnv, SerialEnv

__all__ = ["KeepThreadsParallelEnv", "KeepThreadsSerialEnv"]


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
