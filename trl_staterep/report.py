"""What a ``recipes/ppo_vae.py`` run leaves behind: its run folder, summary and ``report.md``.

The recipe reads as its method, stage by stage; the bookkeeping around the stages lives here:

- :func:`open_run` -- the run folder's record (``run.json``); ``resume=true`` on a folder that
  holds no earlier run is an error instead of a silent fresh start;
- :func:`make_logger` and :class:`PrefixedLogger` -- the csv/wandb logger of a stage, and a
  view of it that files one stage's ``train/*`` scalars under another prefix;
- :func:`ppo_vae_summary`, :func:`write_report` -- ``summary.json``, ``report.md`` and the
  resolved config beside the checkpoints; :func:`stop_early` for ``stop_after``;
- :func:`save_finetuned_encoder` -- ``encoder/encoder_finetuned.pt`` and its reconstructions;
- :func:`print_evaluation` -- the one console line per evaluated split.

It is a package module rather than a file beside the recipes because the recipes are scripts
(loaded by path in the tests and by Hydra), and this code is tested and doctested with the
package.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_staterep.loggers import (
    RunLogger,
    json_safe,
    keep_hydra_files,
    refuse_run_over_run,
    write_summary,
)
from trl_staterep.modules import save_encoder
from trl_staterep.training.visuals import reconstruct, reconstruction_figure
from trl_staterep.transforms.image import to_float_chw

__all__ = [
    "PrefixedLogger",
    "RUN_RECORD",
    "make_logger",
    "now",
    "open_run",
    "ppo_vae_summary",
    "print_evaluation",
    "save_finetuned_encoder",
    "stop_early",
    "write_report",
]

RUN_RECORD = "run.json"
# What an earlier run of the recipe leaves in its folder (run.json is new; the rest lets runs
# made before it resume too).
_EARLIER_RUN = (RUN_RECORD, "summary.json", "checkpoints", "encoder", "frames_ppo", "csv")
WRITEUP_001 = (
    "Write-up 001 (single seed, 100 episodes): raw-RGB baseline 0.42, latent 10 / beta 0.1: 0.54."
)


def now() -> str:
    """The UTC time in ISO format, to the second (``summary.json``'s ``started``/``finished``)."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def open_run(
    run_dir: str | Path, run_name: str, resume: bool, config: Mapping[str, Any] | None = None
) -> dict:
    """Record a run in ``run_dir/run.json``; with ``resume``, the folder must hold a run.

    A resume finds its run by its folder, ``runs/ppo_vae/<run_name>`` under every preset;
    Hydra creates that folder before the recipe starts, so its existence proves nothing.
    Without ``resume``, a folder that holds an earlier run (checkpoints, encoder, logs or
    summary) is refused before ``run.json`` is touched, so the earlier run's record, with its
    resolved ``config``, stays as it was (only Hydra's ``.hydra/*.yaml`` are rewritten, by
    Hydra, before the recipe starts).

    Args:
        run_dir: the run folder.
        run_name: the run's name, for the messages.
        resume: continue the run in the folder.
        config: the resolved config, kept in the record (that of the latest start).

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> open_run(d, "x", resume=False)["resumes"], open_run(d, "x", resume=True)["resumes"]
        (0, 1)
        >>> open_run(tempfile.mkdtemp(), "y", resume=True)
        Traceback (most recent call last):
        ...
        FileNotFoundError: resume=true, but no run 'y' to resume ...
    """
    run_dir = Path(run_dir)
    path = run_dir / RUN_RECORD
    if resume and not any((run_dir / name).exists() for name in _EARLIER_RUN):
        raise FileNotFoundError(
            f"resume=true, but no run {run_name!r} to resume in {run_dir} (it holds no "
            f"{RUN_RECORD}, checkpoints or encoder): check run_name (the quick preset names "
            "its runs quick-<mode>-<env>-<time>; pass run_name=<name> to resume one; a -m "
            "sweep's folder is dated: resume it with hydra.sweep.dir=multirun/ppo_vae/<date> of "
            "the killed sweep), or drop resume=true to start the run"
        )
    if not resume:
        # run.json alone (a run stopped during its frame collection) holds nothing to keep.
        markers = tuple(m for m in _EARLIER_RUN if m != RUN_RECORD)
        refuse_run_over_run(run_dir, markers, f"{RUN_RECORD}'s config")
    keep_hydra_files(run_dir)  # what a later refused call into the folder puts back
    record = {"run_name": run_name, "started": now(), "resumes": 0}
    if resume and path.is_file():
        record = json.loads(path.read_text())
        record["resumes"] = record.get("resumes", 0) + 1
    if config is not None:
        record["config"] = json_safe(dict(config))
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(path)  # atomic: a kill never leaves a half-written record
    return record


