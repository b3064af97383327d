"""``PPOConfig``: PPO's hyper-parameters, validated, and the device resolver.

Defaults are SB3's PPO defaults with write-up 001's overrides (``learning_rate=1e-4``,
``batch_size=1024``): 2048 frames per batch, 10 epochs, gamma 0.99, lambda 0.95, clip 0.2,
value loss MSE times 0.5, no entropy bonus, gradient norm clipped at 0.5, normalised
advantages, Adam eps 1e-5, no annealing.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from trl_staterep.validation import check_bool, check_choice, check_int, check_number

__all__ = ["BACKENDS", "COLLECTORS", "CRITIC_LOSSES", "PPOConfig", "resolve_device"]

BACKENDS = ("direct", "process", "ray")
COLLECTORS = ("lean", "torchrl")
CRITIC_LOSSES = ("l2", "l1", "smooth_l1")
# Old names of PPOConfig keys: read, with a DeprecationWarning, as the new ones.
_RENAMED = {"separate_losses": "critic_detach"}


@dataclass
class PPOConfig:
    """PPO hyper-parameters (one Hydra ``ppo`` node maps onto it; unknown keys are refused).

    Args:
        total_frames: env steps to collect (write-up 001: 100k).
        frames_per_batch: env steps per PPO batch (SB3 ``n_steps``).
        minibatch_size: frames per gradient step (SB3 ``batch_size``).
        epochs: passes over each batch.
        gamma: discount.
        gae_lambda: GAE lambda.
        clip_epsilon: PPO ratio clip.
        lr: Adam learning rate of the actor and critic.
        encoder_lr: learning rate of the fine-tuned encoder and of the auxiliary loss's own
            parameters (e.g. the decoder); ``None`` uses ``lr``.
        adam_eps: Adam epsilon (SB3: 1e-5).
        weight_decay: Adam weight decay.
        max_grad_norm: gradient-norm clip, applied per parameter group (policy/critic, and
            encoder + auxiliary), so a large auxiliary loss cannot shrink the policy's step;
            ``None`` disables clipping.
        entropy_coeff: entropy bonus weight (SB3: 0).
        critic_coeff: value loss weight (SB3 ``vf_coef``: 0.5).
        loss_critic_type: ``"l2"`` (MSE, SB3), ``"l1"`` or ``"smooth_l1"``.
        normalize_advantage: normalise advantages per minibatch (SB3: yes).
        clip_value: clip the value prediction around the rollout's (SB3 ``clip_range_vf``):
            the value of the batch's first epoch, kept through its later epochs although
            the advantages are computed again each epoch with the current critic.
        anneal_lr: decay the learning rates linearly to 0 over training: over the updates
            the run really does, counted from the frames a batch really holds (TorchRL
            rounds ``frames_per_batch`` up to a multiple of a batched env's size).
        anneal_clip_epsilon: decay ``clip_epsilon`` linearly to 0 over training (as
            ``anneal_lr``).
        critic_detach: the value head sees a detached latent, so the critic loss does not
            train a trunk shared with the policy (:class:`~trl_staterep.rl.update.PPOUpdate`).
            The old key ``separate_losses`` is read as this one (deprecated).
        aux_loss_weight: weight of the auxiliary loss terms.
        num_collectors: collector processes (1: collect in this process).
        backend: ``"direct"`` (one process), ``"process"`` (``num_collectors`` processes) or
            ``"ray"`` (TorchRL's ``RayCollector``; needs ``ray``).
        sync: with several collectors, wait for all of them each batch.
        collector: ``"lean"`` (default: :class:`~trl_staterep.rl.lean.LeanCollector`, the
            same batches as TorchRL's ``Collector`` bit for bit, stepping raw tensors; the whole
            PPO loop 2.3-2.9x faster on PointMassPush state, ``results/ppo_sb3_benchmark.md``
            session 11); where a stack is not supported, e.g. a shared-trunk policy or
            ``backend="process"``, the ``Collector`` runs and the reason is logged) or
            ``"torchrl"`` (always TorchRL's ``Collector``).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (a GPU when present).
        checkpoint_every: write a checkpoint every this many batches (0: only at the end)
            when ``train_ppo`` has a ``checkpoint_dir``. Each one written before the last
            batch (direct backend) restarts the running episodes, so a resume from it is
            bit-identical; an episode longer than the steps each env takes in
            ``checkpoint_every`` batches then never ends. Without a ``checkpoint_dir`` nothing is written
            and no episode is cut.
        success_threshold: an episode counts as a success when its summed reward exceeds
            this (KukaGrasp: reward 1 on a grasp, so 0.5 makes the success rate the mean
            episode reward); ``None`` logs no success rate.
        seed: seed of torch and of the collector's envs.

    Example:
        >>> PPOConfig(total_frames=4096).num_batches
        2
        >>> PPOConfig(gamma=1.5)
        Traceback (most recent call last):
        ...
        ValueError: PPOConfig: gamma must be a finite number in [0.0, 1.0], got 1.5
    """

    total_frames: int = 100_000
    frames_per_batch: int = 2048
    minibatch_size: int = 1024
    epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    lr: float = 1e-4
    encoder_lr: float | None = None
    adam_eps: float = 1e-5
    weight_decay: float = 0.0
    max_grad_norm: float | None = 0.5
    entropy_coeff: float = 0.0
    critic_coeff: float = 0.5
    loss_critic_type: str = "l2"
    normalize_advantage: bool = True
    clip_value: float | None = None
    anneal_lr: bool = False
    anneal_clip_epsilon: bool = False
    critic_detach: bool = False
    aux_loss_weight: float = 1.0
    num_collectors: int = 1
    backend: str = "direct"
    sync: bool = True
    collector: str = "lean"
    device: str = "cpu"
    checkpoint_every: int = 10
    success_threshold: float | None = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        own = "PPOConfig"
        for name in (
            "total_frames",
            "frames_per_batch",
            "minibatch_size",
            "epochs",
            "num_collectors",
        ):
            check_int(name, getattr(self, name), 1, owner=own)
        check_int("checkpoint_every", self.checkpoint_every, 0, owner=own)
        check_int("seed", self.seed, 0, owner=own)  # gymnasium refuses negative seeds
        for name, lo, hi in (
            ("gamma", 0.0, 1.0),
            ("gae_lambda", 0.0, 1.0),
            ("clip_epsilon", 0.0, 1.0),
        ):
            check_number(name, getattr(self, name), lo, hi, owner=own)
        if self.clip_epsilon >= 1.0:
            # TorchRL clips the log-ratio at log1p(-eps): -inf at 1, NaN above, and the first
            # update then failed as a "non-finite loss" that blamed the learning rate
            raise ValueError(
                f"{own}.clip_epsilon must be a finite number in [0.0, 1.0), got "
                f"{self.clip_epsilon!r} (the ratio is clipped to [1 - eps, 1 + eps])"
            )
        for name in (
            "lr",
            "adam_eps",
            "weight_decay",
            "entropy_coeff",
            "critic_coeff",
            "aux_loss_weight",
        ):
            check_number(name, getattr(self, name), 0.0, owner=own)
        for name in ("encoder_lr", "max_grad_norm", "clip_value"):
            check_number(name, getattr(self, name), 0.0, owner=own, allow_none=True)
        check_number("success_threshold", self.success_threshold, owner=own, allow_none=True)
        if self.minibatch_size > self.frames_per_batch:
            raise ValueError(
                f"PPOConfig.minibatch_size ({self.minibatch_size}) must not exceed "
                f"frames_per_batch ({self.frames_per_batch})"
            )
        check_choice("loss_critic_type", self.loss_critic_type, CRITIC_LOSSES, owner=own)
        check_choice("backend", self.backend, BACKENDS, owner=own)
        check_choice("collector", self.collector, COLLECTORS, owner=own)
        if self.backend == "direct" and self.num_collectors != 1:
            raise ValueError(
                f"PPOConfig: backend='direct' collects in this process; num_collectors must be "
                f"1 (got {self.num_collectors}); use backend='process' for several"
            )
        for name in (
            "normalize_advantage",
            "anneal_lr",
            "anneal_clip_epsilon",
            "critic_detach",
            "sync",
        ):
            check_bool(name, getattr(self, name), owner=own)
        if not isinstance(self.device, str):
            raise ValueError(f"PPOConfig.device must be a string, got {self.device!r}")

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | PPOConfig) -> PPOConfig:
        """Build from a mapping (a Hydra ``DictConfig`` works); unknown keys raise ValueError.

        The old key ``separate_losses`` is read as ``critic_detach`` (DeprecationWarning).

        Example:
            >>> PPOConfig.from_dict({"total_frames": 4096, "lr": 3e-4}).minibatch_size
            1024
        """
        if isinstance(cfg, PPOConfig):
            return cfg
        if not isinstance(cfg, Mapping):
            raise TypeError(f"PPOConfig.from_dict needs a mapping, got {type(cfg).__name__}")
        values = {k: cfg[k] for k in cfg}
        for old, new in _RENAMED.items():
            if old not in values:
                continue
            value = values.pop(old)
            if new in values and values[new] != value:
                raise ValueError(
                    f"PPOConfig: {old!r} is the old name of {new!r}, and the two disagree "
                    f"({old}={value!r}, {new}={values[new]!r}); give only {new!r}"
                )
            warnings.warn(
                f"PPOConfig: key {old!r} is deprecated; use {new!r}",
                DeprecationWarning,
                stacklevel=2,
            )
            values[new] = value
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"PPOConfig: unknown key(s) {unknown}; accepted: {sorted(names)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def num_batches(self) -> int:
        """Batches of exactly ``frames_per_batch`` frames (a batched env whose size does not
        divide it gets larger batches from TorchRL, so there may be fewer)."""
        return math.ceil(self.total_frames / self.frames_per_batch)

    @property
    def updates_per_batch(self) -> int:
        """Minibatch updates of a batch of exactly ``frames_per_batch`` frames (a larger,
        rounded-up batch may have more)."""
        return self.epochs * math.ceil(self.frames_per_batch / self.minibatch_size)


def resolve_device(device: str | torch.device) -> torch.device:
    """``"auto"`` -> the first CUDA device when present, else CPU; anything else as given.

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    from trl_staterep.validation import check_device

    return check_device("device", device)
