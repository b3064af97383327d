"""PPO training loop: TorchRL ``Collector`` + GAE (recomputed each epoch) + ``ClipPPOLoss``.

The loop follows TorchRL's ``sota-implementations/ppo`` recipes: a ``Collector`` gathers
``frames_per_batch`` frames, then for each of ``epochs`` epochs GAE is recomputed with the
current critic, the batch goes into a ``TensorDictReplayBuffer(LazyTensorStorage,
SamplerWithoutReplacement)`` and every minibatch takes one Adam step on
``loss_objective + loss_critic + loss_entropy`` (+ the auxiliary loss, see below).

Where the gradients go (joint fine-tuning) is decided in one place, :func:`_total_loss`:

- the PPO terms train the actor, the critic and -- when the models share an encoder
  (``ActorValueOperator``) -- the encoder; ``separate_losses=True`` (critic detach) makes
  ``ClipPPOLoss`` stop the critic term at the shared module, so only the policy term and the
  auxiliary term train the encoder;
- the auxiliary loss (e.g. the VAE loss on the same minibatch's pixels) is a callable
  ``batch -> TensorDict`` whose ``loss_*`` entries are added, times ``aux_loss_weight``.

Defaults are SB3's PPO defaults with write-up 001's overrides (``learning_rate=1e-4``,
``batch_size=1024``): 2048 frames per batch, 10 epochs, gamma 0.99, lambda 0.95, clip 0.2,
value loss MSE times 0.5, no entropy bonus, gradient norm clipped at 0.5, normalised
advantages, Adam eps 1e-5, no annealing.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torch import nn

from trl_staterep.modules.checkpoint import atomic_torch_save
from trl_staterep.transforms.image import to_float_chw

__all__ = [
    "PPOConfig",
    "PPOResult",
    "RepresentationAuxLoss",
    "EpisodeStatsEnvFactory",
    "add_episode_stats",
    "load_ppo_checkpoint",
    "make_ppo_loss",
    "resolve_device",
    "train_ppo",
]

CHECKPOINT_FORMAT = "trl_staterep.ppo"
CHECKPOINT_NAME = "ppo_last.pt"
BACKENDS = ("direct", "process", "ray")
_CRITIC_LOSSES = ("l2", "l1", "smooth_l1")
_PPO_TERMS = ("loss_objective", "loss_critic", "loss_entropy")
_DIAGNOSTICS = ("entropy", "kl_approx", "clip_fraction", "explained_variance", "ESS")


# ---------------------------------------------------------------------- config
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
        clip_value: clip the value prediction around the old one (SB3 ``clip_range_vf``).
        anneal_lr: decay the learning rates linearly to 0 over training.
        anneal_clip_epsilon: decay ``clip_epsilon`` linearly to 0 over training.
        separate_losses: critic detach: the critic loss does not train a shared encoder.
        aux_loss_weight: weight of the auxiliary loss terms.
        num_collectors: collector processes (1: collect in this process).
        backend: ``"direct"`` (one process), ``"process"`` (``num_collectors`` processes) or
            ``"ray"`` (TorchRL's ``RayCollector``; needs ``ray``).
        sync: with several collectors, wait for all of them each batch.
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (a GPU when present).
        checkpoint_every: write a checkpoint every this many batches (0: only at the end).
        success_threshold: an episode counts as a success when its summed reward exceeds
            this (KukaGrasp: reward 1 on a grasp, so 0.5 makes the success rate the mean
            episode reward); ``None`` logs no success rate.
        seed: seed of torch and of the collector's envs.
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
    separate_losses: bool = False
    aux_loss_weight: float = 1.0
    num_collectors: int = 1
    backend: str = "direct"
    sync: bool = True
    device: str = "cpu"
    checkpoint_every: int = 10
    success_threshold: float | None = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        def pos_int(name: str, minimum: int = 1) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
                raise ValueError(f"PPOConfig.{name} must be an int >= {minimum}, got {v!r}")

        def number(name: str, lo: float | None = None, hi: float | None = None, none=False):
            v = getattr(self, name)
            if v is None and none:
                return
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PPOConfig.{name} must be a finite number, got {v!r}")
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ValueError(f"PPOConfig.{name} must lie in [{lo}, {hi}], got {v!r}")

        for name in (
            "total_frames",
            "frames_per_batch",
            "minibatch_size",
            "epochs",
            "num_collectors",
        ):
            pos_int(name)
        pos_int("checkpoint_every", 0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"PPOConfig.seed must be an int, got {self.seed!r}")
        number("gamma", 0.0, 1.0)
        number("gae_lambda", 0.0, 1.0)
        number("clip_epsilon", 0.0, 10.0)
        number("lr", 0.0)
        number("encoder_lr", 0.0, none=True)
        number("adam_eps", 0.0)
        number("weight_decay", 0.0)
        number("max_grad_norm", 0.0, none=True)
        number("entropy_coeff", 0.0)
        number("critic_coeff", 0.0)
        number("clip_value", 0.0, none=True)
        number("aux_loss_weight", 0.0)
        number("success_threshold", none=True)
        if self.minibatch_size > self.frames_per_batch:
            raise ValueError(
                f"PPOConfig.minibatch_size ({self.minibatch_size}) must not exceed "
                f"frames_per_batch ({self.frames_per_batch})"
            )
        if self.loss_critic_type not in _CRITIC_LOSSES:
            raise ValueError(
                f"PPOConfig.loss_critic_type must be one of {_CRITIC_LOSSES}, got "
                f"{self.loss_critic_type!r}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"PPOConfig.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "direct" and self.num_collectors != 1:
            raise ValueError(
                f"PPOConfig: backend='direct' collects in this process; num_collectors must be "
                f"1 (got {self.num_collectors}); use backend='process' for several"
            )
        for name in (
            "normalize_advantage",
            "anneal_lr",
            "anneal_clip_epsilon",
            "separate_losses",
            "sync",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PPOConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if not isinstance(self.device, str):
            raise ValueError(f"PPOConfig.device must be a string, got {self.device!r}")

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | PPOConfig) -> PPOConfig:
        """Build from a mapping (a Hydra ``DictConfig`` works); unknown keys raise ValueError.

        Example:
            >>> PPOConfig.from_dict({"total_frames": 4096, "lr": 3e-4}).minibatch_size
            1024
        """
        if isinstance(cfg, PPOConfig):
            return cfg
        if not isinstance(cfg, Mapping):
            raise TypeError(f"PPOConfig.from_dict needs a mapping, got {type(cfg).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - names)
        if unknown:
            raise ValueError(f"PPOConfig: unknown key(s) {unknown}; accepted: {sorted(names)}")
        return cls(**{k: cfg[k] for k in cfg})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def num_batches(self) -> int:
        return math.ceil(self.total_frames / self.frames_per_batch)

    @property
    def updates_per_batch(self) -> int:
        return self.epochs * math.ceil(self.frames_per_batch / self.minibatch_size)


def resolve_device(device: str | torch.device) -> torch.device:
    """``"auto"`` -> the first CUDA device when present, else CPU; anything else as given."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


