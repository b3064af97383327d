"""``LatentDistanceReward``: dense reward from the latent distance to a goal observation."""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from trl_staterep.modules.common import eval_mode
from trl_staterep.transforms.encoder import _EncoderCaller
from trl_staterep.transforms.image import _key_str

__all__ = ["LatentDistanceReward"]

_MODES = ("potential", "distance")
_RESET_GOALS = ("observation", "latent")
_DISTANCES = ("l2", "l1", "cosine")


class LatentDistanceReward(Transform):
    """Dense reward from the distance between the encoded observation and an encoded goal.

    With ``d_t = dist(enc(o_t), enc(o_goal))``:

    - ``mode="potential"`` (default): ``r_shaping = scale * (d_t - gamma * d_{t+1})``,
      potential-based shaping ``F = gamma * Phi(s') - Phi(s)`` with ``Phi = -scale * d``
      (Ng et al., 1999). It leaves the optimal policy unchanged for an agent that discounts
      by the same ``gamma``: pass the agent's discount (e.g. PPO's ``gamma=0.99``). The
      default ``gamma=1`` is the ``d_t - d_{t+1}`` form of TorchRL's ``VIPRewardTransform``,
      invariant for undiscounted returns only; under a discount below 1 it favours some
      trajectories over others (the potential is not discounted away). As in the theorem,
      a terminal state keeps its potential, so invariance across episodes that end at
      different times also needs ``d`` at terminal states to be alike (e.g. 0 at the goal);
    - ``mode="distance"``: ``r_shaping = -scale * d_{t+1}``.

    The shaping term is added to the env reward (or replaces it with ``replace_reward=True``)
    and is also written under ``out_key``.

    Where the goal comes from, checked in this order at every reset:

    1. ``goal_key`` (an observation) or ``goal_latent_key`` (a latent) in the tensordict
       given to ``reset``, on an env that does not produce ``goal_key`` itself. Which of the
       two the resets give is fixed at construction, so that the specs say what the data
       holds: with ``reset_goal="observation"`` (default,
       ``env.reset(TensorDict(goal_pixels=img))``) the transform registers ``goal_key`` in
       the state spec, so it reaches ``reset`` and is carried from step to step, and a reset
       given only a latent raises (the declared goal observation would be missing); with
       ``reset_goal="latent"`` (``env.reset(TensorDict(goal_latent=z))``) ``goal_key`` is
       neither declared nor written (so TorchRL does not pass a goal observation on to
       ``reset``; one that reaches it is encoded and used). A latent given to reset is cast
       to float32, the dtype of its spec. On an env that does produce ``goal_key`` (4.
       below), the env's goal is the goal and a goal given to ``reset`` is not used:
       TorchRL's ``reset`` passes on only state-spec entries, and the latent it passes is
       the previous episode's (a carried state entry), which the env's new goal must
       replace;
    2. when the env does not produce ``goal_key``: the goal last given at a reset (1.). It
       stays the goal of every later reset that gives none, so it survives the automatic
       resets of ``rollout``, ``Collector``, ``SerialEnv`` / ``ParallelEnv`` and
       ``check_env_specs`` (TorchRL's ``maybe_reset`` strips the tensordict given to
       ``reset`` down to the ``"_reset"`` signals). Each transform instance keeps its own;
    3. the fixed goal of the constructor (``goal=`` or ``goal_latent=``);
    4. ``goal_key`` in the env's reset output (an env that exposes a goal image, such as
       PointMassPush with ``goal_pixels=True``).

    The goal is encoded once per reset. Its latent (``goal_latent_key``) and the current
    distance (``distance_key``) are registered in the observation and state specs, so batched
    envs hold one goal per env, and a partial reset (``"_reset"`` mask) only updates the envs
    that are reset. The encoder runs frozen: under ``no_grad`` and temporarily in eval mode
    (its own mode and ``requires_grad`` flags are left as they were, down to each submodule's
    mode, e.g. a frozen batch norm). The encoder is shared, not copied, so ``train()`` /
    ``eval()`` on the transform (or on its env or replay buffer) do not reach it.

    Called on a tensordict outside an env (``transform(td)``, e.g. to relabel replay-buffer
    samples), it reads the goal (latent or image) at the root, ``in_key`` at the root (for
    ``"potential"``) and under ``"next"``, and writes ``("next", out_key)``,
    ``("next", distance_key)`` and ``("next", reward_key)``. Do not do this on data collected
    with the transform already in the env: the shaping would be added twice.

    Args:
        encoder: module mapping float ``[N, C, H, W]`` in ``[0, 1]`` (or ``[N, D]``) to
            ``[N, latent_dim]``; ``nn.Identity()`` with ``input_kind="vector"`` measures
            distances between latents that an ``EncoderTransform`` already computed.
        in_key: observation to encode.
        goal_key: goal observation, of the same form as ``in_key``.
        mode: ``"potential"`` or ``"distance"``.
        scale: multiplies the shaping term.
        gamma: the discount of the potential form, in ``(0, 1]``: the agent's discount for a
            policy-invariant shaping (not used by ``"distance"``).
        replace_reward: replace the env reward by the shaping term instead of adding it.
        distance: ``"l2"``, ``"l1"`` or ``"cosine"`` (``1 - cosine similarity``).
        out_key: key of the shaping term.
        goal_latent_key: key of the encoded goal.
        distance_key: key of the current latent distance ``d_t`` (shape ``[*batch, 1]``).
        reward_key: the env's reward key.
        input_kind: ``"image"`` or ``"vector"``; by default the encoder's
            ``input_spec["kind"]``, else ``"image"``.
        latent_dim: latent size; by default ``encoder.latent_dim`` or one dummy forward.
        goal: a fixed goal observation of ``in_key``'s form (e.g. a uint8 ``[H, W, C]``
            image), encoded at each reset (so a trained encoder sees it anew); with a
            batch shape it gives one goal per env. Also written under ``goal_key`` when the
            env does not produce it.
        goal_latent: a fixed goal latent ``[latent_dim]`` (or ``[*batch, latent_dim]``)
            instead of ``goal``.
        reset_goal: what resets give as the goal on an env that does not produce
            ``goal_key``: ``"observation"`` (under ``goal_key``, declared in the state spec
            and written to the data) or ``"latent"`` (under ``goal_latent_key``; ``goal_key``
            is then neither declared nor written). See 1. above.

    Example:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> t = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal",
        ...                          input_kind="vector")
        >>> td = TensorDict(obs=torch.tensor([[3.0, 0.0]]), goal=torch.zeros(1, 2),
        ...                 next=TensorDict(obs=torch.tensor([[1.0, 0.0]]),
        ...                                 reward=torch.zeros(1, 1), batch_size=[1]),
        ...                 batch_size=[1])
        >>> t(td.clone())["next", "reward"]  # potential: d_t - d_{t+1} = 3 - 1
        tensor([[2.]])
        >>> discounted = LatentDistanceReward(nn.Identity(), in_key="obs", goal_key="goal",
        ...                                   input_kind="vector", gamma=0.5)
        >>> discounted(td.clone())["next", "reward"]  # d_t - gamma * d_{t+1} = 3 - 0.5
        tensor([[2.5000]])
    """

    def __init__(
        self,
        encoder: nn.Module,
        in_key: NestedKey = "pixels",
        goal_key: NestedKey = "goal_pixels",
        *,
        mode: str = "potential",
        scale: float = 1.0,
        gamma: float = 1.0,
        replace_reward: bool = False,
        distance: str = "l2",
        out_key: NestedKey = "latent_reward",
        goal_latent_key: NestedKey = "goal_latent",
        distance_key: NestedKey = "latent_distance",
        reward_key: NestedKey = "reward",
        input_kind: str | None = None,
        latent_dim: int | None = None,
        goal: torch.Tensor | np.ndarray | None = None,
        goal_latent: torch.Tensor | np.ndarray | None = None,
        reset_goal: str = "observation",
    ):
        if mode not in _MODES:
            raise ValueError(f"LatentDistanceReward: mode must be one of {_MODES}, got {mode!r}")
        if distance not in _DISTANCES:
            raise ValueError(
                f"LatentDistanceReward: distance must be one of {_DISTANCES}, got {distance!r}"
            )
        if (
            isinstance(scale, bool)
            or not isinstance(scale, (int, float))
            or not math.isfinite(scale)  # inf made every reward inf or NaN (inf * 0)
        ):
            raise ValueError(f"LatentDistanceReward: scale must be a finite number, got {scale!r}")
        if (
            isinstance(gamma, bool)
            or not isinstance(gamma, (int, float))
            or not 0.0 < gamma <= 1.0  # also refuses NaN
        ):
            raise ValueError(
                f"LatentDistanceReward: gamma must be a number in (0, 1], got {gamma!r}"
            )
        if reset_goal not in _RESET_GOALS:
            raise ValueError(
                f"LatentDistanceReward: reset_goal must be one of {_RESET_GOALS}, "
                f"got {reset_goal!r}"
            )
        if not isinstance(replace_reward, bool):
            raise TypeError(
                f"LatentDistanceReward: replace_reward must be a bool, got {replace_reward!r}"
            )
        super().__init__(
            in_keys=[in_key, goal_key],
            out_keys=[out_key, goal_latent_key, distance_key, reward_key],
        )
        keys = [*self.in_keys, *self.out_keys]
        if len(set(keys)) != len(keys):
            raise ValueError(f"LatentDistanceReward: all keys must be distinct, got {keys}")
        self.in_key, self.goal_key = self.in_keys
        self.out_key, self.goal_latent_key, self.distance_key, self.reward_key = self.out_keys
        self._caller = _EncoderCaller(encoder, "LatentDistanceReward", input_kind, latent_dim)
        self.encoder = encoder
        self.mode = mode
        self.scale = float(scale)
        self.gamma = float(gamma)
        self.replace_reward = replace_reward
        self.distance = distance
        self.reset_goal = reset_goal
        self._fixed_goal, self._fixed_latent = self._check_fixed_goal(goal, goal_latent)
        # (goal observation or None, goal latent) last given at a reset, for later resets
        self._given: tuple[torch.Tensor | None, torch.Tensor] | None = None

    def _check_fixed_goal(self, goal, goal_latent):
        if goal is not None and goal_latent is not None:
            raise ValueError("LatentDistanceReward: give goal= or goal_latent=, not both")
        out = []
        for name, value in (("goal", goal), ("goal_latent", goal_latent)):
            if value is None:
                out.append(None)
                continue
            if isinstance(value, np.ndarray):
                value = torch.from_numpy(np.ascontiguousarray(value))
            if not isinstance(value, torch.Tensor):
                raise TypeError(
                    f"LatentDistanceReward: {name} must be a torch.Tensor or numpy array, "
                    f"got {type(value).__name__}"
                )
            if name == "goal":
                self._caller.event_shape(value.shape, value.dtype, "goal")
            else:
                dim = self._caller.latent_dim
                if (
                    not value.dtype.is_floating_point
                    or value.ndim < 1
                    or (dim is not None and value.shape[-1] != dim)
                ):
                    raise ValueError(
                        f"LatentDistanceReward: goal_latent must be a float tensor "
                        f"[*batch, latent_dim]{f' with latent_dim={dim}' if dim else ''}, "
                        f"got {value.dtype} of shape {list(value.shape)}"
                    )
                value = value.float()
                if not torch.isfinite(value).all():
                    raise ValueError("LatentDistanceReward: goal_latent contains NaN or inf values")
            out.append(value.detach().clone())
        return tuple(out)

    @property
    def latent_dim(self) -> int | None:
        """Latent size (``None`` until known from the encoder or from the specs)."""
        return self._caller.latent_dim

    def train(self, mode: bool = True) -> LatentDistanceReward:
        """Set the transform's mode only: the encoder keeps the mode its owner gave it.

        ``TransformedEnv`` and replay buffers call ``transform.eval()``, which would
        otherwise reach the (shared, not copied) encoder and switch a trainer's
        batch-norm/dropout off. Encoding runs in eval mode anyway (see :meth:`encode`).
        """
        self.training = mode
        return self

    # ------------------------------------------------------------------ maths
    def encode(self, value: torch.Tensor, key: NestedKey) -> torch.Tensor:
        """Encode a tensor of any batch shape (frozen, eval mode) to ``[*batch, latent_dim]``."""
        # The reward must not depend on (or update) batch-norm/dropout state, and the encoder
        # may be shared with a trainer that owns its mode: eval only for our own calls, then
        # every submodule gets its own mode back (a frozen batch norm stays frozen).
        with eval_mode(self.encoder):
            return self._caller.encode(self.encoder, value, key, grad=False)

    def latent_distance(self, z: torch.Tensor, z_goal: torch.Tensor) -> torch.Tensor:
        """Distance between latents ``[*batch, D]``, returned as ``[*batch, 1]``."""
        if self.distance == "l2":
            return torch.linalg.vector_norm(z - z_goal, dim=-1, keepdim=True)
        if self.distance == "l1":
            return (z - z_goal).abs().sum(-1, keepdim=True)
        cos = torch.nn.functional.cosine_similarity(z, z_goal, dim=-1, eps=1e-8)
        return (1.0 - cos).unsqueeze(-1)

    def _shaping(self, d_prev: torch.Tensor | None, d_next: torch.Tensor) -> torch.Tensor:
        if self.mode == "potential":
            return self.scale * (d_prev - self.gamma * d_next)
        return -self.scale * d_next

    def _get(self, td: TensorDictBase, key: NestedKey, what: str) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(
                f"LatentDistanceReward: {what} {_key_str(key)} not found in the tensordict "
                f"(keys: {sorted(map(str, td.keys(True, True)))})"
            )
        return value

    def _fixed_goal_latent(self) -> torch.Tensor | None:
        if self._fixed_latent is not None:
            return self._fixed_latent
        if self._fixed_goal is not None:
            return self.encode(self._fixed_goal, "goal")
        return None

    def _no_goal(self) -> KeyError:
        return KeyError(
            f"LatentDistanceReward: no goal found: pass the goal observation to reset under "
            f"{_key_str(self.goal_key)} (or, with reset_goal='latent', its latent under "
            f"{_key_str(self.goal_latent_key)}), "
            f"give a fixed goal (LatentDistanceReward(..., goal=image) or goal_latent=z), "
            f"or use an env that outputs {_key_str(self.goal_key)}"
        )

    def _goal_latent(self, *sources: TensorDictBase, remembered: bool = False) -> torch.Tensor:
        for td in sources:
            goal = td.get(self.goal_key, None)
            if goal is not None:
                return self.encode(goal, self.goal_key)
        for td in sources:
            z_goal = td.get(self.goal_latent_key, None)
            if z_goal is not None:
                return z_goal
        fixed = self._fixed_goal_latent()
        if fixed is not None:
            return fixed
        if remembered and self._given is not None:
            return self._given[1]
        raise self._no_goal()

    def _reset_goal(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> tuple[torch.Tensor | None, torch.Tensor, bool]:
        """``(goal observation or None, goal latent, whether it was given to this reset)``."""
        env_goal = tensordict_reset.get(self.goal_key, None)
        goal = tensordict.get(self.goal_key, None)
        if goal is not None:
            return goal, self.encode(goal, self.goal_key), True
        if env_goal is None:
            z_goal = tensordict.get(self.goal_latent_key, None)
            if z_goal is not None:
                return None, self._given_latent(z_goal), True
            if self._given is not None:
                return (*self._given, False)
        fixed = self._fixed_goal_latent()
        if fixed is not None:
            return self._fixed_goal, fixed, False
        if env_goal is not None:
            return env_goal, self.encode(env_goal, self.goal_key), False
        raise self._no_goal()

    def _given_latent(self, z_goal: torch.Tensor) -> torch.Tensor:
        # The latent spec is float32 (as a fixed goal_latent= is cast): a float64 latent
        # given to reset would otherwise be written, and carried, against its spec.
        if not isinstance(z_goal, torch.Tensor) or not z_goal.dtype.is_floating_point:
            shown = z_goal.dtype if isinstance(z_goal, torch.Tensor) else type(z_goal).__name__
            raise ValueError(
                f"LatentDistanceReward: the goal latent given to reset under "
                f"{_key_str(self.goal_latent_key)} must be a float tensor "
                f"[*batch, latent_dim], got {shown}"
            )
        return z_goal.float()

    def _writes_goal_observation(self) -> bool:
        """Whether ``goal_key`` is declared (and written) when the env does not produce it."""
        return self._fixed_latent is None and self.reset_goal == "observation"

    def _batched(self, value: torch.Tensor, shape: torch.Size, what: str) -> torch.Tensor:
        try:
            return torch.broadcast_to(value, shape)
        except RuntimeError as err:
            raise ValueError(
                f"LatentDistanceReward: the {what} of shape {list(value.shape)} does not fit "
                f"the env's batch (needs {list(shape)})"
            ) from err

    @staticmethod
    def _like(value: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        if value.shape != ref.shape and value.numel() == ref.numel():
            value = value.reshape(ref.shape)
        return value.to(ref.dtype)

    def _write_rewards(self, next_td: TensorDictBase, shaping: torch.Tensor) -> None:
        reward = next_td.get(self.reward_key, None)
        if reward is None:
            if not self.replace_reward:
                raise KeyError(
                    f"LatentDistanceReward: reward {_key_str(self.reward_key)} not found in the "
                    f"tensordict (set replace_reward=True to write the shaping term alone)"
                )
            reward = shaping
        shaping = self._like(shaping, reward)
        next_td.set(self.out_key, shaping)
        next_td.set(self.reward_key, shaping if self.replace_reward else reward + shaping)

    # ------------------------------------------------------------------ env hooks
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        env_has_goal = self.goal_key in tensordict_reset.keys(True, True)
        goal, z_goal, given = self._reset_goal(tensordict, tensordict_reset)
        if not torch.isfinite(z_goal).all():
            # every reward of the episode would be NaN
            raise ValueError(
                f"LatentDistanceReward: the goal latent at reset contains NaN or inf values "
                f"(from {_key_str(self.goal_latent_key)} or the goal's encoding)"
            )
        if goal is None and not env_has_goal and self._writes_goal_observation():
            # goal_key is in the state spec: a reset that writes none breaks the specs
            raise ValueError(
                f"LatentDistanceReward: reset was given a goal latent under "
                f"{_key_str(self.goal_latent_key)} but no goal observation under "
                f"{_key_str(self.goal_key)}, which this transform declares in the env's state "
                f"spec (reset_goal='observation'): give the goal observation, or build the "
                f"transform with reset_goal='latent' to give goals as latents"
            )
        z = self.encode(self._get(tensordict_reset, self.in_key, "observation"), self.in_key)
        z_goal = self._batched(z_goal.to(z.device), z.shape, "goal latent")
        d = self.latent_distance(z, z_goal)
        reset = tensordict.get("_reset", None)
        if reset is not None and tensordict_reset.batch_dims:
            mask = reset.reshape(*tensordict_reset.batch_size, -1).any(-1).unsqueeze(-1)
            if not bool(mask.all()):
                # keep the goal and distance of the envs that are not being reset
                old_goal = tensordict.get(self.goal_latent_key, None)
                old_d = tensordict.get(self.distance_key, None)
                if old_goal is not None:
                    z_goal = torch.where(mask, z_goal, old_goal.to(z_goal.device))
                if old_d is not None:
                    d = torch.where(mask, d, old_d.to(d.device))
        if goal is not None and not env_has_goal and self._writes_goal_observation():
            event = goal.shape[goal.ndim - self._caller.event_ndim :]
            goal = self._batched(goal, (*tensordict_reset.batch_size, *event), "goal")
            tensordict_reset.set(self.goal_key, goal)
        if given:
            # kept for the resets that give no goal (TorchRL's automatic resets strip it)
            self._given = (None if goal is None else goal.clone(), z_goal.detach().clone())
        tensordict_reset.set(self.goal_latent_key, z_goal)
        tensordict_reset.set(self.distance_key, d)
        tensordict_reset.set(self.out_key, self._reset_shaping(d))
        return tensordict_reset

    def _reset_shaping(self, d: torch.Tensor) -> torch.Tensor:
        """The shaping term written at reset: zeros of the reward's spec shape and dtype.

        ``out_key`` is declared like the env's reward (and ``_step`` writes it so), which need
        not be ``[*batch, 1]`` as ``d`` is: zeros of ``d``'s shape broke the stacking of a
        rollout on an env whose reward is ``[*batch]``.
        """
        parent = self.parent
        if parent is None:  # a bare _reset call (no env, no spec): the distance's shape
            return torch.zeros_like(d)
        spec = parent.full_reward_spec[self.reward_key]
        return torch.zeros(spec.shape, dtype=spec.dtype, device=d.device)

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        z_goal = tensordict.get(self.goal_latent_key, None)
        if z_goal is None:
            z_goal = self._goal_latent(tensordict, remembered=True)
        d_prev = tensordict.get(self.distance_key, None)
        if d_prev is None and self.mode == "potential":
            obs = self._get(tensordict, self.in_key, "observation")
            d_prev = self.latent_distance(self.encode(obs, self.in_key), z_goal)
        obs_next = self._get(next_tensordict, self.in_key, "observation")
        d_next = self.latent_distance(self.encode(obs_next, self.in_key), z_goal)
        self._write_rewards(next_tensordict, self._shaping(d_prev, d_next))
        next_tensordict.set(self.goal_latent_key, z_goal)
        next_tensordict.set(self.distance_key, d_next)
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "LatentDistanceReward needs the tensordicts at t and t+1: it runs in env.step / "
            "env.reset, or as transform(td) on a tensordict holding a 'next' entry"
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel transitions ``(o_t, o_{t+1})`` held in ``tensordict`` and ``"next"``."""
        next_td = self._get(tensordict, "next", "sub-tensordict")
        z_goal = self._goal_latent(tensordict)
        obs_next = self._get(next_td, self.in_key, "observation")
        d_next = self.latent_distance(self.encode(obs_next, self.in_key), z_goal)
        d_prev = None
        if self.mode == "potential":
            obs = self._get(tensordict, self.in_key, "observation")
            d_prev = self.latent_distance(self.encode(obs, self.in_key), z_goal)
        self._write_rewards(next_td, self._shaping(d_prev, d_next))
        next_td.set(self.distance_key, d_next)
        return tensordict

    # ------------------------------------------------------------------ specs
    def _parent_observation_spec(self) -> Composite:
        parent = self.parent
        if parent is None:
            raise RuntimeError("LatentDistanceReward: specs need a parent env")
        return parent.full_observation_spec

    def _new_specs(self, observation_spec: Composite) -> dict:
        keys = set(observation_spec.keys(True, True))
        if self.in_key not in keys:
            raise KeyError(
                f"LatentDistanceReward: key {_key_str(self.in_key)} is not in the env's "
                f"observation spec (keys: {sorted(map(str, keys))})"
            )
        if self.goal_key not in keys and self.goal_key in observation_spec.keys(True):
            # else the goal would be declared in the state spec over the env's own sub-spec
            raise KeyError(
                f"LatentDistanceReward: goal_key {_key_str(self.goal_key)} names a sub-spec of "
                f"the env's observation spec, not an observation "
                f"(leaf keys: {sorted(map(str, keys))})"
            )
        in_spec = observation_spec[self.in_key]
        batch_dims = len(observation_spec.shape)  # the env's batch dims
        latent = self._caller.latent_spec(self.encoder, in_spec, self.in_key, batch_dims)
        batch = latent.shape[:-1]
        reward_spec = self.parent.full_reward_spec[self.reward_key]
        specs = {
            self.goal_latent_key: latent,
            self.distance_key: Unbounded(
                shape=(*batch, 1), dtype=torch.float32, device=latent.device
            ),
            self.out_key: Unbounded(
                shape=reward_spec.shape, dtype=reward_spec.dtype, device=reward_spec.device
            ),
        }
        if self.goal_key in keys:
            goal_spec = observation_spec[self.goal_key]
            self._caller.event_shape(goal_spec.shape, goal_spec.dtype, self.goal_key, batch_dims)
        return specs

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key, spec in self._new_specs(self._parent_observation_spec()).items():
            observation_spec[key] = spec
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        parent_obs = self._parent_observation_spec()
        specs = self._new_specs(parent_obs)
        state_spec = input_spec.get("full_state_spec", None)
        if state_spec is None:
            state_spec = Composite(shape=input_spec.shape, device=input_spec.device)
        state_spec[self.goal_latent_key] = specs[self.goal_latent_key]
        state_spec[self.distance_key] = specs[self.distance_key]
        if self.goal_key not in parent_obs.keys(True, True) and self._writes_goal_observation():
            # the goal observation is given at reset: declare it so reset receives it
            state_spec[self.goal_key] = parent_obs[self.in_key].clone()
        input_spec["full_state_spec"] = state_spec
        return input_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(in_key={self.in_key!r}, goal_key={self.goal_key!r}, "
            f"mode={self.mode!r}, scale={self.scale}, gamma={self.gamma}, "
            f"distance={self.distance!r}, "
            f"replace_reward={self.replace_reward}, out_key={self.out_key!r})"
        )
