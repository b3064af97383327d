"""A lean collector: TorchRL's ``Collector`` batches, bit for bit, without its per-step machinery.

TorchRL's ``Collector`` spends most of a PointMassPush step (93 % of the PPO loop with one
env, ``results/ppo_sb3_benchmark.md``) in tensordict plumbing: the carrier, ``TransformedEnv``
with ``RewardSum``/``StepCounter``, ``step_mdp``, and ``ProbabilisticActor``'s dispatch. For
the stacks our PPO runs use most, :class:`LeanCollector` does the same work on raw tensors:

- it steps the gymnasium env under TorchRL's wrapper itself (one ``GymEnv``, or our
  :class:`~trl_staterep.envs.batched.SyncVectorGymEnv`), reading the step's result with the
  wrapper's own ``read_obs`` / ``read_reward`` / ``read_done``;
- it mirrors the transforms of the stack: a frozen
  :class:`~trl_staterep.transforms.encoder.EncoderTransform` (its own ``encode``),
  ``CatTensors`` (``torch.cat`` of its keys), a ``LatentDistanceReward`` whose goal the env
  emits (its ``_step`` on tensors), ``RewardSum`` (``episode_reward + reward``) and
  ``StepCounter`` (``step_count + 1``);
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

import contextlib
import logging
import math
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
    from torchrl.envs import (
        CatTensors,
        GymWrapper,
        RewardSum,
        StepCounter,
        Transform,
        TransformedEnv,
    )

    from trl_staterep.transforms.encoder import EncoderTransform
    from trl_staterep.transforms.latent_reward import LatentDistanceReward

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
        elif kind is CatTensors:
            if seen and seen[-1] not in (EncoderTransform, CatTensors):
                return "a CatTensors after the episode statistics"
            reason = _cat_support(t)
            if reason:
                return reason
        elif kind is LatentDistanceReward:
            if seen and seen[-1] not in (EncoderTransform, CatTensors):
                return "a LatentDistanceReward after the episode statistics"
            reason = _latent_reward_support(t, obs_keys)
            if reason:
                return reason
        elif kind is RewardSum:
            if list(t.in_keys) != ["reward"] or list(t.out_keys) != ["episode_reward"]:
                return f"RewardSum over {t.in_keys} -> {t.out_keys}"
        elif kind is StepCounter:
            if t.max_steps is not None or t.step_count_key != "step_count":
                return "a StepCounter with max_steps or another key"
        else:
            return (
                f"the transform {kind.__name__} (lean mirrors EncoderTransform, CatTensors, "
                "LatentDistanceReward, RewardSum, StepCounter)"
            )
        if kind not in (EncoderTransform, CatTensors) and kind in seen:
            return f"two {kind.__name__} transforms"
        seen.append(kind)
    if seen[-2:] != [RewardSum, StepCounter]:
        return "the episode statistics must be the last transforms (RewardSum, StepCounter)"
    return None


def _latent_reward_support(t, obs_keys: list) -> str | None:
    """Why a ``LatentDistanceReward`` is not mirrored (None: its ``_step`` on tensors is it).

    Mirrored: plain keys, the ``"reward"`` key, and a goal the env itself emits with every
    observation (``goal_key`` in the base env's observation spec) and no fixed ``goal`` /
    ``goal_latent``; then every step's goal latent and distance come from the carrier, where
    the transform's own ``_reset`` (run by TorchRL for every reset) put them.
    """
    keys = [t.in_key, t.goal_key, t.out_key, t.goal_latent_key, t.distance_key, t.reward_key]
    if any(not isinstance(k, str) for k in keys):
        return f"a LatentDistanceReward with nested keys {keys}"
    if t.reward_key != "reward":
        return f"a LatentDistanceReward on the reward key {t.reward_key!r}"
    if t._fixed_goal is not None or t._fixed_latent is not None:
        return "a LatentDistanceReward with a fixed goal (goal= / goal_latent=)"
    if t.goal_key not in obs_keys:
        return (
            f"a LatentDistanceReward whose goal {t.goal_key!r} the env does not emit (a goal "
            "given at reset)"
        )
    return None


def _cat_support(t) -> str | None:
    """Why a ``CatTensors`` is not mirrored (None: ``torch.cat`` of its plain keys is it)."""
    keys = [*t.in_keys, *t.out_keys]
    if not t._initialized or any(not isinstance(k, str) for k in keys):
        return f"a CatTensors over {t.in_keys} -> {t.out_keys} (nested or not yet known keys)"
    if t._del_keys or t.unsqueeze_if_oor:
        return "a CatTensors that deletes its inputs or unsqueezes them"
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

    Attributes:
        inference_mode: run the env steps in ``torch.inference_mode()`` (default ``True``):
            the same batches bit for bit, less per-op overhead than ``no_grad``; the resets
            and the batch the collector returns stay ordinary tensors. Set it to ``False``
            for a transform that must see ordinary tensors on every step.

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

    inference_mode: bool = True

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
        from trl_staterep.transforms.encoder import EncoderTransform

        self._encoders = [t for t in env.transform if type(t) is EncoderTransform]
        # CatTensors after the encoders (lean_support's order): (input keys, output key, dim).
        from torchrl.envs import CatTensors

        self._cats = [
            (list(t.in_keys), t.out_keys[0], t.dim) for t in env.transform if type(t) is CatTensors
        ]
        from trl_staterep.transforms.latent_reward import LatentDistanceReward

        # After the CatTensors, before the episode statistics (lean_support's order).
        self._latent_rewards = [t for t in env.transform if type(t) is LatentDistanceReward]
        self._next_traj = 0
        # What the Collector does when it is built: reset the env into its carrier, take
        # trajectory ids 0..n-1, and run the policy once on a copy of the carrier (its probe
        # for the policy's output keys; it draws one action from the RNG).
        carrier = env.reset()
        self._traj_ids = self._new_traj_ids(self.n_env).view(self.batch_size)
        with torch.no_grad():
            probe = actor(carrier.copy())
        self._carrier = self._read_carrier(carrier)
        self._specs()
        self._sampler = self._checked_sampler(probe.get(self._param_keys[0]))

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

    def _checked_sampler(self, like: torch.Tensor) -> _TanhNormalSampler | None:
        """The op-for-op sampler if it gives the distribution's draws on a probe grid (values
        from -30 to 30, scales from 1e-4 to 3, saturated tanh included), else None; the RNG
        state is left as it was."""
        dist = self._dist
        sampler = _TanhNormalSampler.build(dist.distribution_class, dict(dist.distribution_kwargs))
        if sampler is None or len(self._dist_keys) != 2 or like.ndim < 1:
            return None
        n = like.shape[-1]
        loc = torch.linspace(-30.0, 30.0, 257 * n).view(257, n)
        scale = torch.linspace(1e-4, 3.0, 257 * n).flip(0).view(257, n)
        params = dict(zip(self._dist_keys, (loc, scale), strict=True))
        state = torch.get_rng_state()
        try:
            want = dist.distribution_class(**params, **dist.distribution_kwargs)
            want = want.rsample_and_log_prob(torch.Size(()))
            torch.set_rng_state(state)
            got = sampler(loc, scale)
        except Exception:  # noqa: BLE001  (any failure: use the distribution itself)
            return None
        finally:
            torch.set_rng_state(state)
        same = all(torch.equal(a, b) for a, b in zip(want, got, strict=True))
        if not same:
            log.info(
                "LeanCollector: the op-for-op TanhNormal sampler differs; using the "
                "distribution itself"
            )
        return sampler if same else None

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

    def _policy_step(self):
        """``carrier -> (params, action, log_prob)``: the actor's network (its ``nn.Sequential``
        leaves called in order when nothing hooks them) and its distribution's draw (the
        op-for-op :class:`_TanhNormalSampler` when it applies, else the distribution itself)."""
        net = _flat_forward(self._net.module)
        sampler = self._sampler
        dist_cls = self._dist.distribution_class
        dist_kwargs = dict(self._dist.distribution_kwargs)
        keys, in_key = self._dist_keys, self._in_key

        def step(carrier):
            params = net(carrier[in_key])
            if not isinstance(params, tuple):
                params = (params,)
            if sampler is not None:
                try:
                    return params, *sampler(*params)
                except _NotMirrored:
                    pass
            dist = dist_cls(**dict(zip(keys, params, strict=True)), **dist_kwargs)
            name = "rsample_and_log_prob" if dist.has_rsample else "sample_and_log_prob"
            if callable(getattr(type(dist), name, None)):
                return params, *getattr(dist, name)(torch.Size(()))
            action = dist.rsample() if dist.has_rsample else dist.sample()
            return params, action, dist.log_prob(action)

        return step

    @torch.no_grad()
    def rollout(self) -> TensorDictBase:
        """One batch: ``steps`` env steps of every copy, as the ``Collector`` returns it."""
        from tensordict.nn import InteractionType, set_interaction_type

        batch, steps = self.batch_size, self.steps
        base, gym_env = self.base, self.base._env
        read_obs, read_action = _obs_reader(base), _action_reader(base)
        read_reward, read_done = _reward_reader(base, self._reward_shape), _done_reader(base)
        as_done = _done_converter(self._done_shape, batched=bool(batch))
        policy = self._policy_step()
        env_step = _vector_stepper(gym_env) or gym_env.step
        encoders = [
            (t, list(zip(t.in_keys, t.out_keys, strict=True)), t.keep_input) for t in self._encoders
        ]
        carrier0 = carrier = self._carrier
        keys = list(carrier)
        param_keys = self._param_keys
        out_keys = [*param_keys, self._action_key, self._log_prob_key]
        # Every step's values, stacked once at the end (each one a tensor of its own: the
        # env's arrays are copied when read, the reset works on copies).
        nxt: dict[str, list] = {k: [] for k in ("reward", *keys)}
        pol: dict[str, list] = {k: [] for k in out_keys}
        root_at: dict[int, dict[str, torch.Tensor]] = {0: carrier0}
        traj = [self._traj_ids] * steps
        no_trunc = torch.zeros(self._done_shape, dtype=torch.bool)
        # The steps run in inference mode: the same ops on the same values (so the same
        # numbers), with less per-op bookkeeping than no_grad (no version counters or autograd
        # metadata; ~12 % of the policy step). Its tensors are only read after the loop, by
        # torch.stack, which makes the batch's ordinary tensors. The resets run outside it, so
        # the env's and the transforms' state never holds an inference tensor.
        fast = torch.inference_mode() if self.inference_mode else contextlib.nullcontext()
        with set_interaction_type(InteractionType.RANDOM), fast:
            for t in range(steps):
                # --- policy
                params, action, log_prob = policy(carrier)
                for k, v in zip(out_keys, (*params, action, log_prob), strict=True):
                    pol[k].append(v)
                # --- env step: GymLikeEnv._step without its tensordict
                obs, reward, terminated, truncated, done, _ = base._output_transform(
                    env_step(read_action(action))
                )
                terminated, truncated, done = read_done(terminated, truncated, done)
                new = read_obs(obs)
                if terminated is None:
                    terminated = done
                new["done"] = as_done(done)
                new["terminated"] = as_done(terminated)
                new["truncated"] = no_trunc if truncated is None else as_done(truncated)
                for tr, pairs, keep in encoders:
                    for ik, ok in pairs:
                        new[ok] = tr.encode(new[ik], ik)
                    if not keep:
                        outs = {ok for _, ok in pairs}
                        for ik, _ in pairs:
                            if ik not in outs:
                                del new[ik]
                for cat_in, cat_out, cat_dim in self._cats:
                    new[cat_out] = torch.cat([new[k] for k in cat_in], dim=cat_dim)
                reward = read_reward(reward)
                for lt in self._latent_rewards:
                    reward = _latent_reward_step(lt, carrier, new, reward)
                new["episode_reward"] = carrier["episode_reward"] + reward
                new["step_count"] = carrier["step_count"] + 1
                nxt["reward"].append(reward)
                for k in keys:
                    nxt[k].append(new[k])
                # --- the next carrier: this step's "next", reset where an episode ended
                carrier = {k: new[k] for k in keys}
                ended = np.asarray(done) | np.asarray(terminated)
                if truncated is not None:
                    ended = ended | np.asarray(truncated)
                if ended.any():
                    with torch.inference_mode(False) if self.inference_mode else fast:
                        carrier = self._reset_ended(carrier)
                    mask = torch.as_tensor(ended).reshape(*self._traj_ids.shape, -1).any(-1)
                    ids = self._traj_ids.clone()
                    ids[mask] = self._new_traj_ids(int(mask.sum()))
                    self._traj_ids = ids
                    traj[t + 1 :] = [ids] * (steps - t - 1)
                    root_at[t + 1] = carrier
        # What outlives the batch as ordinary tensors (a later in-place write outside
        # inference mode would fail on an inference tensor).
        self._carrier = {k: _ordinary(v) for k, v in carrier.items()}
        self._traj_ids = _ordinary(self._traj_ids)
        # The root entries of step t are the carrier: step t-1's "next", or the reset's values
        # after an episode ended there.
        dim = len(batch)
        nested: dict[str, Any] = {}
        for k in keys:
            values = [carrier0[k], *nxt[k][:-1]]
            for t, at in root_at.items():
                if t < steps:
                    values[t] = at[k]
            nested[k] = torch.stack(values, dim)
        nested["next"] = {k: torch.stack(v, dim) for k, v in nxt.items()}
        nested.update({k: torch.stack(v, dim) for k, v in pol.items()})
        nested["collector"] = {"traj_ids": torch.stack(traj, dim)}
        data = TensorDict(nested, batch_size=(*batch, steps))
        data.refine_names(..., "time")
        return data

    def _reset_ended(self, carrier: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """TorchRL's ``maybe_reset`` of the ended copies (transforms included)."""
        # A copy: TorchRL's reset may write into the tensors it gets, and these are stored.
        td = TensorDict({k: v.clone() for k, v in carrier.items()}, batch_size=self.batch_size)
        out = self.env.maybe_reset(td)
        return {k: out.get(k) for k in carrier}