def make_logger(cfg: DictConfig, run_dir: Path, name: str, resolved: dict) -> RunLogger:
    """The :class:`RunLogger` of one stage, from the ``logger`` node."""
    return RunLogger(
        run_dir,
        name,
        backends=list(cfg.logger.backends),
        project=cfg.logger.project,
        mode=cfg.logger.mode,
        config=resolved,
        group=cfg.logger.group or cfg.run_name,
    )


class PrefixedLogger:
    """A logger view that renames ``train/x`` to ``<prefix>/x``.

    Stage 1's PPO run (``frames.policy=ppo``) logs as ``frames_ppo/*``, apart from stage 3's.

    Example:
        >>> class Sink:
        ...     def log_scalars(self, metrics, step): print(metrics, step)
        >>> PrefixedLogger(Sink(), "frames_ppo").log_scalars({"train/reward": 1.0}, 32)
        {'frames_ppo/reward': 1.0} 32
    """

    def __init__(self, logger: Any, prefix: str):
        self.logger, self.prefix = logger, prefix

    def log_scalars(self, metrics: Mapping[str, Any], step: int) -> None:
        self.logger.log_scalars(
            {f"{self.prefix}/{k.split('/', 1)[-1]}": v for k, v in metrics.items()}, step
        )

    def resume_at(self, step: int) -> int:
        """The wrapped logger's ``resume_at`` (a resumed run's rows after ``step`` dropped)."""
        resume_at = getattr(self.logger, "resume_at", None)
        return 0 if resume_at is None else resume_at(step)


def print_evaluation(split: str, res: Any) -> None:
    """One console line for an :class:`~trl_staterep.rl.evaluation.EvaluationResult`."""
    ci = res.success_ci or res.reward_ci
    rate = res.success_rate if res.success_rate is not None else res.mean_reward
    print(
        f"[eval] {split}: success/mean reward {rate:.3f} (95% CI {ci[0]:.3f}-{ci[1]:.3f}) "
        f"over {res.num_episodes} episodes, mean length {res.mean_length:.1f}"
    )


def stop_early(cfg: DictConfig, run_dir: Path, t0: float, **stages: Any) -> dict:
    """``stop_after``: a summary of the stages that ran (no ``eval``, so sweeps skip it)."""
    summary = {
        "run_name": cfg.run_name,
        "stopped_after": cfg.stop_after,
        **stages,
        "time_s": time.perf_counter() - t0,
        "finished": now(),
        "run_dir": str(run_dir),
    }
    write_summary(run_dir, summary)
    where = stages.get("encoder", stages["frames"])["path"]
    print(f"[report] stopped after stage {cfg.stop_after!r}: {where}")
    return summary


@torch.no_grad()
def save_finetuned_encoder(
    cfg: DictConfig, run_dir: Path, logger: RunLogger, models, factory, decoder, frames: int
) -> dict:
    """``encoder=finetune``: write the jointly trained encoder (and decoder) and picture its
    reconstructions (``encoder/reconstruction_finetuned``).

    The frames are a short rollout of the trained policy (deterministic), so they show the
    states the fine-tuned encoder now has to represent.
    """
    encoder = models.encoder
    path = save_encoder(
        run_dir / "encoder" / "encoder_finetuned.pt",
        encoder,
        step=frames,
        decoder=decoder,
        extra={"source": "ppo_finetune", "run_name": str(cfg.run_name), "frames": frames},
    )
    info = {"finetuned_path": str(path)}
    if decoder is not None:
        env = factory()
        try:
            # seeded as the evaluation is: the same run gives the same frames, and the same mse
            env.set_seed(int(cfg.eval.seed))
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                td = env.rollout(int(cfg.eval.reconstruction_frames), models.actor)
        finally:
            env.close()
        device = next(encoder.parameters()).device
        x = to_float_chw(td["pixels"], key="pixels").to(device)
        recon = reconstruct(encoder, decoder, x)
        info["finetuned_reconstruction_mse"] = float(((recon - x) ** 2).mean())
        fig = reconstruction_figure(x.cpu(), recon.cpu(), title="after PPO fine-tuning")
        logger.log_image("encoder/reconstruction_finetuned", fig, step=frames)
    return info