# ---------------------------------------------------------------------- env helpers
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
    """

    def __init__(self, env_fn: Callable[[], Any]):
        self.env_fn = env_fn

    def __call__(self):
        import trl_staterep  # noqa: F401  (registers the gymnasium ids in spawned workers)

        return add_episode_stats(self.env_fn())


# ---------------------------------------------------------------------- auxiliary loss
class RepresentationAuxLoss(nn.Module):
    """Adapt a representation loss (e.g. ``VAELoss``) to PPO minibatches.

    PPO minibatches hold uint8 HWC ``pixels``; the representation losses take float CHW in
    ``[0, 1]``. This converts the frames and calls the loss on ``TensorDict({loss_key: x})``.
    Its parameters (the decoder; the encoder is shared with the policy) are trained by
    :func:`train_ppo` at the encoder learning rate, and ``step()`` advances the loss's
    schedules (e.g. a beta ramp) once per update.

    Args:
        loss: a ``LossModule`` returning ``loss_*`` terms.
        in_key: the minibatch key holding the frames.
        loss_key: the key the loss reads.
        posterior_keys: ``(loc_key, scale_key | None)``: minibatch keys where the policy's
            shared trunk (``train_ppo(..., operator=...)``) wrote the encoder's posterior
            in this update's graph; the loss (one with ``set_keys(loc=, scale=)``, e.g.
            ``VAELoss``) then decodes them instead of encoding the frames a second time.
            None: the loss encodes the frames itself.

    Example:
        >>> from trl_staterep.modules.builder import build_decoder, build_encoder
        >>> from trl_staterep.objectives.vae import VAELoss
        >>> cfg = {"family": "conv", "latent_dim": 4, "image_size": 16}
        >>> aux = RepresentationAuxLoss(VAELoss(build_encoder(cfg), build_decoder(cfg), beta=0.1))
        >>> td = TensorDict({"pixels": torch.zeros(8, 16, 16, 3, dtype=torch.uint8)}, [8])
        >>> sorted(k for k in aux(td).keys() if k.startswith("loss_"))
        ['loss_kl', 'loss_reconstruction']
    """

    def __init__(
        self,
        loss: nn.Module,
        in_key: NestedKey = "pixels",
        loss_key: NestedKey = "pixels",
        posterior_keys: tuple[NestedKey, NestedKey | None] | None = None,
    ):
        super().__init__()
        self.loss = loss
        self.in_key = in_key
        self.loss_key = loss_key
        self.posterior_keys = None if posterior_keys is None else tuple(posterior_keys)
        if self.posterior_keys is not None:
            fields = getattr(getattr(loss, "_AcceptedKeys", None), "__dataclass_fields__", {})
            if "loc" not in fields or "scale" not in fields or len(self.posterior_keys) != 2:
                raise ValueError(
                    f"RepresentationAuxLoss: posterior_keys=(loc_key, scale_key) needs a loss "
                    f"that reads a precomputed posterior (set_keys(loc=, scale=), e.g. VAELoss); "
                    f"got {type(loss).__name__} and {posterior_keys!r}"
                )
            loss.set_keys(
                loc="posterior_loc",
                scale=None if self.posterior_keys[1] is None else "posterior_scale",
            )

    @property
    def in_keys(self) -> list[NestedKey]:
        """The minibatch keys this loss reads (``train_ppo`` keeps them for the updates)."""
        return [self.in_key]

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        x = batch.get(self.in_key, None)
        if x is None:
            raise KeyError(
                f"RepresentationAuxLoss: key {self.in_key!r} not in the PPO minibatch (keys: "
                f"{sorted(map(str, batch.keys(True, True)))})"
            )
        x = to_float_chw(x, key=self.in_key)
        td = TensorDict({self.loss_key: x}, batch_size=x.shape[:-3])
        if self.posterior_keys is not None:
            for name, key in zip(("posterior_loc", "posterior_scale"), self.posterior_keys, strict=True):
                if key is None:
                    continue
                v = batch.get(key, None)
                if v is None:
                    raise KeyError(
                        f"RepresentationAuxLoss: posterior key {key!r} not in the minibatch; "
                        "train_ppo writes it when given operator= (the shared trunk)."
                    )
                if torch.is_grad_enabled() and not v.requires_grad:
                    # A rollout's stored latent has no graph: using it would silently stop
                    # the auxiliary loss from training the encoder.
                    raise ValueError(
                        f"RepresentationAuxLoss: posterior key {key!r} carries no gradient, so "
                        "it was not computed by the encoder in this update (a stale rollout "
                        "value?); pass operator= to train_ppo, or posterior_keys=None."
                    )
                td.set(name, v)
        return self.loss(td)

    def step(self, n: int = 1) -> None:
        if hasattr(self.loss, "step"):
            self.loss.step(n)


def _update_keys(
    loss_module: nn.Module, advantage: nn.Module, aux_loss, trunk: nn.Module | None = None
) -> list | None:
    """The batch entries the PPO updates read, or None (keep all) for an opaque aux loss.

    A frozen-encoder batch also carries the frames (``pixels`` and ``("next", "pixels")``,
    ~14 kB a step at 48x48) that no update reads; copying them into the replay buffer every
    epoch and out of it every minibatch is ~5 % of a frame's cost.
    """
    keys = {*loss_module.in_keys, *advantage.in_keys}
    if trunk is not None:
        keys.update(trunk.in_keys)
    if aux_loss is not None:
        aux_keys = getattr(aux_loss, "in_keys", None)
        if aux_keys is None:
            return None
        keys.update(aux_keys)
    return sorted(keys, key=str)


# ---------------------------------------------------------------------- results / checkpoints
@dataclass
class PPOResult:
    """What :func:`train_ppo` returns.

    Attributes:
        frames: env frames collected in total (resumed runs included).
        batches: PPO batches done.
        updates: gradient steps done.
        checkpoint: path of the last checkpoint, or None.
        last_metrics: the metrics logged for the last batch.
        frames_per_second: frames / wall-clock seconds of this call (collect + update).
    """

    frames: int
    batches: int
    updates: int
    checkpoint: str | None
    last_metrics: dict[str, float] = field(default_factory=dict)
    frames_per_second: float = float("nan")


def _atomic_save(payload: dict, path: Path) -> None:
    atomic_torch_save(payload, path)


def _cpu_state(module: nn.Module) -> dict[str, Any]:
    # Extra state (e.g. a loss's schedule step) is plain data and stays as it is.
    return {
        k: v.detach().cpu() if isinstance(v, torch.Tensor) else v
        for k, v in module.state_dict().items()
    }


def load_ppo_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by :func:`train_ppo`.

    Returns:
        The payload: ``actor``, ``critic``, ``aux`` and ``optimizer`` state dicts, ``frames``,
        ``batches``, ``updates``, ``logger_step``, ``config``, ``rng``.

    Raises:
        FileNotFoundError: no file.
        ValueError: an unreadable file or one that is not a PPO checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_ppo_checkpoint: no PPO checkpoint at {str(path)!r}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises several types for a corrupt file
        raise ValueError(f"load_ppo_checkpoint: {str(path)!r} is not readable: {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"load_ppo_checkpoint: {str(path)!r} is not a trl_staterep PPO checkpoint")
    return payload


def _load_module(module: nn.Module, state: Mapping[str, Any], what: str, path: Path) -> None:
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise ValueError(
            f"train_ppo: the checkpoint {str(path)!r} does not fit this run's {what} (were the "
            f"models built with another architecture, encoder or latent size?): {err}"
        ) from err


# ---------------------------------------------------------------------- the loop
def _make_collector(env_fn: Callable, actor, cfg: PPOConfig, device: torch.device, frames: int):
    from torchrl.collectors import Collector

    kwargs = dict(
        frames_per_batch=cfg.frames_per_batch,
        total_frames=frames,
        policy_device=device,
        storing_device=device,
        env_device="cpu",
        # Our policies are not recurrent: nothing to register, and no FutureWarning.
        auto_register_policy_transforms=False,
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


def _param_groups(
    loss_module: nn.Module,
    aux_loss,
    encoder: nn.Module | None,
    cfg: PPOConfig,
    trunk: nn.Module | None = None,
):
    enc_ids = {id(p) for p in encoder.parameters()} if encoder is not None else set()
    policy, rep, seen = [], [], set()
    # The trunk first: a loss on the full networks lists the shared trunk first too, so a
    # checkpoint's optimiser state fits either way of running the update.
    shared = list(trunk.parameters()) if trunk is not None else []
    for p in [*shared, *loss_module.parameters()]:
        if p.requires_grad and id(p) not in seen:
            seen.add(id(p))
            (rep if id(p) in enc_ids else policy).append(p)
    if isinstance(aux_loss, nn.Module):
        for p in aux_loss.parameters():
            # Shared encoder weights are already in; the rest (a decoder) is the aux's own.
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                rep.append(p)
    groups = [{"params": policy, "lr": cfg.lr, "name": "policy"}]
    if rep:
        lr = cfg.encoder_lr if cfg.encoder_lr is not None else cfg.lr
        groups.append({"params": rep, "lr": lr, "name": "encoder"})
    for g in groups:
        g["base_lr"] = g["lr"]
    return groups


def _episode_metrics(data: TensorDictBase, threshold: float | None) -> dict[str, float]:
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


def _total_loss(
    loss_td: TensorDictBase, aux_td: TensorDictBase | None, aux_weight: float
) -> tuple[torch.Tensor, TensorDict]:
    """Sum the PPO terms and the weighted auxiliary ``loss_*`` terms (one place for the mix)."""
    terms = TensorDict({k: loss_td[k] for k in _PPO_TERMS if k in loss_td.keys()}, [])
    total = sum(terms.values())
    if aux_td is not None:
        for key in aux_td.keys():
            if isinstance(key, str) and key.startswith("loss_"):
                terms[f"aux_{key}"] = aux_td[key] * aux_weight
                total = total + terms[f"aux_{key}"]
    return total, terms


def _check_finite(
    terms: TensorDictBase,
    frames: int,
    batch: int,
    epoch: int,
    minibatch: int,
    update: int,
    checkpoint: str | None,
) -> None:
    """Stop before the update if any loss term is NaN/inf (one sync for all terms)."""
    values = torch.stack([v.detach().float().reshape(()) for v in terms.values()])
    if bool(torch.isfinite(values).all()):
        return
    bad = ", ".join(
        f"{k}={float(v):.4g}"
        for k, v in zip(terms.keys(), values, strict=True)
        if not math.isfinite(float(v))
    )
    last = f"last good checkpoint: {checkpoint}" if checkpoint else "no checkpoint was written yet"
    raise FloatingPointError(
        f"train_ppo: non-finite loss at step {frames} (frames collected; PPO batch {batch}, "
        f"epoch {epoch}, minibatch {minibatch}, update {update}): {bad}. Training stopped before "
        f"this update, so no weights were changed; {last}. Lower the learning rate or the "
        "auxiliary loss weight, or check the observations for NaN."
    )


class StepValues:
    """``V(s_t)`` and ``V(s_{t+1})`` for GAE with one critic pass over the distinct frames.

    Along a collected trajectory ``("next", obs)`` at step ``t`` is the root ``obs`` at
    ``t + 1`` unless the episode ended at ``t`` (or ``t`` is the batch's last step), so the
    next-state values are the state values shifted by one step, and the critic only runs on
    the few next states that are not also root states: ~1.05 instead of 2 critic passes per
    step, which matters when the critic is a pixel encoder (fine-tuning, the CNN baseline),
    evaluated again every epoch. :meth:`plan` checks, once per batch, that the shifted
    frames really are equal and that the last dimension is time; when not, ``__call__``
    runs the critic on both (TorchRL's GAE does the same).

    Args:
        critic: the value module (reads ``critic.in_keys``, writes ``value_key``).
        value_key: the critic's output key.
        done_key: the end-of-episode flag under ``"next"``.

    Example:
        >>> from tensordict.nn import TensorDictModule
        >>> critic = TensorDictModule(nn.Linear(2, 1), ["obs"], ["state_value"])
        >>> obs = torch.randn(6, 2)
        >>> done = torch.tensor([0, 0, 1, 0, 0, 0], dtype=torch.bool)[:, None]
        >>> nxt = torch.cat([obs[1:], torch.randn(1, 2)]); nxt[2] = torch.randn(2)
        >>> td = TensorDict({"obs": obs, "next": {"obs": nxt, "done": done}}, [6], names=["time"])
        >>> sv = StepValues(critic)
        >>> sv.plan(td), sv.critic_rows  # every root frame + 2 next frames (episode end, last)
        (True, 8)
        >>> td = sv(td)
        >>> torch.allclose(td["next", "state_value"], critic(td["next"].clone())["state_value"])
        True
    """

    def __init__(
        self, critic, value_key: NestedKey = "state_value", done_key: NestedKey = "done"
    ) -> None:
        self.critic = critic
        self.value_key = value_key
        self.done_key = done_key
        self._need: torch.Tensor | None = None
        self.critic_rows = 0

    def plan(self, data: TensorDictBase) -> bool:
        """Find the next states to evaluate; False (no reuse) unless the layout allows it."""
        self._need = None
        names = data.names if data.batch_dims else None
        if not names or names[-1] != "time" or data.shape[-1] < 2:
            return False
        done = data.get(("next", self.done_key), None)
        if done is None:
            return False
        done = done.reshape(data.shape)
        same = ~done[..., :-1]
        keys = list(self.critic.in_keys)
        present = set(data.keys(True))
        if any(k not in present or unravel_key(("next", k)) not in present for k in keys):
            return False
        later = data.select(*keys)[..., 1:]  # root states from t + 1 on
        nexts = data.get("next").select(*keys)[..., :-1]
        if not all(torch.equal(later.get(k)[same], nexts.get(k)[same]) for k in keys):
            return False
        need = done.clone()
        need[..., -1] = True
        self._need = need
        self.critic_rows = int(data.numel() + need.sum())
        return True

    def __call__(self, data: TensorDictBase) -> TensorDictBase:
        keys = list(self.critic.in_keys)
        values = self.critic(data.select(*keys).clone(False)).get(self.value_key)
        if self._need is None or self._need.shape != data.shape:
            nxt = self.critic(data.get("next").select(*keys).clone(False)).get(self.value_key)
        else:
            nxt = torch.empty_like(values)
            nxt[..., :-1, :] = values[..., 1:, :]
            idx = self._need.nonzero(as_tuple=True)
            sub = data.get("next").select(*keys)[idx]
            nxt[idx] = self.critic(sub.clone(False)).get(self.value_key)
        data.set(self.value_key, values)
        data.set(("next", self.value_key), nxt)
        return data


class _Detach(nn.Module):
    def forward(self, *xs: torch.Tensor):
        return xs[0].detach() if len(xs) == 1 else tuple(x.detach() for x in xs)


def _heads(operator, critic_detach: bool):
    """The policy and value heads of an ``ActorValueOperator`` (critic detach in front)."""
    from tensordict.nn import TensorDictSequential
    from torchrl.modules import ActorValueOperator

    if not isinstance(operator, ActorValueOperator):
        raise TypeError(
            f"operator must be the torchrl ActorValueOperator the actor and critic view, got "
            f"{type(operator).__name__}"
        )
    actor_head, value_head = operator.get_policy_head(), operator.get_value_head()
    if critic_detach:
        keys = list(value_head.in_keys)
        value_head = TensorDictSequential(
            TensorDictModule(_Detach(), in_keys=keys, out_keys=keys), value_head
        )
    return actor_head, value_head


def make_ppo_loss(actor, critic, cfg: PPOConfig | Mapping[str, Any], *, operator=None):
    """The ``ClipPPOLoss`` and the ``GAE`` module :func:`train_ppo` uses, from ``cfg``.

    ``cfg.separate_losses`` (critic detach) is where joint fine-tuning decides whether the
    critic loss reaches an encoder shared through an ``ActorValueOperator``.

    With ``operator`` (the ``ActorValueOperator`` that ``actor`` and ``critic`` view), the
    loss is built on its policy and value *heads*: the caller runs the shared trunk
    (``operator.module[0]``) once per minibatch and the loss reads its output, where the full
    actor and critic would each run the trunk again (an encoder's forward and backward
    twice). Critic detach then detaches the trunk output in front of the value head. The
    gradients are those of the full networks. GAE always uses the full ``critic``.

    Returns:
        ``(loss_module, advantage_module)``.

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from trl_staterep.rl.models import make_ppo_models
        >>> m = make_ppo_models(make_env("PointMassPush", image_size=36), "cnn")
        >>> loss, gae = make_ppo_loss(m.actor, m.critic, PPOConfig())
        >>> type(loss).__name__, loss.tensor_keys.sample_log_prob
        ('ClipPPOLoss', 'action_log_prob')
    """
    from torchrl.objectives import ClipPPOLoss

    cfg = PPOConfig.from_dict(cfg)
    loss_actor, loss_critic = actor, critic
    if operator is not None:
        loss_actor, loss_critic = _heads(operator, cfg.separate_losses)
    loss_module = ClipPPOLoss(
        actor_network=loss_actor,
        critic_network=loss_critic,
        clip_epsilon=cfg.clip_epsilon,
        entropy_bonus=True,
        entropy_coeff=cfg.entropy_coeff,
        critic_coeff=cfg.critic_coeff,
        loss_critic_type=cfg.loss_critic_type,
        normalize_advantage=cfg.normalize_advantage,
        separate_losses=cfg.separate_losses,
        clip_value=cfg.clip_value,
    )
    return loss_module, _gae(cfg, critic)


def _gae(cfg: PPOConfig, critic):
    """GAE from ``cfg``; ``critic=None`` reads ``state_value`` / ``("next", "state_value")``."""
    from torchrl.objectives.value import GAE

    return GAE(
        gamma=cfg.gamma,
        lmbda=cfg.gae_lambda,
        value_network=critic,
        average_gae=False,
        # torchrl 0.14 defaults to the per-step Python loop: 15 ms per 2048-step batch
        # against 0.5 ms vectorised (same values to 3e-6), paid every epoch.
        vectorized=True,
        skip_existing=False,
        device=resolve_device(cfg.device),
    )


def train_ppo(
    env_fn: Callable[[], Any],
    actor,
    critic,
    cfg: PPOConfig | Mapping[str, Any],
    logger=None,
    aux_loss: Callable[[TensorDictBase], TensorDictBase] | None = None,
    *,
    encoder: nn.Module | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    resume: bool = False,
    on_batch: Callable[[TensorDictBase], None] | None = None,
    evaluate: Callable[[int], Mapping[str, float]] | None = None,
    eval_every: int = 0,
    extra_checkpoint: Mapping[str, Any] | None = None,
    progress: bool = True,
    operator=None,
) -> PPOResult:
    """Train ``actor`` and ``critic`` with clipped PPO on envs made by ``env_fn``.

    Args:
        env_fn: picklable callable returning a TorchRL env whose observations the actor reads
            (e.g. with an ``EncoderTransform`` for frozen latents). ``episode_reward`` and
            ``step_count`` are added when missing.
        actor: a ``ProbabilisticActor`` writing ``action`` and ``action_log_prob``.
        critic: a value module writing ``state_value``.
        cfg: a :class:`PPOConfig` or a mapping of its fields.
        logger: anything with ``log_scalars(metrics, step)`` (a ``RunLogger``), or None.
            Metrics: ``train/...`` (reward, episode_length, success_rate, episodes,
            loss_objective, loss_critic, loss_entropy, entropy, kl_approx, clip_fraction,
            explained_variance, aux_loss_*, lr, clip_epsilon, grad_norm, frames) and
            ``time/...`` (collect, update, frames_per_s, elapsed), at step = frames.
        aux_loss: callable ``minibatch -> TensorDict`` whose ``loss_*`` entries are added to
            the PPO loss (times ``cfg.aux_loss_weight``) on the same minibatch; an
            ``nn.Module``'s own parameters are trained too (at ``cfg.encoder_lr``).
        encoder: the fine-tuned encoder (its parameters use ``cfg.encoder_lr``).
        checkpoint_dir: folder for ``ppo_last.pt`` (written atomically every
            ``cfg.checkpoint_every`` batches and at the end); None writes none.
        resume: continue from ``checkpoint_dir/ppo_last.pt`` when it exists (weights,
            optimiser, frame/update counters, RNG), collecting only the remaining frames.
        on_batch: called with every collected batch before the updates (e.g. to append the
            frames to a dataset).
        evaluate: called as ``evaluate(frames)`` every ``eval_every`` batches (and after the
            last one); the returned scalars (e.g. ``eval/mean_reward``) are logged at that step.
        eval_every: batches between ``evaluate`` calls (0: never).
        extra_checkpoint: plain data stored in the checkpoint beside the weights.
        progress: show a tqdm bar.
        operator: the ``ActorValueOperator`` that ``actor`` and ``critic`` view (shared-trunk
            models, ``PPOModels.operator``): each minibatch then runs the trunk once and the
            PPO loss and ``aux_loss`` read its output (see :func:`make_ppo_loss`), instead of
            the actor, the critic and the auxiliary loss each running the encoder. Same
            gradients; about half the update time of a fine-tuned conv encoder.

    Returns:
        A :class:`PPOResult`.

    Raises:
        FloatingPointError: a NaN/inf loss; the message names the step (frames collected),
            the batch/epoch/update and the last good checkpoint. No update is applied.
        ValueError: a bad config, or a checkpoint that does not fit the models.
        FileExistsError: a checkpoint exists in ``checkpoint_dir`` and ``resume`` is False.
        ImportError: ``backend="ray"`` without ray installed.

    Example:
        >>> from trl_staterep.envs import make_env
        >>> from trl_staterep.rl.models import make_ppo_models
        >>> env_fn = lambda: make_env("PointMassPush", image_size=36)
        >>> m = make_ppo_models(env_fn(), "cnn")
        >>> res = train_ppo(env_fn, m.actor, m.critic, {"total_frames": 64,
        ...     "frames_per_batch": 32, "minibatch_size": 16, "epochs": 1}, progress=False)
        >>> res.frames
        64
    """
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from tqdm.auto import tqdm

    cfg = PPOConfig.from_dict(cfg)
    device = resolve_device(cfg.device)
    actor, critic = actor.to(device), critic.to(device)
    if isinstance(aux_loss, nn.Module):
        aux_loss.to(device)
    torch.manual_seed(cfg.seed)

    trunk = None
    if operator is not None:
        operator = operator.to(device)
        trunk = operator.module[0]
        actor_ids = {id(p) for p in actor.parameters()}
        critic_ids = {id(p) for p in critic.parameters()}
        if not all(id(p) in actor_ids and id(p) in critic_ids for p in trunk.parameters()):
            raise ValueError(
                "train_ppo: operator's trunk is not shared by this actor and critic; pass "
                "the ActorValueOperator they were built from (PPOModels.operator)"
            )
    loss_module, advantage = make_ppo_loss(actor, critic, cfg, operator=operator)
    groups = _param_groups(loss_module, aux_loss, encoder, cfg, trunk)
    optim = torch.optim.Adam(groups, eps=cfg.adam_eps, weight_decay=cfg.weight_decay)

    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir is not None else None
    frames = batches = updates = 0
    if resume and ckpt_path is not None and ckpt_path.exists():
        state = load_ppo_checkpoint(ckpt_path, map_location=device)
        _load_module(actor, state["actor"], "actor", ckpt_path)
        _load_module(critic, state["critic"], "critic", ckpt_path)
        if isinstance(aux_loss, nn.Module) and state.get("aux") is not None:
            _load_module(aux_loss, state["aux"], "auxiliary loss", ckpt_path)
        try:
            optim.load_state_dict(state["optimizer"])
        except ValueError as err:
            raise ValueError(
                f"train_ppo: the optimiser state in {str(ckpt_path)!r} does not fit this run's "
                f"parameter groups: {err}"
            ) from err
        frames, batches, updates = (
            int(state["frames"]),
            int(state["batches"]),
            int(state["updates"]),
        )
        torch.set_rng_state(state["rng"])
    elif resume and ckpt_path is None:
        raise ValueError("train_ppo: resume=True needs a checkpoint_dir")
    elif ckpt_path is not None and ckpt_path.exists():
        raise FileExistsError(
            f"train_ppo: {str(ckpt_path)!r} already exists; pass resume=True to continue that "
            "run, or choose another checkpoint_dir"
        )
    last_ckpt: str | None = (
        str(ckpt_path) if (ckpt_path is not None and ckpt_path.exists()) else None
    )

    total_updates = cfg.num_batches * cfg.updates_per_batch
    remaining = cfg.total_frames - frames
    result = PPOResult(frames, batches, updates, last_ckpt)
    if remaining <= 0:
        return result

    def save() -> str | None:
        if ckpt_path is None:
            return None
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "actor": _cpu_state(actor),
            "critic": _cpu_state(critic),
            "aux": _cpu_state(aux_loss) if isinstance(aux_loss, nn.Module) else None,
            "optimizer": optim.state_dict(),
            "frames": frames,
            "batches": batches,
            "updates": updates,
            "logger_step": frames,
            "config": cfg.to_dict(),
            "rng": torch.get_rng_state(),
            "extra": dict(extra_checkpoint) if extra_checkpoint is not None else None,
        }
        _atomic_save(payload, ckpt_path)
        return str(ckpt_path)

    env_factory = (
        env_fn if isinstance(env_fn, EpisodeStatsEnvFactory) else EpisodeStatsEnvFactory(env_fn)
    )
    collector = _make_collector(env_factory, actor, cfg, device, remaining)
    # A resumed run must not replay the episodes of the first batches.
    collector.set_seed(cfg.seed + 1_000_003 * batches)
    if cfg.backend == "direct":
        # The collector reset its env when it was built, before it had a seed, so the first
        # episode would start from an unseeded state (two same-seed runs then differ); reset
        # it again from the seeded env. Multi-process collectors reset after seeding.
        collector.reset()
    update_keys = _update_keys(loss_module, advantage, aux_loss, trunk)
    # GAE reads the values StepValues computes (one critic pass over the distinct frames)
    # when the batch's layout allows it, else runs the critic itself.
    step_values = StepValues(critic)
    gae_on_values = _gae(cfg, None)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.frames_per_batch, device=device),
        sampler=SamplerWithoutReplacement(),
        batch_size=cfg.minibatch_size,
    )
    params_by_group = [g["params"] for g in optim.param_groups]
    bar = tqdm(
        total=cfg.total_frames,
        initial=frames,
        unit="frame",
        desc="PPO",
        disable=not progress,
        dynamic_ncols=True,
    )
    start = time.perf_counter()
    new_frames = 0
    metrics: dict[str, float] = {}
    t_collect0 = time.perf_counter()
    try:
        for data in collector:
            t_collect = time.perf_counter() - t_collect0
            n = data.numel()
            frames += n
            new_frames += n
            if on_batch is not None:
                on_batch(data)
            metrics = _episode_metrics(data, cfg.success_threshold)
            reuse = step_values.plan(data)
            if update_keys is not None:
                data = data.select(*update_keys, strict=False)
            t_update0 = time.perf_counter()
            sums: dict[str, float] = {}
            count = 0
            for epoch in range(cfg.epochs):
                with torch.no_grad():
                    data = gae_on_values(step_values(data)) if reuse else advantage(data)
                buffer.extend(data.reshape(-1))
                for k, batch in enumerate(buffer):
                    alpha = 1.0 - updates / total_updates
                    if cfg.anneal_lr:
                        for g in optim.param_groups:
                            g["lr"] = g["base_lr"] * alpha
                    if cfg.anneal_clip_epsilon:
                        loss_module.clip_epsilon.copy_(cfg.clip_epsilon * alpha)
                    if trunk is not None:
                        batch = trunk(batch)
                    loss_td = loss_module(batch)
                    aux_td = aux_loss(batch) if aux_loss is not None else None
                    total, terms = _total_loss(loss_td, aux_td, cfg.aux_loss_weight)
                    _check_finite(
                        terms, frames, batches + 1, epoch + 1, k + 1, updates + 1, last_ckpt
                    )
                    optim.zero_grad(set_to_none=True)
                    total.backward()
                    gnorm = 0.0
                    for params in params_by_group:
                        if cfg.max_grad_norm is not None:
                            gnorm += float(
                                torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                            )
                    optim.step()
                    if hasattr(aux_loss, "step"):
                        aux_loss.step()
                    updates += 1
                    count += 1
                    for key, value in terms.items():
                        sums[f"train/{key}"] = sums.get(f"train/{key}", 0.0) + float(value.detach())
                    for key in _DIAGNOSTICS:
                        if key in loss_td.keys():
                            sums[f"train/{key}"] = sums.get(f"train/{key}", 0.0) + float(
                                loss_td[key].detach().float().mean()
                            )
                    if aux_td is not None:
                        for key in aux_td.keys():
                            if isinstance(key, str) and not key.startswith("loss_"):
                                v = aux_td[key]
                                if isinstance(v, torch.Tensor) and v.numel() == 1:
                                    sums[f"train/aux_{key}"] = sums.get(
                                        f"train/aux_{key}", 0.0
                                    ) + float(v)
                    sums["train/grad_norm"] = sums.get("train/grad_norm", 0.0) + gnorm
            collector.update_policy_weights_()
            batches += 1
            t_update = time.perf_counter() - t_update0
            metrics.update({k: v / max(count, 1) for k, v in sums.items()})
            metrics.update(
                {
                    "train/lr": optim.param_groups[0]["lr"],
                    "train/clip_epsilon": float(loss_module.clip_epsilon),
                    "train/frames": float(frames),
                    "time/collect": t_collect,
                    "time/update": t_update,
                    "time/frames_per_s": n / max(t_collect + t_update, 1e-9),
                    "time/elapsed": time.perf_counter() - start,
                }
            )
            last_batch = frames >= cfg.total_frames
            if evaluate is not None and eval_every and (batches % eval_every == 0 or last_batch):
                metrics.update({k: float(v) for k, v in evaluate(frames).items()})
            if logger is not None:
                metrics = {k: v for k, v in metrics.items() if math.isfinite(v)}
                logger.log_scalars(metrics, step=frames)
            if cfg.checkpoint_every and batches % cfg.checkpoint_every == 0:
                last_ckpt = save()
            bar.update(n)
            shown = {
                k.split("/")[-1]: f"{v:.3g}"
                for k, v in metrics.items()
                if k in ("train/reward", "train/success_rate", "time/frames_per_s")
            }
            bar.set_postfix(shown, refresh=False)
            t_collect0 = time.perf_counter()
    finally:
        bar.close()
        collector.shutdown()
    last_ckpt = save() or last_ckpt
    elapsed = time.perf_counter() - start
    return PPOResult(frames, batches, updates, last_ckpt, metrics, new_frames / max(elapsed, 1e-9))