def _ordinary(value: torch.Tensor) -> torch.Tensor:
    """``value``, or a copy of it outside inference mode if it is an inference tensor."""
    return value.clone() if value.is_inference() else value


def _latent_reward_step(t, carrier: dict, new: dict, reward: torch.Tensor) -> torch.Tensor:
    """``LatentDistanceReward._step`` on the step's tensors: writes its entries into ``new``
    (this step's ``"next"`` values) and returns the reward the later transforms see.

    The same calls on the same tensors as ``_step`` when the goal latent and the distance are
    in the root (``carrier``), which the transform's ``_reset`` guarantees
    (:func:`_latent_reward_support`): ``d_{t+1} = latent_distance(encode(o_{t+1}), z_goal)``,
    the shaping term (``_shaping``) in the reward's shape and dtype (``_like``), added to the
    reward or replacing it.
    """
    z_goal = carrier[t.goal_latent_key]
    d_prev = carrier[t.distance_key]
    d_next = t.latent_distance(t.encode(new[t.in_key], t.in_key), z_goal)
    shaping = t._like(t._shaping(d_prev, d_next), reward)
    new[t.out_key] = shaping
    new[t.goal_latent_key] = z_goal
    new[t.distance_key] = d_next
    return shaping if t.replace_reward else reward + shaping