def ppo_vae_summary(
    cfg: DictConfig,
    run_dir: Path,
    frames: dict,
    encoder: dict,
    ppo: Any,
    evaluation: dict,
    t0: float,
    provenance: dict,
    wandb_dir: str | None,
) -> dict:
    """``summary.json`` of a finished run (``recipes/summarise_sweep.py`` reads ``config`` and
    ``eval``); ``ppo`` is the :class:`~trl_staterep.rl.ppo.PPOResult`."""
    mode = cfg.encoder.mode
    return {
        "run_name": cfg.run_name,
        "config": {
            "mode": mode,
            "env": cfg.env.name,
            "latent_dim": int(cfg.vae.latent_dim),
            # The beta of the VAE loss that trained the encoder in this run: vae.beta, also
            # for a fine-tuned checkpoint (the auxiliary VAE loss runs at vae.beta; the
            # checkpoint's own is encoder.beta). A frozen checkpoint trains no VAE here: its
            # own beta (None when the file does not say).
            "beta": encoder.get("beta")
            if encoder.get("source") == "checkpoint" and mode != "finetune"
            else float(cfg.vae.beta),
            "seed": int(cfg.seed),
            "pixel_policy": cfg.encoder.pixel_policy if mode == "none" else None,
            # finetune's option, and the CNN baseline's (its trunk is shared too)
            "critic_detach": bool(cfg.encoder.critic_detach)
            if mode == "finetune" or (mode == "none" and cfg.encoder.pixel_policy == "cnn")
            else None,
        },
        "frames": frames,
        "encoder": encoder,
        "ppo": {
            "frames": ppo.frames,
            "batches": ppo.batches,
            "updates": ppo.updates,
            "checkpoint": ppo.checkpoint,
            "frames_per_second": ppo.frames_per_second,
            "last": ppo.last_metrics,
        },
        "eval": evaluation,
        "time_s": time.perf_counter() - t0,
        **provenance,
        "finished": now(),
        "run_dir": str(run_dir),
        "wandb_dir": wandb_dir,
    }


def write_report(cfg: DictConfig, run_dir: Path, logger: RunLogger, summary: dict) -> Path:
    """summary.json (+ wandb summary), report.md, and the resolved config beside checkpoints."""
    logger.log_summary(summary)
    ckpt_dir = run_dir / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    # Resolved: a copy of Hydra's .hydra/config.yaml kept ${now:...} (preset=quick's
    # run_name), which names another run, or fails, once read outside this run.
    OmegaConf.save(cfg, ckpt_dir / "config.yaml", resolve=True)
    vae = cfg.encoder.mode != "none"
    beta = summary["config"]["beta"]
    lines = [
        f"# {cfg.run_name}",
        "",
        f"PPO on {cfg.env.name}, encoder mode `{cfg.encoder.mode}`"
        + (f", latent {cfg.vae.latent_dim}" if vae else "")
        + (f", beta {beta:g}" if vae and beta is not None else "")
        + (f" (encoder {cfg.encoder.checkpoint})" if vae and cfg.encoder.checkpoint else "")
        + f", seed {cfg.seed}, {summary['ppo']['frames']} env steps.",
        "",
        "| split | episodes | success rate | 95% CI | mean reward | mean length |",
        "|---|---|---|---|---|---|",
    ]
    for split, r in summary["eval"].items():
        sr = "-" if r["success_rate"] is None else f"{r['success_rate']:.3f}"
        ci = r["success_ci"] or r["reward_ci"]
        lines.append(
            f"| {split} | {r['num_episodes']} | {sr} | {ci[0]:.3f}-{ci[1]:.3f} | "
            f"{r['mean_reward']:.3f} | {r['mean_length']:.1f} |"
        )
    p = summary["ppo"]
    lines += [
        "",
        WRITEUP_001,
        "",
        f"Training: {p['frames_per_second']:.0f} frames/s over {p['batches']} batches; total "
        f"time {summary['time_s']:.0f} s.",
        "Files: summary.json, checkpoints/ppo_last.pt, checkpoints/config.yaml, media/, csv/"
        + (", wandb/" if logger.wandb_dir else ""),
    ]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
