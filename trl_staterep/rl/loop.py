"""``train_ppo``: the TorchRL PPO loop (collector -> GAE each epoch -> replay buffer ->
:class:`~trl_staterep.rl.update.PPOUpdate` per minibatch) with checkpoints and resume.

The loop follows TorchRL's ``sota-implementations/ppo`` recipes: a ``Collector`` gathers
``frames_per_batch`` frames, then for each of ``epochs`` epochs GAE is recomputed with the
current critic, the batch goes into a ``TensorDictReplayBuffer(LazyTensorStorage,
SamplerWithoutReplacement)`` and every minibatch takes one update step (:class:`EpochMinibatches`
draws the same minibatches by indexing the batch itself). Where the gradients
go is decided by the update object alone (:mod:`trl_staterep.rl.update`).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from trl_staterep.modules.checkpoint import (
    load_training_checkpoint,
    remove_orphaned_tmp,
    restore_training_state,
    rng_state,
    save_training_checkpoint,
    set_rng_state,
)
from trl_staterep.rl.advantage import StepValues, make_gae
from trl_staterep.rl.collection import EpisodeStatsEnvFactory, episode_metrics, make_collector
from trl_staterep.rl.config import PPOConfig, resolve_device
from trl_staterep.rl.lean import make_lean_collector
from trl_staterep.rl.update import PPOUpdate, add_metrics

__all__ = ["CHECKPOINT_NAME", "EpochMinibatches", "PPOResult", "load_ppo_checkpoint", "train_ppo"]

CHECKPOINT_FORMAT = "trl_staterep.ppo"
CHECKPOINT_NAME = "ppo_last.pt"

log = logging.getLogger(__name__)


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
        collector: what collected the frames: ``"lean"``, or ``"torchrl"`` and, when the lean
            path was asked for but does not support the stack, ``": <reason>"``.
    """

    frames: int
    batches: int
    updates: int
    checkpoint: str | None
    last_metrics: dict[str, float] = field(default_factory=dict)
    frames_per_second: float = float("nan")
    collector: str = ""