def _vector_stepper(vec) -> Callable[[np.ndarray], tuple] | None:
    """``vec.step`` of a gymnasium ``SyncVectorEnv`` (auto-reset disabled, dict of ``Box``
    observations, ``Box`` actions) without its info merging, or None for any other env.

    ``SyncVectorEnv.step`` steps every copy with its row of the action, keeps each copy's
    observation, reward and flags, stacks the observations into its buffers (``concatenate``),
    and merges the copies' info dicts (``_add_info``, a third of its own time on
    PointMassPush) before it returns a deep copy of the stacked observations. The lean path
    reads no info (``lean_support`` refuses info-dict readers) and copies every observation
    into a tensor anyway, so this does the same steps and keeps the vector env's state
    (``_env_obs``, ``_observations``, rewards, flags, ``_autoreset_envs``) as ``step`` leaves it,
    then returns the stacked buffers themselves and an empty info dict: the same values, with
    the merging and the deep copy left out.
    """
    import gymnasium as gym
    from gymnasium.vector import SyncVectorEnv

    if (
        type(vec) is not SyncVectorEnv
        or type(vec).step is not SyncVectorEnv.step
        or vec.autoreset_mode != gym.vector.AutoresetMode.DISABLED
        or not isinstance(vec.single_observation_space, gym.spaces.Dict)
        or not all(
            type(sp) is gym.spaces.Box for sp in vec.single_observation_space.spaces.values()
        )
        or type(vec.single_action_space) is not gym.spaces.Box
        or not isinstance(vec._observations, dict)
    ):
        return None
    envs = list(vec.envs)
    keys = list(vec.single_observation_space.spaces)

    def step(actions: np.ndarray):
        env_obs, rewards = vec._env_obs, vec._rewards
        terms, truncs = vec._terminations, vec._truncations
        for i, env in enumerate(envs):
            assert not vec._autoreset_envs[i], f"{vec._autoreset_envs=}"  # as gymnasium does
            env_obs[i], rewards[i], terms[i], truncs[i], _ = env.step(actions[i])
        stacked = vec._observations
        for k in keys:
            np.stack([o[k] for o in env_obs], axis=0, out=stacked[k])
        vec._autoreset_envs = np.logical_or(terms, truncs)
        return stacked, np.copy(rewards), np.copy(terms), np.copy(truncs), {}

    return step


