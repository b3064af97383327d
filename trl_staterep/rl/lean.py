"""A lean collector: TorchRL's ``Collector`` batches, bit for bit, without its per-step machinery.

TorchRL's ``Collector`` spends most of a PointMassPush step (93 % of the PPO loop with one
env, ``results/ppo_sb3_benchmark.md``) in tensordict plumbing: the carrier, ``TransformedEnv``
with ``RewardSum``/``StepCounter``, ``step_mdp``, and ``ProbabilisticActor``'s dispatch. For
the stacks our PPO runs use most, :class:`LeanCollector` does the same work on raw tensors:

- it steps the gymnasium env under TorchRL's wrapper itself (one ``GymEnv``, or our
  :class:`~trl_staterep.envs.batched.SyncVectorGymEnv`), reading the step's result with the
  wrapper's own ``read_obs`` / ``read_reward`` / ``read_done``;
- it mirrors the transforms of the stack: a frozen
  :class:`~trl_staterep.transforms.encoder.EncoderTransform` (its own ``encode``), ``RewardSum``
  (``episode_reward + reward``) and ``StepCounter`` (``step_count + 1``);
- it runs the actor's network on the observation tensor and builds the actor's distribution
  (``TanhNormal``) from ``loc``/``scale`` exactly as ``ProbabilisticTensorDictModule`` does, so
  the same RNG draws give the same actions and log-probabilities;
- it writes every step into tensors preallocated for the batch and builds the ``TensorDict``
  once per batch, with the keys, shapes, dtypes, names and values of the ``Collector``'s batch
  (``("next", ...)``, ``done``/``terminated``/``truncated``, ``episode_reward``,
  ``step_count``, ``("collector", "traj_ids")``, ``loc``, ``scale``, ``action``,
  ``action_log_prob``, latents).

Resets (episode ends, seeding, the collector's own start-up reset and policy probe) go through
the TorchRL env and actor themselves: they are rare, and that way they are TorchRL's by
construction. :func:`lean_support` names why a stack is not supported (another env class or
transform, a shared-trunk actor, another backend or device); ``train_ppo`` then uses the
``Collector`` and logs the reason. ``tests/test_lean_collector.py`` checks batches, losses,
gradients and final weights against the ``Collector`` path with ``torch.equal``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["LeanCollector", "lean_support", "make_lean_collector"]

log = logging.getLogger(__name__)

_DONE_KEYS = ("done", "terminated", "truncated")


def _policy_parts(actor) -> tuple[Any, Any] | str:
    """``(net module, distribution module)`` of a plain ``ProbabilisticActor``, or a reason."""
    from tensordict.nn import (
        ProbabilisticTensorDictModule,
        ProbabilisticTensorDictSequential,
        TensorDictModule,
    )

    if not isinstance(actor, ProbabilisticTensorDictSequential):
        return f"the actor is a {type(actor).__name__}, not a ProbabilisticActor"
    mods = list(actor.module)
    if len(mods) != 2:
        return (
            f"the actor has {len(mods)} modules (a shared trunk or encoder in the policy); "
            "the lean path runs [network, distribution] only"
        )
    net, dist = mods
    if type(net) is not TensorDictModule or len(net.in_keys) != 1:
        return f"the actor's network is a {type(net).__name__} with in_keys {net.in_keys}"
    if not isinstance(dist, ProbabilisticTensorDictModule):
        return f"the actor's last module is a {type(dist).__name__}"
    if list(net.out_keys) != list(dist.in_keys):
        return f"the network writes {net.out_keys} but the distribution reads {dist.in_keys}"
    if not dist.return_log_prob or dist.num_samples is not None:
        return "the actor must return its log-probability and draw one sample"
    if getattr(dist, "_generator", None) is not None or getattr(dist, "_generator_key", None):
        return "the actor samples with its own generator"
    if getattr(dist, "safe", False) or getattr(actor, "safe", False):
        return "the actor projects its samples onto its spec (safe=True)"
    if len(dist.out_keys) != 2 or dist.log_prob_key not in dist.out_keys:
        return f"the actor writes {dist.out_keys}; expected [action, log-prob]"
    for m in (actor, net, dist, net.module):
        if m._forward_hooks or m._forward_pre_hooks:
            return f"{type(m).__name__} has forward hooks"
    return net, dist


def lean_support(env, actor, cfg, device: torch.device) -> str | None:
    """Why ``env`` and ``actor`` cannot be collected by :class:`LeanCollector` (None: they can).

    Args:
        env: the TorchRL env ``train_ppo``'s collector would step (with episode statistics),
            or None to check only the actor and the config.
        actor: the policy.
        cfg: the :class:`~trl_staterep.rl.config.PPOConfig`.
        device: the policy's device.

    Example:
        >>> from trl_staterep.rl.config import PPOConfig
        >>> lean_support(None, None, PPOConfig(backend="process", num_collectors=2), "cpu")
        "backend='process' (the lean path collects in this process only)"
    """
    if cfg.backend != "direct":
        return f"backend={cfg.backend!r} (the lean path collects in this process only)"
    if torch.device(device).type != "cpu":
        return f"device={str(device)!r} (the lean path runs on the CPU only)"
    parts = _policy_parts(actor)
    if isinstance(parts, str):
        return parts
    return None if env is None else _env_support(env, cfg)


def _env_support(env, cfg) -> str | None:
    import gymnasium as gym
    from torchrl.envs import GymWrapper, RewardSum, StepCounter, Transform, TransformedEnv

    from trl_staterep.transforms.encoder import EncoderTransform

    if not isinstance(env, TransformedEnv):
        return f"the env is a {type(env).__name__}, not a TransformedEnv with episode statistics"
    base = env.base_env
    if not isinstance(base, GymWrapper):
        return f"the base env is a {type(base).__name__} (GymEnv / SyncVectorGymEnv only)"
    if any(d is not None and str(d) != "cpu" for d in (env.device, base.device)):
        return f"the env is on {env.device}"
    batch = tuple(base.batch_size)
    if len(batch) > 1:
        return f"the env's batch size is {batch}"
    if batch:
        if not base._is_batched or (
            getattr(base._env, "autoreset_mode", None) != gym.vector.AutoresetMode.DISABLED
        ):
            return "a batched gymnasium env must have auto-reset disabled (SyncVectorGymEnv)"
        if cfg.frames_per_batch % batch[0]:
            return f"frames_per_batch={cfg.frames_per_batch} is not a multiple of {batch[0]} envs"
    elif base._is_batched:
        return "a batched gymnasium env with an empty batch size"
    if getattr(base, "wrapper_frame_skip", 1) != 1 or getattr(base, "frame_skip", 1) != 1:
        return "frame_skip != 1"
    if base.info_dict_reader:
        return "the env has info-dict readers"
    if not base._convert_actions_to_numpy:
        return "the env takes tensor actions"
    if base.__dict__.get("_torchrl_native_autoreset", False):
        return "the env resets itself (native auto-reset)"
    if base._post_step_mdp_hooks is not None or any(
        type(t)._post_step_mdp_hooks is not Transform._post_step_mdp_hooks for t in env.transform
    ):
        return "the env has post-step_mdp hooks"
    if list(env.action_keys) != ["action"] or list(env.reward_keys) != ["reward"]:
        return f"action keys {env.action_keys} / reward keys {env.reward_keys}"
    if sorted(env.done_keys) != sorted(_DONE_KEYS):
        return f"done keys {env.done_keys}; expected {list(_DONE_KEYS)}"
    obs_keys = list(base.observation_spec.keys(True, True))
    if any(not isinstance(k, str) for k in obs_keys):
        return f"nested observation keys {obs_keys}"
    seen = []
    for t in env.transform:
        kind = type(t)
        if kind is EncoderTransform:
            if t.trainable or seen and seen[-1] is not EncoderTransform:
                return "a trainable EncoderTransform, or one after the episode statistics"
            if any(not isinstance(k, str) for k in (*t.in_keys, *t.out_keys)):
                return "an EncoderTransform with nested keys"
        elif kind is RewardSum:
            if list(t.in_keys) != ["reward"] or list(t.out_keys) != ["episode_reward"]:
                return f"RewardSum over {t.in_keys} -> {t.out_keys}"
        elif kind is StepCounter:
            if t.max_steps is not None or t.step_count_key != "step_count":
                return "a StepCounter with max_steps or another key"
        else:
            return f"the transform {kind.__name__} (lean mirrors EncoderTransform, RewardSum, StepCounter)"
        if kind is not EncoderTransform and kind in seen:
            return f"two {kind.__name__} transforms"
        seen.append(kind)
    if seen[-2:] != [RewardSum, StepCounter]:
        return "the episode statistics must be the last transforms (RewardSum, StepCounter)"
    return None


class LeanCollector:
    """Collect PPO batches equal to TorchRL's ``Collector``'s, stepping raw tensors.

    The same interface as the part of the ``Collector`` that
    :func:`~trl_staterep.rl.loop.train_ppo` uses: ``set_seed``, ``reset``, iteration (one
    ``TensorDict`` of ``frames_per_batch`` frames per batch until ``total_frames``),
    ``update_policy_weights_`` and ``shutdown``. Build it with :func:`make_lean_collector`,
    which checks the stack with :func:`lean_support`.

    Args:
        env: a supported TorchRL env (:func:`lean_support`), with episode statistics.
        actor: a supported ``ProbabilisticActor``.
        frames_per_batch: frames per batch (all env copies together).
        total_frames: frames to collect in total.

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from trl_staterep.rl.collection import add_episode_stats
        >>> from trl_staterep.rl.models import make_ppo_models
        >>> env = add_episode_stats(make_env("PointMassPush", pixels=False))
        >>> actor = make_ppo_models(env, "frozen", latent_key="observation").actor
        >>> col = LeanCollector(env, actor, frames_per_batch=16, total_frames=32)
        >>> _ = col.set_seed(0); col.reset()
        >>> [tuple(b["next", "observation"].shape) for b in col]
        [(16, 8), (16, 8)]
        >>> col.shutdown()
    """

    def __init__(self, env, actor, frames_per_batch: int, total_frames: int):
        parts = _policy_parts(actor)
        if isinstance(parts, str):
            raise ValueError(f"LeanCollector: unsupported actor: {parts}")
        self.env, self.actor = env, actor
        self._net, self._dist = parts
        self._in_key = self._net.in_keys[0]
        self._param_keys = list(self._net.out_keys)
        self._dist_keys = [k[-1] if isinstance(k, tuple) else k for k in self._dist.dist_keys]
        self._action_key = next(k for k in self._dist.out_keys if k != self._dist.log_prob_key)
        self._log_prob_key = self._dist.log_prob_key
        self.base = env.base_env
        self.batch_size = tuple(self.base.batch_size)
        self.n_env = self.batch_size[0] if self.batch_size else 1
        self.frames_per_batch = int(frames_per_batch)
        self.steps = self.frames_per_batch // self.n_env
        self.total_frames = int(total_frames)
        self._frames = 0
        self._encoders = [t for t in env.transform if hasattr(t, "encode")]
        self._next_traj = 0
        # What the Collector does when it is built: reset the env into its carrier, take
        # trajectory ids 0..n-1, and run the policy once on a copy of the carrier (its probe
        # for the policy's output keys; it draws one action from the RNG).
        carrier = env.reset()
        self._traj_ids = self._new_traj_ids(self.n_env).view(self.batch_size)
        with torch.no_grad():
            actor(carrier.copy())
        self._carrier = self._read_carrier(carrier)
        self._specs()

    # ---------------------------------------------------------------- set-up
    def _specs(self) -> None:
        env, b = self.env, self.batch_size
        self._done_shape = tuple(env.full_done_spec["done"].shape)
        self._reward_shape = tuple(env.full_reward_spec["reward"].shape)
        self._obs_keys = [
            k for k in self._carrier if k not in (*_DONE_KEYS, "episode_reward", "step_count")
        ]
        self._base_obs_keys = list(self.base.observation_spec.keys(True, True))
        for key in self._base_obs_keys:
            if key not in self._carrier:
                raise RuntimeError(f"LeanCollector: the reset has no {key!r}")
        del b

    def _new_traj_ids(self, n: int) -> torch.Tensor:
        out = torch.arange(self._next_traj, self._next_traj + n)
        self._next_traj += n
        return out

    def _read_carrier(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        keep = [
            k for k in td.keys() if k != "collector" and not isinstance(td.get(k), TensorDictBase)
        ]
        return {k: td.get(k) for k in keep}

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seed the env copies as the ``Collector`` does (``env.set_seed``)."""
        return self.env.set_seed(seed, static_seed=static_seed)

    def reset(self) -> None:
        """Reset every copy and give each a new trajectory id (``Collector.reset()``)."""
        td = self.env.reset()
        self._carrier = {k: td.get(k) for k in self._carrier}
        self._traj_ids = self._new_traj_ids(self.n_env).view(self.batch_size)

    def update_policy_weights_(self, *args: Any, **kwargs: Any) -> None:
        """Nothing to send: the policy runs in this process."""

    def shutdown(self) -> None:
        if not self.env.is_closed:
            self.env.close()

    # ---------------------------------------------------------------- collection
    def __iter__(self):
        while self._frames < self.total_frames:
            data = self.rollout()
            self._frames += data.numel()
            if self._frames >= self.total_frames:
                self.env.close()  # as the Collector does after its last batch
            yield data

    def _buffers(self) -> dict:
        """Preallocated ``[*batch, T, ...]`` storage for one batch (root and next keys)."""
        lead = (*self.batch_size, self.steps)
        c = self._carrier

        def like(t: torch.Tensor, shape_tail=None) -> torch.Tensor:
            tail = tuple(t.shape[len(self.batch_size) :]) if shape_tail is None else shape_tail
            return torch.empty((*lead, *tail), dtype=t.dtype)

        root = {k: like(v) for k, v in c.items()}
        nxt = {k: like(v) for k, v in c.items()}
        nxt["reward"] = torch.empty(
            (*lead, *self._reward_shape[len(self.batch_size) :]),
            dtype=self.env.full_reward_spec["reward"].dtype,
        )
        return {"root": root, "next": nxt, "traj": torch.empty(lead, dtype=torch.int64)}

    @torch.no_grad()
    def rollout(self) -> TensorDictBase:
        from tensordict.nn import InteractionType, set_interaction_type

        bufs = self._buffers()
        root, nxt = bufs["root"], bufs["next"]
        pol: dict[str, torch.Tensor] = {}
        batched = bool(self.batch_size)
        base, gym_env = self.base, self.base._env
        net, dist_mod = self._net.module, self._dist
        dist_cls, dist_kwargs = dist_mod.distribution_class, dict(dist_mod.distribution_kwargs)
        encoders = [
            (t, list(zip(t.in_keys, t.out_keys, strict=True)), t.keep_input) for t in self._encoders
        ]
        carrier = self._carrier
        lead = (slice(None),) if batched else ()
        with set_interaction_type(InteractionType.RANDOM):
            for t in range(self.steps):
                at = (*lead, t)
                for k, v in carrier.items():
                    root[k][at] = v
                bufs["traj"][at] = self._traj_ids
                # --- policy: the actor's network, then its distribution as TorchRL builds it
                params = net(carrier[self._in_key])
                if not isinstance(params, tuple):
                    params = (params,)
                dist = dist_cls(**dict(zip(self._dist_keys, params, strict=True)), **dist_kwargs)
                name = "rsample_and_log_prob" if dist.has_rsample else "sample_and_log_prob"
                if callable(getattr(type(dist), name, None)):
                    action, log_prob = getattr(dist, name)(torch.Size(()))
                else:
                    action = dist.rsample() if dist.has_rsample else dist.sample()
                    log_prob = dist.log_prob(action)
                for k, v in zip(self._param_keys, params, strict=True):
                    if k not in pol:
                        pol[k] = torch.empty(
                            (*self.batch_size, self.steps, *v.shape[len(self.batch_size) :]),
                            dtype=v.dtype,
                        )
                    pol[k][at] = v
                for k, v in ((self._action_key, action), (self._log_prob_key, log_prob)):
                    if k not in pol:
                        pol[k] = torch.empty(
                            (*self.batch_size, self.steps, *v.shape[len(self.batch_size) :]),
                            dtype=v.dtype,
                        )
                    pol[k][at] = v
                # --- env step: GymLikeEnv._step without its tensordict
                obs, reward, terminated, truncated, done, _ = base._output_transform(
                    gym_env.step(base.read_action(action))
                )
                terminated, truncated, done, _ = base.read_done(
                    terminated=terminated, truncated=truncated, done=done
                )
                reward = base.read_reward(reward).view(self._reward_shape)
                new = base.read_obs(obs)
                if terminated is None:
                    terminated = done
                new["done"] = _as_done(done, self._done_shape)
                new["terminated"] = _as_done(terminated, self._done_shape)
                new["truncated"] = (
                    _as_done(truncated, self._done_shape)
                    if truncated is not None
                    else torch.zeros(self._done_shape, dtype=torch.bool)
                )
                for tr, pairs, keep in encoders:
                    for ik, ok in pairs:
                        new[ok] = tr.encode(new[ik], ik)
                    if not keep:
                        outs = {ok for _, ok in pairs}
                        for ik, _ in pairs:
                            if ik not in outs:
                                del new[ik]
                new["episode_reward"] = carrier["episode_reward"] + reward
                new["step_count"] = carrier["step_count"] + 1
                nxt["reward"][at] = reward
                for k in carrier:
                    nxt[k][at] = new[k]
                # --- the next carrier: the step's "next", reset where an episode ended
                ended = new["done"] | new["terminated"] | new["truncated"]
                carrier = {k: new[k] for k in carrier}
                if bool(ended.any()):
                    carrier = self._reset_ended(carrier)
                    mask = ended.reshape(self._traj_ids.shape + (-1,)).any(-1)
                    ids = self._traj_ids.clone()
                    ids[mask] = self._new_traj_ids(int(mask.sum()))
                    self._traj_ids = ids
        self._carrier = carrier
        nested = {"next": nxt, **root, **pol, "collector": {"traj_ids": bufs["traj"]}}
        shape = (*self.batch_size, self.steps)
        data = TensorDict(nested, batch_size=shape)
        data.refine_names(..., "time")
        return data

    def _reset_ended(self, carrier: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """TorchRL's ``maybe_reset`` of the ended copies (transforms included)."""
        td = TensorDict(dict(carrier), batch_size=self.batch_size)
        out = self.env.maybe_reset(td)
        return {k: out.get(k) for k in carrier}


def _as_done(value: Any, shape: tuple[int, ...]) -> torch.Tensor:
    return torch.as_tensor(np.asarray(value, dtype=bool)).reshape(shape)


def make_lean_collector(
    env_fn: Callable[[], Any], actor, cfg, device: torch.device, frames: int
) -> tuple[LeanCollector | None, str | None]:
    """A :class:`LeanCollector` for ``env_fn``'s env, or ``(None, reason)`` if unsupported.

    The actor and config are checked before any env is built; an env that turns out not to
    be supported is closed again (the caller then builds TorchRL's ``Collector``).
    """
    reason = lean_support(None, actor, cfg, device)
    if reason is not None:
        return None, reason
    env = env_fn()
    reason = _env_support(env, cfg)
    if reason is not None:
        env.close()
        return None, reason
    return LeanCollector(env, actor, cfg.frames_per_batch, frames), None
