"""Collection: the episode-statistics env factory, TorchRL collectors (Ray included), and
the episode statistics of a collected batch.
"""

from __future__ import annotations

import importlib.util
import warnings
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from trl_staterep.rl.config import PPOConfig

__all__ = [
    "CollectionPolicy",
    "EpisodeStatsEnvFactory",
    "add_episode_stats",
    "collection_policy",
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


class CollectionPolicy(TensorDictModuleBase):
    """What the collector runs for a ``TanhNormal`` ``ProbabilisticActor``: the same modules
    and the same distribution calls, without the TensorDict machinery around them.

    Under exploration ``RANDOM`` (what collectors use) the actor's forward is: its parameter
    module writes ``loc`` and ``scale``, a ``TanhNormal(loc, scale, **distribution_kwargs)``
    is built and ``rsample_and_log_prob()`` draws the action and its log-probability. This
    policy makes exactly those calls, in that order, on the same parameters (it holds the
    actor, so optimiser steps and ``update_policy_weights_`` reach it), and writes the same
    four entries; it skips TensorDict's dispatch, ``get_dist_params`` / ``get_dist`` and key
    bookkeeping, about a third of a batch-1 actor call (``benchmarks/bench_collect_levers.py``).
    Any other interaction type goes to the actor itself.

    The first call checks the claim: it runs the actor and this path from the same RNG state
    on the same input and compares every output bit for bit; on any difference it warns and
    hands every later call to the actor. Build it with :func:`collection_policy`, which
    returns the actor unchanged when its structure is not the one above.

    Args:
        actor: a ``ProbabilisticActor`` as :func:`~trl_staterep.rl.models.make_ppo_models`
            builds it (see :func:`collection_policy` for the checks).

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from trl_staterep.rl.models import make_ppo_models
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> env = make_env("PointMassPush", pixels=False)
        >>> actor = make_ppo_models(env, "latent", latent_key="observation").actor
        >>> policy = collection_policy(actor)
        >>> with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        ...     td = policy(env.reset())
        >>> type(policy).__name__, td["action"].shape, policy.checked
        ('CollectionPolicy', torch.Size([2]), True)
    """

    def __init__(self, actor):
        super().__init__()
        params, prob = actor.module[0], actor.module[-1]
        self.actor = actor
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)
        self._net = params.module
        self._param_keys = list(params.out_keys)
        self._dist_class = prob.distribution_class
        self._dist_kwargs = dict(prob.distribution_kwargs)
        self._sample_key = prob.dist_sample_keys[0]
        self._log_prob_key = prob.log_prob_key
        self._default_interaction = prob.default_interaction_type
        self.checked = False
        self.fallback = False

    def _fast(self, tensordict: TensorDictBase) -> TensorDictBase:
        loc, scale = self._net(*(tensordict.get(k) for k in self.in_keys))
        dist = self._dist_class(loc=loc, scale=scale, **self._dist_kwargs)
        sample, log_prob = dist.rsample_and_log_prob(torch.Size())
        tensordict.set(self._param_keys[0], loc)
        tensordict.set(self._param_keys[1], scale)
        tensordict.set(self._sample_key, sample)
        tensordict.set(self._log_prob_key, log_prob)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        from tensordict.nn import InteractionType, interaction_type

        mode = interaction_type() or self._default_interaction
        if self.fallback or mode is not InteractionType.RANDOM:
            return self.actor(tensordict)
        if self.checked:
            return self._fast(tensordict)
        rng = torch.get_rng_state()
        mine = self._fast(tensordict.copy())
        torch.set_rng_state(rng)
        theirs = self.actor(tensordict)
        self.checked = True
        keys = set(self.out_keys)
        if not all(
            torch.equal(mine.get(k), theirs.get(k)) and mine.get(k).dtype == theirs.get(k).dtype
            for k in keys
        ):
            warnings.warn(
                "CollectionPolicy: the fast path's outputs differ from the actor's; "
                "collecting with the actor itself",
                RuntimeWarning,
                stacklevel=2,
            )
            self.fallback = True
        return theirs


def collection_policy(actor):
    """:class:`CollectionPolicy` for a ``TanhNormal`` ``ProbabilisticActor`` of the form
    ``ProbabilisticActor(TensorDictModule(net, in_keys, ["loc", "scale"]), ...)`` (one
    action key, ``return_log_prob=True``, no sample count, generator or safe projection),
    else ``actor`` itself. Example: see :class:`CollectionPolicy`.
    """
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    if type(actor) is not ProbabilisticActor or len(actor.module) != 2:
        return actor
    params, prob = actor.module[0], actor.module[1]
    fits = (
        type(params) is TensorDictModule
        and list(params.out_keys) == list(prob.in_keys) == ["loc", "scale"]
        and list(params.in_keys) == list(actor.in_keys)
        and prob.distribution_class is TanhNormal
        and getattr(prob, "return_log_prob", False)
        and getattr(prob, "num_samples", None) is None
        and getattr(prob, "_generator", None) is None
        and getattr(prob, "_generator_key", None) is None
        and not getattr(prob, "cache_dist", False)
        and list(getattr(prob, "dist_keys", ())) == ["loc", "scale"]
        and not getattr(prob, "safe", False)
        and len(prob.dist_sample_keys) == 1
        and list(actor.out_keys) == [*params.out_keys, prob.dist_sample_keys[0], prob.log_prob_key]
        and not actor._forward_hooks
        and not prob._forward_hooks
        and not params._forward_hooks
    )
    return CollectionPolicy(actor) if fits else actor


def make_collector(
    env_fn: Callable,
    actor,
    cfg: PPOConfig,
    device: torch.device,
    frames: int,
    *,
    fast_policy: bool = False,
    **collector_kwargs: Any,
):
    """The TorchRL collector of ``cfg.backend`` gathering ``frames`` frames with ``actor``.

    The collector is seeded by the caller (``collector.set_seed``); the direct backend also
    needs a ``collector.reset()`` after it (see :func:`~trl_staterep.rl.loop.train_ppo`).
    ``fast_policy=True`` (opt-in, experimental) has the direct backend collect with
    :func:`collection_policy`. With one env it gave the same batches bit for bit
    (``benchmarks/bit_identity.py``) and 1.07x collection frames/s under load. With a 4-env
    ``SerialEnv``, though, ``benchmarks/bench_collect_levers.py`` found different batches and
    5-10x slower collection, still unexplained, so it is off by default.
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
        return Collector(env_fn, collection_policy(actor) if fast_policy else actor, **kwargs)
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