def _done_converter(shape: tuple[int, ...], batched: bool) -> Callable[[Any], torch.Tensor]:
    """A done flag (bool or numpy bool array) as a bool tensor of ``shape``; with one env, one
    of two constant tensors (only ever read: stacked into the batch, cloned for resets)."""
    if not batched:
        flags = {
            False: torch.zeros(shape, dtype=torch.bool),
            True: torch.ones(shape, dtype=torch.bool),
        }

        def one(value):
            flag = flags.get(value) if isinstance(value, (bool, np.bool_)) else None
            if flag is None:
                return torch.tensor(np.asarray(value, dtype=bool)).reshape(shape)
            return flag

        return one
    return lambda value: torch.tensor(np.asarray(value, dtype=bool)).reshape(shape)


def _done_reader(base) -> Callable[[Any, Any, Any], tuple[Any, Any, Any]]:
    """``base.read_done`` without its frame-skip flag (inlined for ``GymLikeEnv``'s own)."""
    from torchrl.envs.gym_like import GymLikeEnv

    if type(base).read_done is not GymLikeEnv.read_done:
        return lambda te, tr, d: base.read_done(terminated=te, truncated=tr, done=d)[:3]

    def read(terminated, truncated, done):
        if truncated is not None and done is None:
            done = truncated | terminated
        elif truncated is None and done is None:
            done = terminated
        return terminated, truncated, done

    return read