def load_ppo_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by :func:`train_ppo` (this version's or the older flat one).

    Returns:
        The training-checkpoint payload (``modules``, ``optimizers``, ``counters``, ``rng``,
        ``config``, ``extra``; :func:`~trl_staterep.modules.checkpoint.load_training_checkpoint`)
        plus the flat keys of the first format: ``actor``, ``critic``, ``aux`` and
        ``optimizer`` state dicts, ``frames``, ``batches``, ``updates``, ``logger_step``.

    Raises:
        FileNotFoundError: no file.
        ValueError: an unreadable file or one that is not a PPO checkpoint.
    """
    try:
        payload = load_training_checkpoint(path, CHECKPOINT_FORMAT, map_location)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"load_ppo_checkpoint: {err}") from None
    except ValueError as err:
        raise ValueError(f"load_ppo_checkpoint: {err}") from None
    if int(payload.get("version", 1)) < 2:  # version 1 stored everything at the top level
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "modules": {k: payload.get(k) for k in ("actor", "critic", "aux")},
            "optimizers": {"ppo": payload["optimizer"]},
            "counters": {k: int(payload[k]) for k in ("frames", "batches", "updates")},
            "rng": payload["rng"],
            "config": payload.get("config"),
            "extra": payload.get("extra"),
        }
    counters = payload["counters"]
    flat = {**payload["modules"], "optimizer": payload["optimizers"]["ppo"], **counters}
    return {**payload, **flat, "logger_step": counters["frames"]}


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
            ``step_count`` are added when missing. Not an env instance (TypeError): pass
            ``lambda: env``.
        actor: a ``ProbabilisticActor`` writing ``action`` and ``action_log_prob``.
        critic: a value module writing ``state_value``.
        cfg: a :class:`~trl_staterep.rl.config.PPOConfig` or a mapping of its fields.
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
            ``cfg.checkpoint_every`` batches and at the end); None writes none. With the
            direct backend a checkpoint written before the last batch cuts the running
            episodes: they restart, seeded by the batch count, so that a run resumed from it
            is the uninterrupted run bit for bit (a checkpoint holds no env state). Without
            a ``checkpoint_dir`` no episode is cut.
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
            PPO loss and ``aux_loss`` read its output (see
            :class:`~trl_staterep.rl.update.PPOUpdate`), instead of the actor, the critic and
            the auxiliary loss each running the encoder. Same gradients; about half the
            update time of a fine-tuned conv encoder. ``critic_detach`` with shared models
            needs it.

    Returns:
        A :class:`PPOResult`.

    Raises:
        FloatingPointError: a NaN/inf loss; the message names the step (frames collected),
            the batch/epoch/update and the last good checkpoint, or, when the collected
            batch's reward ``("next", "reward")`` is NaN/inf, that reward. No update is
            applied.
        ValueError: a bad config, or a checkpoint that does not fit the models.
        TypeError: ``env_fn`` is an env instance (or not callable) instead of a factory.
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
    from tqdm.auto import tqdm

    _check_env_fn(env_fn)
    cfg = PPOConfig.from_dict(cfg)
    device = resolve_device(cfg.device)
    actor, critic = actor.to(device), critic.to(device)
    if isinstance(aux_loss, nn.Module):
        aux_loss.to(device)
    torch.manual_seed(cfg.seed)
    operator = operator.to(device) if operator is not None else None
    update = PPOUpdate(actor, critic, cfg, operator=operator, aux_loss=aux_loss, encoder=encoder)
    aux_module = aux_loss if isinstance(aux_loss, nn.Module) else None
    modules = {"actor": actor, "critic": critic, "aux": aux_module}

    ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir is not None else None
    if ckpt_path is not None:
        remove_orphaned_tmp(ckpt_path.parent)  # left by a run killed mid-write
    frames, batches, updates = _resume(ckpt_path, resume, modules, update.optimizer, device)
    if resume and hasattr(logger, "resume_at"):
        # Rows logged after the checkpoint (all of them if the run was killed before its
        # first one) are logged again.
        logger.resume_at(frames)
    last_ckpt = str(ckpt_path) if (ckpt_path is not None and ckpt_path.exists()) else None
    # Set at the first batch, from the frames a batch really holds (_planned_updates).
    total_updates: int | None = None
    remaining = cfg.total_frames - frames
    if remaining <= 0:
        return PPOResult(frames, batches, updates, last_ckpt)

    def save() -> str | None:
        if ckpt_path is None:
            return None
        save_training_checkpoint(
            ckpt_path,
            CHECKPOINT_FORMAT,
            modules=modules,
            optimizers={"ppo": update.optimizer},
            counters={"frames": frames, "batches": batches, "updates": updates},
            config=cfg.to_dict(),
            extra=extra_checkpoint,
        )
        return str(ckpt_path)

    if not isinstance(env_fn, EpisodeStatsEnvFactory):
        env_fn = EpisodeStatsEnvFactory(env_fn)
    # A checkpoint holds no env state, so a resumed run starts fresh episodes, seeded by the
    # batch count. With the direct backend the uninterrupted run restarts its episodes the
    # same way at every checkpoint, and both go on from the checkpoint's RNG states, so a
    # killed and resumed run is the run it interrupted, bit for bit
    # (benchmarks/fault_injection.py). A fresh run starts as it always did.
    at_checkpoint = rng_state() if batches else None
    # TorchRL's batched envs and multi-process collectors raise torch's thread count when
    # they close (to the count at torchrl's import; trl_staterep.envs.batched): the
    # caller's count is restored after each batch (direct backend: the env closes itself
    # after the last one) and at the end.
    threads = torch.get_num_threads()
    collector, why_not_lean = None, None
    if cfg.collector == "lean":
        # The same batches as the Collector, bit for bit, without its per-step machinery
        # (trl_staterep.rl.lean); stacks it does not mirror get the Collector.
        collector, why_not_lean = make_lean_collector(env_fn, actor, cfg, device, remaining)
        if collector is None:
            log.info("train_ppo: collecting with TorchRL's Collector: %s", why_not_lean)
    used = "lean" if collector is not None else "torchrl"
    if why_not_lean is not None:
        used += f": {why_not_lean}"
    if collector is None:
        collector = make_collector(env_fn, actor, cfg, device, remaining)

    def restart_episodes(rng: dict | None) -> None:
        collector.set_seed(cfg.seed + 1_000_003 * batches)  # no replay of earlier episodes
        if cfg.backend == "direct":
            # The collector reset its env when it was built, before it had a seed, so the
            # first episode would start from an unseeded state (two same-seed runs then
            # differ). Multi-process collectors reset after seeding.
            collector.reset()
        if rng is not None:
            set_rng_state(rng)

    def new_buffer() -> EpochMinibatches:
        # Made again at each restart: its sampler's state is not in the checkpoint either.
        return EpochMinibatches(cfg.frames_per_batch, cfg.minibatch_size, device)

    restart_episodes(at_checkpoint)
    keep = update.update_keys()
    # GAE reads the values StepValues computes (one critic pass over the distinct frames)
    # when the batch's layout allows it, else runs the critic itself.
    step_values, gae_on_values = StepValues(critic), make_gae(cfg, None)
    buffer = new_buffer()
    bar = tqdm(
        total=cfg.total_frames,
        initial=frames,
        unit="frame",
        desc="PPO",
        disable=not progress,
        dynamic_ncols=True,
    )
    start = t_collect0 = time.perf_counter()
    new_frames = 0
    metrics: dict[str, float] = {}
    try:
        for data in collector:
            t_collect = time.perf_counter() - t_collect0
            if cfg.backend == "direct" and torch.get_num_threads() != threads:
                torch.set_num_threads(threads)
            n = data.numel()
            if total_updates is None:
                total_updates, batches_left = _planned_updates(cfg, remaining, updates, n)
                bar.total = frames + batches_left * n
                if n != cfg.frames_per_batch:
                    log.info(
                        "train_ppo: each batch holds %d frames, not frames_per_batch=%d (TorchRL "
                        "rounds it up to a multiple of the envs)",
                        n,
                        cfg.frames_per_batch,
                    )
            frames += n
            new_frames += n
            if on_batch is not None:
                on_batch(data)
            metrics = episode_metrics(data, cfg.success_threshold)
            reuse = step_values.plan(data)
            if keep is not None:
                data = data.select(*keep, strict=False)
            t_update0 = time.perf_counter()
            sums: dict[str, float] = {}
            count = 0
            rollout_values = None
            for epoch in range(cfg.epochs):
                with torch.no_grad():
                    data = gae_on_values(step_values(data)) if reuse else update.advantage(data)
                if cfg.clip_value is not None:
                    # GAE wrote this epoch's critic values under state_value, which
                    # ClipPPOLoss clips around: keep the rollout's, as SB3's clip_range_vf.
                    if rollout_values is None:
                        rollout_values = data.get("state_value").clone()
                    else:
                        data.set("state_value", rollout_values)
                for k, batch in enumerate(buffer.epoch(data)):
                    update.anneal(max(0.0, 1.0 - updates / total_updates))
                    where = {
                        "frames": frames,
                        "batch": batches + 1,
                        "epoch": epoch + 1,
                        "minibatch": k + 1,
                        "update": updates + 1,
                        "checkpoint": last_ckpt,
                    }
                    try:
                        out = update.step(batch, where)
                    except FloatingPointError as err:
                        _blame_reward(data, where, err)  # the cause, when it is the env's
                        raise
                    add_metrics(sums, out)
                    updates += 1
                    count += 1
            collector.update_policy_weights_()
            batches += 1
            t_update = time.perf_counter() - t_update0
            metrics.update({k: v / max(count, 1) for k, v in sums.items()})
            metrics.update(
                {
                    "train/lr": update.optimizer.param_groups[0]["lr"],
                    "train/clip_epsilon": float(update.loss.clip_epsilon),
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
                saved = save()
                # Only a written checkpoint cuts the episodes (so a resume from it is the
                # uninterrupted run); without a checkpoint_dir they run on.
                if saved is not None:
                    last_ckpt = saved
                    if cfg.backend == "direct" and frames < cfg.total_frames:
                        restart_episodes(rng_state())
                        buffer = new_buffer()
            bar.update(n)
            shown = ("train/reward", "train/success_rate", "time/frames_per_s")
            bar.set_postfix(
                {k.split("/")[-1]: f"{v:.3g}" for k, v in metrics.items() if k in shown},
                refresh=False,
            )
            t_collect0 = time.perf_counter()
    finally:
        bar.close()
        collector.shutdown()
        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
    last_ckpt = save() or last_ckpt
    elapsed = time.perf_counter() - start
    return PPOResult(
        frames, batches, updates, last_ckpt, metrics, new_frames / max(elapsed, 1e-9), used
    )


class EpochMinibatches:
    """One PPO epoch's minibatches: TorchRL's replay buffer's, drawn and cut the same way.

    ``train_ppo`` used to copy each epoch's batch into a ``TensorDictReplayBuffer``
    (``LazyTensorStorage(frames_per_batch)``, ``SamplerWithoutReplacement``) and iterate it.
    With a batch that fills the storage exactly (the ``frames_per_batch`` frames every
    collector returns) on the CPU, this indexes the batch itself with the sampler's
    permutation and its RNG draws, so the minibatches hold the same rows in the same order
    and the RNG sequence is the same: a permutation ``torch.randperm(n)`` is drawn when first
    needed, the minibatches are its consecutive ``minibatch_size`` slices (the last one
    shorter when ``minibatch_size`` does not divide ``n``), and the next epoch's permutation is
    drawn as the last minibatch is taken, before its update step, as the sampler does when it
    runs out. What it saves is the copy into the storage and the buffer's machinery each
    minibatch (results/ppo_speed_session12.md). Any other batch (another size, another
    device, where the storage would draw on that device's generator) goes through the
    replay buffer itself, which then holds the sampler state from that batch on; its storage
    holds exactly the batch's rows, so every row is in every epoch once (a batch TorchRL
    rounded up to a multiple of the envs is trained on whole).

    Args:
        capacity: the storage size (``frames_per_batch``).
        minibatch_size: rows per minibatch.
        device: the storage device.

    Example:
        >>> from tensordict import TensorDict
        >>> mb = EpochMinibatches(4, 3, "cpu")
        >>> _ = torch.manual_seed(0)
        >>> td = TensorDict({"x": torch.arange(4)}, [4])
        >>> [b["x"].tolist() for b in mb.epoch(td)]
        [[0, 1, 3], [2]]
    """

    def __init__(self, capacity: int, minibatch_size: int, device: torch.device | str):
        self.capacity, self.minibatch_size = int(capacity), int(minibatch_size)
        self.device = torch.device(device)
        self._perm: torch.Tensor | None = None
        self._buffer = None
        self._buffer_rows = 0

    def _replay_buffer(self, rows: int):
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

        # A storage of exactly the batch's rows: one of frames_per_batch wrapped a larger
        # batch round and overwrote rows (TorchRL rounds a batch up to a multiple of the
        # envs), and a smaller one kept the last epoch's copy beside this one's.
        if self._buffer is None or self._buffer_rows != rows:
            self._buffer = TensorDictReplayBuffer(
                storage=LazyTensorStorage(rows, device=self.device),
                sampler=SamplerWithoutReplacement(),
                batch_size=self.minibatch_size,
            )
            self._buffer_rows = rows
        return self._buffer

    def epoch(self, data: TensorDictBase):
        """The minibatches of one epoch over ``data`` (any batch shape; rows are flattened)."""
        flat = data.reshape(-1)
        if (
            self._buffer is not None
            or flat.numel() != self.capacity
            or self.device.type != "cpu"
            or any(v.device.type != "cpu" for v in flat.values(True, True))
        ):
            buffer = self._replay_buffer(flat.numel())
            buffer.extend(flat)
            yield from buffer
            return
        n = self.capacity
        if self._perm is None:
            self._perm = torch.randperm(n)
        chunks = self._perm.split(self.minibatch_size)
        for i, idx in enumerate(chunks):
            if i == len(chunks) - 1:
                self._perm = torch.randperm(n)  # the sampler's next draw, as it runs out
            yield flat[idx]


def _planned_updates(
    cfg: PPOConfig, remaining: int, updates_done: int, batch_frames: int
) -> tuple[int, int]:
    """``(updates of the whole run, batches still to collect)``, what annealing counts down.

    ``batch_frames`` is what a collected batch really holds: TorchRL's collectors round
    ``frames_per_batch`` up to a multiple of the env batch (3 envs: 10 -> 12 frames), and
    collect whole batches until ``remaining`` frames are reached, so a run can do more
    minibatch updates than ``PPOConfig.num_batches * updates_per_batch``. Counted from
    ``updates_done``, a resumed run anneals as the run it continues.

    Example:
        >>> cfg = PPOConfig(total_frames=30, frames_per_batch=10, minibatch_size=5, epochs=1)
        >>> _planned_updates(cfg, 30, 0, 12)  # 3 batches of 12 frames: 5 + 5 + 2 rows
        (9, 3)
        >>> cfg.num_batches * cfg.updates_per_batch  # batches of exactly 10 frames
        6
    """
    batches_left = math.ceil(remaining / batch_frames)
    per_batch = cfg.epochs * math.ceil(batch_frames / cfg.minibatch_size)
    return updates_done + batches_left * per_batch, batches_left


def _blame_reward(data: TensorDictBase, where: Mapping[str, Any], err: Exception) -> None:
    """Raise a ``FloatingPointError`` naming the reward if ``data``'s is not finite.

    Called only once a loss was found non-finite (no per-step cost): a NaN/inf reward from
    the env makes the advantages, and so the loss, NaN, and the loss's message (lower the
    learning rate) would point at the wrong cause.
    """
    key = ("next", "reward")
    reward = data.get(key, None)
    if reward is None:
        return
    bad = ~torch.isfinite(reward)
    if not bool(bad.any()):
        return
    first = reward[bad].flatten()[0].item()
    ckpt = where.get("checkpoint")
    last = f" Last good checkpoint: {ckpt}." if ckpt else " No checkpoint was written after it."
    raise FloatingPointError(
        f"train_ppo: the env's reward {key} is not finite in batch {where.get('batch')} "
        f"(step {where.get('frames')}: frames collected): {int(bad.sum())} of "
        f"{reward.numel()} values, e.g. {first}; it made the PPO loss non-finite. Training "
        f"stopped before the update, so no weights were changed.{last} Check the env's "
        "reward."
    ) from err


def _check_env_fn(env_fn: Any) -> None:
    """Refuse an env instance (or anything not callable) where a factory is needed.

    An instance would otherwise be called as the factory, which runs the env's ``forward``
    and fails with TorchRL's ``NotImplementedError`` from deep inside the collector.
    """
    from torchrl.envs import EnvBase

    inner = env_fn.env_fn if isinstance(env_fn, EpisodeStatsEnvFactory) else env_fn
    if isinstance(inner, EnvBase) or not callable(inner):
        raise TypeError(
            "train_ppo: env_fn must be a callable that returns a new env (the collectors "
            f"build their own envs from it), got a {type(inner).__name__} instance; pass "
            "e.g. `lambda: env` (or functools.partial of the env's class)"
        )


def _resume(
    path: Path | None,
    resume: bool,
    modules: Mapping[str, nn.Module | None],
    optimizer,
    device: torch.device,
) -> tuple[int, int, int]:
    """Load ``path`` into the modules and optimiser when resuming: ``(frames, batches, updates)``."""
    if resume and path is None:
        raise ValueError("train_ppo: resume=True needs a checkpoint_dir")
    if path is None or not path.exists():
        return 0, 0, 0
    if not resume:
        raise FileExistsError(
            f"train_ppo: {str(path)!r} already exists; pass resume=True to continue that "
            "run, or choose another checkpoint_dir"
        )
    state = load_ppo_checkpoint(path, map_location=device)
    counters = restore_training_state(state, modules, {"ppo": optimizer}, path, "train_ppo")
    return counters["frames"], counters["batches"], counters["updates"]
