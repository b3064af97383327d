"""Collection: the episode-statistics env factory, TorchRL collectors (Ray included), and
the episode statistics of a collected batch.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase

from trl_staterep.rl.config import PPOConfig

__all__ = [
    "EpisodeStatsEnvFactory",
    "add_episode_stats",
    "episode_metrics",
    "make_collector",
]


def add_episode_stats(env):
    """Append ``RewardSum`` (``episode_reward``) and ``StepCounter`` (``step_count``) if missing.

    Example:
        >>> from trl_staterep.envs import make_env
        >>> env = add_episode_stats(make_env("PointMassPush", image_size=16))
        >>> "episode_reward" in env.observation_spec.keys()
        True
    """
    from torchrl.envs import RewardSum, StepCounter, TransformedEnv

    if not isinstance(env, TransformedEnv):
        env = TransformedEnv(env)
    keys = set(env.observation_spec.keys(True, True))
    if "episode_reward" not in keys:
        env.append_transform(RewardSum())
    if "step_count" not in keys:
        env.append_transform(StepCounter())
    return env


class EpisodeStatsEnvFactory:
    """Picklable ``env_fn`` wrapper that adds episode statistics (for collector processes).

    Args:
        env_fn: a callable returning a TorchRL env.

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from functools import partial
        >>> env = EpisodeStatsEnvFactory(partial(make_env, "PointMassPush", image_size=16))()
        >>> "step_count" in env.observation_spec.keys()
        True
    """

    def __init__(self, env_fn: Callable[[], Any]):
        self.env_fn = env_fn

    def __call__(self):
        import trl_staterep  # noqa: F401  (registers the gymnasium ids in spawned workers)

        return add_episode_stats(self.env_fn())


def make_collector(
    env_fn: Callable,
    actor,
    cfg: PPOConfig,
    device: torch.device,
    frames: int,
    **collector_kwargs: Any,
):
    """The TorchRL collector of ``cfg.backend`` gathering ``frames`` frames with ``actor``.

    The collector is seeded by the caller (``collector.set_seed``); the direct backend also
    needs a ``collector.reset()`` after it (see :func:`~trl_staterep.rl.loop.train_ppo`).
    ``collector_kwargs`` go to TorchRL's ``Collector`` as they are (benchmarks of its options).
    """
    from torchrl.collectors import Collector

    kwargs = dict(
        frames_per_batch=cfg.frames_per_batch,
        total_frames=frames,
        policy_device=device,
        storing_device=device,
        env_device="cpu",
        # Our policies are not recurrent: nothing to register, and no FutureWarning.
        auto_register_policy_transforms=False,
        **collector_kwargs,
    )
    if cfg.backend == "direct":
        return Collector(env_fn, actor, **kwargs)
    if cfg.backend == "ray":
        if importlib.util.find_spec("ray") is None:
            raise ImportError(
                "PPOConfig.backend='ray' needs the ray package: pip install "
                "'trl_staterep[distributed]' (or use backend='process')"
            )
        return _make_ray_collector(env_fn, actor, cfg, kwargs)
    return Collector(
        env_fn,
        actor,
        backend=cfg.backend,
        num_collectors=cfg.num_collectors,
        sync=cfg.sync,
        **kwargs,
    )


def _make_ray_collector(env_fn: Callable, actor, cfg: PPOConfig, kwargs: dict):
    """TorchRL's ``RayCollector`` with weights pushed through Ray's object store.

    torchrl 0.14's default Ray scheme (``RayWeightSyncScheme``) opens a gloo process group
    that did not form here (its store wait timed out after 60 s with two collectors on one
    machine); the ``RayWeightUpdater`` path puts the learner's weights in the object store
    and has every actor load them before its next batch (calls on one actor run in order).
    """
    from tensordict import TensorDict
    from torchrl.collectors import Collector
    from torchrl.collectors.weight_update import RayWeightUpdater

    # RayCollector hands per-worker options to the collectors it starts on its actors.
    kwargs["collector_kwargs"] = {
        "auto_register_policy_transforms": kwargs.pop("auto_register_policy_transforms")
    }
    # A view of the actor's parameters: the optimiser's in-place steps are what gets sent.
    updater = RayWeightUpdater(TensorDict.from_module(actor).data, remote_collectors=[])
    collector = Collector(
        env_fn,
        actor,
        backend="ray",
        num_collectors=cfg.num_collectors,
        sync=cfg.sync,
        weight_updater=updater,
        **kwargs,
    )
    # The actors exist only once the collector does.
    updater.remote_collectors = list(collector.remote_collectors)
    updater._batches_since_weight_update = [0] * len(updater.remote_collectors)
    return collector


def episode_metrics(data: TensorDictBase, threshold: float | None) -> dict[str, float]:
    """``train/episodes`` and, over the episodes that ended in ``data``, the mean reward,
    length and (with ``threshold``) success rate.

    Example:
        >>> from tensordict import TensorDict
        >>> nxt = {"done": torch.tensor([[False], [True]]), "episode_reward": torch.ones(2, 1),
        ...        "step_count": torch.tensor([[1], [2]])}
        >>> episode_metrics(TensorDict({"next": nxt}, [2]), 0.5)["train/success_rate"]
        1.0
    """
    done = data.get(("next", "done")).squeeze(-1)
    out: dict[str, float] = {"train/episodes": float(done.sum())}
    if not bool(done.any()):
        return out
    rewards = data.get(("next", "episode_reward")).squeeze(-1)[done].float()
    lengths = data.get(("next", "step_count")).squeeze(-1)[done].float()
    out["train/reward"] = float(rewards.mean())
    out["train/episode_length"] = float(lengths.mean())
    if threshold is not None:
        out["train/success_rate"] = float((rewards > threshold).float().mean())
    return out