def _action_reader(base) -> Callable[[torch.Tensor], Any]:
    """``base.read_action``: the action spec's ``to_numpy(action, safe=False)``, which for a
    plain spec is ``action.detach().cpu().numpy()`` (looked up once, not per step)."""
    from torchrl.data import TensorSpec
    from torchrl.data.tensor_specs import Bounded, Unbounded
    from torchrl.envs.gym_like import GymLikeEnv
    from torchrl.envs.libs.gym import GymWrapper

    spec = base.full_action_spec[base.action_key]
    if (
        type(base).read_action is not GymWrapper.read_action
        or GymLikeEnv.read_action.__qualname__ != "GymLikeEnv.read_action"
        or not isinstance(spec, (Bounded, Unbounded))
        or type(spec).to_numpy is not TensorSpec.to_numpy
    ):
        return base.read_action
    return lambda action: action.detach().cpu().numpy()


def _reward_reader(base, shape: tuple[int, ...]) -> Callable[[Any], torch.Tensor]:
    """``base.read_reward`` (``reward_spec.encode``) viewed to the reward's ``shape``: a float or
    float array as ``torch.tensor(value, dtype=spec.dtype)``; anything else goes to
    ``read_reward``."""
    spec = base.reward_spec
    dtype = spec.dtype

    def read(reward):
        if isinstance(reward, (float, np.floating)) or (
            isinstance(reward, np.ndarray) and reward.dtype.kind == "f"
        ):
            return torch.tensor(reward, dtype=dtype).reshape(shape)
        return base.read_reward(reward).reshape(shape).clone()

    return read


def _no_global_hooks() -> bool:
    from torch.nn.modules import module as m

    return not any(
        getattr(m, name, None)
        for name in (
            "_global_forward_hooks",
            "_global_forward_pre_hooks",
            "_global_backward_hooks",
            "_global_backward_pre_hooks",
            "_global_forward_hooks_always_called",
        )
    )


def _flat_forward(module: torch.nn.Module) -> Callable[[Any], Any]:
    """``module``'s call as its ``nn.Sequential`` leaves' ``forward`` methods in order.

    The same computation as ``module(x)`` (``nn.Sequential.forward`` feeds each child the
    previous output); it skips ``nn.Module.__call__``, so it is used only when no module of
    the tree (and no global hook) hooks the calls. Otherwise ``module`` itself is returned.
    """
    from torchrl.modules import MLP

    leaves: list[torch.nn.Module] = []

    def walk(m: torch.nn.Module) -> bool:
        if m._forward_hooks or m._forward_pre_hooks or m._backward_hooks:
            return False
        if type(m) is torch.nn.Sequential or (
            type(m) is MLP and type(m).forward is MLP.forward and not m._reshape_out
        ):
            # MLP: nn.Sequential's forward on its one input (several are concatenated first)
            return all(walk(c) for c in m)
        if type(m).__call__ is not torch.nn.Module.__call__:
            return False
        leaves.append(m)
        return True

    if not (walk(module) and _no_global_hooks()):
        return module
    fns = [m.forward for m in leaves]

    def forward(x):
        for f in fns:
            x = f(x)
        return x

    return forward


def _obs_reader(base) -> Callable[[Any], dict[str, torch.Tensor]]:
    """``base.read_obs`` for a dict of numpy arrays, with each key's spec looked up once.

    ``spec.encode`` is ``torch.as_tensor(value, dtype=spec.dtype)`` (reshaped to the spec's
    shape if it differs; arrays with non-positive strides copied first); anything else
    (non-array values, renamed keys, spec checks switched on) goes to ``base.read_obs``.
    """
    from torchrl.data import tensor_specs

    specs = {k: base.observation_spec[k] for k in base.observation_spec.keys()}
    plan = {k: (s.dtype, tuple(s.shape)) for k, s in specs.items() if hasattr(s, "dtype")}
    if getattr(tensor_specs, "_CHECK_SPEC_ENCODE", False) or len(plan) != len(specs):
        return lambda obs: {k: v.clone() for k, v in base.read_obs(obs).items()}

    def read(obs):
        if not isinstance(obs, dict) or obs.keys() != plan.keys():
            return {k: v.clone() for k, v in base.read_obs(obs).items()}
        out = {}
        for k, (dtype, shape) in plan.items():
            v = obs[k]
            if not isinstance(v, np.ndarray) or not all(st > 0 for st in v.strides):
                out[k] = specs[k].encode(v, ignore_device=True).clone()
                continue
            v = torch.tensor(v, dtype=dtype)  # a copy (as_tensor would share the env's array)
            out[k] = v if tuple(v.shape) == shape else v.reshape(shape)
        return out

    return read


class _TanhNormalSampler:
    """``TanhNormal(loc, scale, **kwargs).rsample_and_log_prob()``, op for op, without building
    the distribution (its ``__init__`` and ``SafeTanh``'s autograd ``Function`` are most of a
    step's policy time).

    The same ops on the same values in the same order: ``Normal.rsample`` (``loc + eps *
    scale`` with ``eps = empty(shape).normal_()``), ``SafeTanhTransform`` (``tanh`` clamped at
    ``1 - resolution``) and the optional affine map to ``[low, high]``, ``Normal.log_prob``
    summed over the event dim, minus the summed ``log_abs_det_jacobian`` terms. Built only for
    the forms it mirrors (:meth:`build` returns None for others), and
    :class:`LeanCollector` checks it against the distribution before it uses it.
    """

    def __init__(self, affine: tuple[torch.Tensor, torch.Tensor] | None, lim: float):
        self.affine, self.lim = affine, lim

    @classmethod
    def build(cls, dist_cls, kwargs: dict) -> _TanhNormalSampler | None:
        from torchrl.modules.distributions import TanhNormal
        from torchrl.modules.distributions.continuous import (
            SafeTanhTransform,
            _PatchedAffineTransform,
            _PatchedComposeTransform,
        )

        if dist_cls is not TanhNormal or set(kwargs) - {"low", "high", "tanh_loc", "upscale"}:
            return None
        if kwargs.get("tanh_loc", False):
            return None
        probe = TanhNormal(torch.zeros(1), torch.ones(1), **kwargs)
        t = probe._t
        if type(t) is SafeTanhTransform and t._cache_size == 0:
            affine = None
        elif (
            type(t) is _PatchedComposeTransform
            and len(t.parts) == 2
            and type(t.parts[0]) is SafeTanhTransform
            and type(t.parts[1]) is _PatchedAffineTransform
            and all(p._cache_size == 0 for p in t.parts)
            and isinstance(t.parts[1].loc, torch.Tensor)
            and isinstance(t.parts[1].scale, torch.Tensor)
            and t.parts[1].event_dim == 0
        ):
            affine = (t.parts[1].loc, t.parts[1].scale)
        else:
            return None
        return cls(affine, 1.0 - torch.finfo(torch.float32).resolution)

    def __call__(self, loc: torch.Tensor, scale: torch.Tensor):
        import torch.nn.functional as F

        if loc.dtype != torch.float32 or loc.ndim < 1 or loc.shape != scale.shape:
            raise _NotMirrored
        eps = torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_()
        pre = loc + eps * scale
        y = pre.tanh().clamp(-self.lim, self.lim)
        ldj = 2.0 * (math.log(2.0) - pre - F.softplus(-2.0 * pre))
        if self.affine is not None:
            a_loc, a_scale = self.affine
            y = a_loc + a_scale * y
            ldj = ldj + torch.abs(a_scale).log().expand(pre.shape)
        var = scale**2
        base = -((pre - loc) ** 2) / (2 * var) - scale.log() - math.log(math.sqrt(2 * math.pi))
        return y, base.sum(-1) - ldj.sum(-1)


class _NotMirrored(Exception):
    """An input the sampler does not mirror (the distribution is used instead)."""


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
        # A batched env that never started (SerialEnv, ParallelEnv) is already closed.
        if not getattr(env, "is_closed", False):
            threads = torch.get_num_threads()
            env.close()
            if torch.get_num_threads() != threads:  # TorchRL's batched envs raise it on close
                torch.set_num_threads(threads)
        return None, reason
    return LeanCollector(env, actor, cfg.frames_per_batch, frames), None
