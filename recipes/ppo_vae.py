"""PPO with compressed RGB inputs for robotic grasping (write-up 001), on KukaGrasp-v0.

Stages, top to bottom (each skippable by pointing at an existing artifact):

1. **Frames** -- a memmap frame dataset from a behaviour policy (``frames.policy``: random,
   scripted, or ``ppo``: the frames a pixel-baseline PPO run sees, as the write-up did).
   Skipped when ``encoder.mode=none`` or ``encoder.checkpoint`` is set; reused when a
   complete dataset exists at ``frames.path``.
2. **Encoder** -- a VAE / beta-VAE (``vae.latent_dim``, ``vae.beta``) trained with the
   project's ``VAELoss`` by the shared ``train_encoder`` loop. Skipped with
   ``encoder.checkpoint=<encoder.pt>`` (its latent size and image size must match the config).
3. **PPO** -- TorchRL ``Collector`` + GAE + ``ClipPPOLoss``; ``encoder.mode``:
   ``none`` (pixel baseline: CNN on pixels in [0, 1], or the write-up's raw-pixel MLP),
   ``frozen`` (an ``EncoderTransform`` on the env writes the latent mean), ``finetune``
   (the encoder is the actor-critic's shared module, trained by PPO + the VAE loss). A
   fine-tuned encoder is saved as ``encoder/encoder_finetuned.pt`` (with its decoder), so it
   can serve later runs as a frozen ``EncoderTransform``, and its reconstructions after PPO
   are pictured (``encoder/reconstruction_finetuned``).
4. **Evaluation** -- the deterministic policy over ``eval.episodes`` episodes on the
   training objects and on the test split, success rate with a 95 % Wilson interval.
5. **Report** -- ``summary.json`` and ``report.md`` in the run folder; metrics in csv and
   wandb (offline by default) under ``train/``, ``eval/``, ``encoder/``, ``time/``.

Examples::

    python recipes/ppo_vae.py                           # frozen latent 10, beta 0.1
    python recipes/ppo_vae.py encoder=none              # pixel baseline
    python recipes/ppo_vae.py encoder=finetune encoder.critic_detach=true
    python recipes/ppo_vae.py preset=quick              # make demo
    python recipes/ppo_vae.py encoder.checkpoint=runs/ppo_vae/<run>/encoder/encoder.pt
    python recipes/ppo_vae.py run_name=vae stop_after=encoder   # frames + VAE only, for reuse
    python recipes/ppo_vae.py -m vae.latent_dim=1,2,3,4,5,7,10,25,100,1000 vae.beta=0.1,1,10 seed=0,1,2
    python recipes/summarise_sweep.py multirun/ppo_vae/<date>

On a SLURM cluster the same sweep runs one job per point with Hydra's submitit launcher
(``pip install hydra-submitit-launcher``)::

    python recipes/ppo_vae.py -m hydra/launcher=submitit_slurm hydra.launcher.partition=<p> \\
        hydra.launcher.cpus_per_task=8 hydra.launcher.timeout_min=600 \\
        vae.latent_dim=1,2,3,4,5,7,10,25,100,1000 vae.beta=0.1,1,10 seed=0,1,2

A killed run resumes with the same command plus ``resume=true``: the frame dataset
continues from its last flushed episode, the VAE from its last epoch checkpoint and PPO from
its last batch checkpoint (``runs/ppo_vae/<run_name>/checkpoints/ppo_last.pt``).
"""

from __future__ import annotations

import shutil
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_staterep.loggers import RunLogger, code_version, write_summary
from trl_staterep.modules import (
    build_decoder,
    build_encoder,
    load_decoder,
    load_encoder,
    save_encoder,
)
from trl_staterep.objectives.vae import VAELoss
from trl_staterep.rl.config import PPOConfig, resolve_device
from trl_staterep.rl.envs import PPOEnvFactory
from trl_staterep.rl.evaluation import evaluate_policy
from trl_staterep.rl.frames import FrameSink, open_complete_dataset
from trl_staterep.rl.loop import train_ppo
from trl_staterep.rl.models import make_ppo_models
from trl_staterep.rl.update import RepresentationAuxLoss
from trl_staterep.training import FrameData, encoder_config, make_loss, train_encoder
from trl_staterep.training.datasets import collect_frames
from trl_staterep.training.visuals import reconstruct, reconstruction_figure
from trl_staterep.transforms.image import to_float_chw

MODES = ("none", "frozen", "finetune")
PIXEL_POLICIES = {"cnn": "cnn", "mlp": "mlp_pixels"}
FRAME_POLICIES = ("random", "scripted", "expert", "ppo")
STOP_STAGES = ("frames", "encoder")
_MODEL_KEYS = ("hidden_sizes", "activation")


def check_config(cfg: DictConfig) -> None:
    """Refuse unknown choices before any stage runs (each message names the key)."""
    if cfg.encoder.mode not in MODES:
        raise ValueError(f"encoder.mode must be one of {MODES}, got {cfg.encoder.mode!r}")
    if cfg.encoder.pixel_policy not in PIXEL_POLICIES:
        raise ValueError(
            f"encoder.pixel_policy must be one of {sorted(PIXEL_POLICIES)}, got "
            f"{cfg.encoder.pixel_policy!r}"
        )
    if cfg.frames.policy not in FRAME_POLICIES:
        raise ValueError(
            f"frames.policy must be one of {FRAME_POLICIES}, got {cfg.frames.policy!r}"
        )
    if cfg.frames.policy == "expert" and cfg.env.name != "PointMassPush":
        raise ValueError("frames.policy=expert exists for PointMassPush; KukaGrasp has 'scripted'")
    if not isinstance(cfg.vae.latent_dim, int) or cfg.vae.latent_dim < 1:
        raise ValueError(f"vae.latent_dim must be an int >= 1, got {cfg.vae.latent_dim!r}")
    ckpt = cfg.encoder.checkpoint
    stop = cfg.stop_after
    if stop is not None:
        if stop not in STOP_STAGES:
            raise ValueError(f"stop_after must be null or one of {STOP_STAGES}, got {stop!r}")
        if cfg.encoder.mode == "none" or ckpt:
            raise ValueError(
                f"stop_after={stop} ends the run after a stage this run skips: it needs "
                "encoder.mode=frozen|finetune and no encoder.checkpoint"
            )
    if ckpt and cfg.encoder.mode == "none":
        raise ValueError("encoder.checkpoint is set but encoder.mode=none uses no encoder")
    if ckpt and not Path(str(ckpt)).is_file():
        raise FileNotFoundError(f"encoder.checkpoint: no encoder checkpoint at {str(ckpt)!r}")


def make_logger(cfg: DictConfig, run_dir: Path, name: str, resolved: dict) -> RunLogger:
    return RunLogger(
        run_dir,
        name,
        backends=list(cfg.logger.backends),
        project=cfg.logger.project,
        mode=cfg.logger.mode,
        config=resolved,
        group=cfg.logger.group or cfg.run_name,
    )


class _Prefixed:
    """A logger view that renames ``train/x`` to ``<prefix>/x`` (the frame-collection PPO)."""

    def __init__(self, logger: RunLogger, prefix: str):
        self.logger, self.prefix = logger, prefix

    def log_scalars(self, metrics: dict, step: int) -> None:
        self.logger.log_scalars(
            {f"{self.prefix}/{k.split('/', 1)[-1]}": v for k, v in metrics.items()}, step
        )


def env_factory(cfg: DictConfig, encoder: torch.nn.Module | None = None) -> PPOEnvFactory:
    return PPOEnvFactory(
        cfg.env.name,
        image_size=cfg.env.image_size,
        encoder=encoder,
        keep_pixels=cfg.encoder.keep_pixels,
        encoder_device=cfg.collector.encoder_device,
        num_workers=cfg.collector.num_envs,
        parallel=cfg.collector.parallel_envs,
        env_kwargs=OmegaConf.to_container(cfg.env.kwargs, resolve=True),
    )


def ppo_config(cfg: DictConfig, **overrides: Any) -> PPOConfig:
    """The PPO stage's settings, gathered from the ppo, encoder, collector and env nodes."""
    ppo = {
        k: v
        for k, v in OmegaConf.to_container(cfg.ppo, resolve=True).items()
        if k not in _MODEL_KEYS
    }
    ppo.update(
        separate_losses=bool(cfg.encoder.critic_detach),
        aux_loss_weight=float(cfg.encoder.aux_weight),
        encoder_lr=cfg.encoder.lr,
        backend=cfg.collector.backend,
        num_collectors=cfg.collector.num_collectors,
        sync=cfg.collector.sync,
        device=cfg.device,
        seed=cfg.seed,
        success_threshold=cfg.env.success_threshold,
    )
    ppo.update(overrides)
    return PPOConfig.from_dict(ppo)


# ============================================================================ 1. frames
def stage_frames(cfg: DictConfig, run_dir: Path, resolved: dict):
    """The frame dataset for the VAE: reused if complete, else collected (resumably)."""
    fr = cfg.frames
    path = Path(str(fr.path))
    ds = open_complete_dataset(path, min_frames=fr.size)
    if ds is not None:
        print(f"[frames] reusing {len(ds)} frames at {path}")
        return ds
    env_kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    # PointMassPush's scripted policy is its expert pusher.
    policy = (
        "expert" if (fr.policy == "scripted" and cfg.env.name == "PointMassPush") else fr.policy
    )
    if policy in ("random", "expert", "scripted"):
        steps = env_kwargs.get("max_steps") or env_kwargs.get("max_episode_steps") or 200
        return collect_frames(
            path,
            cfg.env.name,
            fr.size,
            policy=policy,
            image_size=cfg.env.image_size,
            seed=fr.seed,
            episode_steps=int(steps),
            env_kwargs=env_kwargs,
            progress=cfg.progress,
        )
    # policy == "ppo": the frames a pixel-baseline PPO run trains on (write-up 001's dataset).
    sink = FrameSink(
        path, fr.size, metadata={"env": cfg.env.name, "image_size": cfg.env.image_size}
    )
    factory = env_factory(cfg)
    models = make_ppo_models(factory(), "cnn", device=resolve_device(cfg.device))
    logger = make_logger(cfg, run_dir, f"{cfg.run_name}-frames", resolved)
    train_ppo(
        factory,
        models.actor,
        models.critic,
        ppo_config(cfg, total_frames=int(fr.size), separate_losses=False, aux_loss_weight=0.0),
        _Prefixed(logger, "frames_ppo"),
        checkpoint_dir=run_dir / "frames_ppo",
        resume=cfg.resume,
        on_batch=sink,
        progress=cfg.progress,
    )
    logger.finish()
    sink.dataset.metadata["complete"] = True
    sink.dataset._flush()
    return sink.dataset


# ============================================================================ 2. encoder
def load_pretrained(cfg: DictConfig, need_decoder: bool):
    """The encoder (and decoder) at ``encoder.checkpoint``, checked against the config."""
    path = str(cfg.encoder.checkpoint)
    expected = {"latent_dim": int(cfg.vae.latent_dim), "image_size": int(cfg.env.image_size)}
    try:
        encoder = load_encoder(path, expected_config=expected)
    except ValueError as err:
        raise ValueError(
            f"encoder.checkpoint={path!r} does not match this run's config (vae.latent_dim="
            f"{cfg.vae.latent_dim}, env.image_size={cfg.env.image_size}): {err}"
        ) from err
    decoder = None
    if need_decoder:
        try:
            decoder = load_decoder(path)
        except ValueError as err:
            raise ValueError(
                f"encoder.mode=finetune with encoder.aux_weight={cfg.encoder.aux_weight} needs the "
                f"decoder, but encoder.checkpoint={path!r} holds none; set encoder.aux_weight=0 "
                "to fine-tune by PPO alone"
            ) from err
    return encoder, decoder, {"source": "checkpoint", "path": path}


def stage_encoder(cfg: DictConfig, run_dir: Path, frames, resolved: dict):
    """Train the VAE on the frames (resumable); returns ``(encoder, decoder, info)``."""
    v = cfg.vae
    device = resolve_device(cfg.device)
    data = FrameData(frames, key="pixels", batch_size=v.batch_size, seed=cfg.seed, state_key=None)
    spec = {
        "family": v.family,
        "latent_dim": v.latent_dim,
        "stochastic": True,
        "width": v.width,
        "depth": v.depth,
        "norm": v.norm,
        "decoder_family": v.decoder_family,
        "decoder_width": v.decoder_width,
        "decoder_depth": v.decoder_depth,
    }
    enc_cfg = encoder_config(spec, data.input_fields())
    encoder, decoder = build_encoder(enc_cfg), build_decoder(enc_cfg)
    loss = make_loss({"loss": "vae", "beta": float(v.beta)}, encoder, decoder, frame_key="pixels")
    logger = make_logger(cfg, run_dir, f"{cfg.run_name}-encoder", resolved)
    result = train_encoder(
        loss,
        data,
        run_dir=run_dir / "encoder",
        epochs=int(v.epochs),
        optimizer={"name": "adam", "lr": float(v.lr)},
        logger=logger,
        log_every=int(v.log_every),
        resume=bool(cfg.resume),
        device=device,
        config=resolved,
        progress=cfg.progress,
    )
    logger.finish()
    info = {"source": "trained", "path": str(result.encoder_path), **result.summary()}
    return encoder.cpu().eval(), decoder.cpu().eval(), info


# ============================================================================ 3. PPO
def stage_ppo(cfg: DictConfig, run_dir: Path, logger: RunLogger, encoder, decoder):
    """Build the env and actor-critic for ``encoder.mode`` and train them with PPO."""
    mode, device = cfg.encoder.mode, resolve_device(cfg.device)
    if encoder is not None and encoder.latent_dim != cfg.vae.latent_dim:
        raise ValueError(
            f"the encoder's latent size is {encoder.latent_dim} but vae.latent_dim is "
            f"{cfg.vae.latent_dim}"
        )
    heads = {"hidden_sizes": list(cfg.ppo.hidden_sizes), "activation": cfg.ppo.activation}
    aux = None
    if mode == "frozen":
        factory = env_factory(cfg, encoder)
        models = make_ppo_models(factory(), "latent", device=device, **heads)
    elif mode == "finetune":
        factory = env_factory(cfg)
        encoder.train().requires_grad_(True)
        models = make_ppo_models(
            factory(),
            "finetune",
            encoder=encoder.to(device),
            freeze_batchnorm=cfg.encoder.freeze_batchnorm,
            device=device,
            **heads,
        )
        if cfg.encoder.aux_weight > 0:
            aux = RepresentationAuxLoss(
                VAELoss(encoder, decoder.to(device), beta=float(cfg.vae.beta)),
                posterior_keys=models.posterior_keys,
            )
    else:
        factory = env_factory(cfg)
        models = make_ppo_models(
            factory(),
            PIXEL_POLICIES[cfg.encoder.pixel_policy],
            scale_pixels=cfg.encoder.scale_pixels,
            device=device,
            **heads,
        )
    ppo = ppo_config(cfg)
    every = int(cfg.eval.during_training_every)
    evaluate = None
    if every:

        def evaluate(frames: int) -> dict:
            res = run_episodes(cfg, factory, models.actor, int(cfg.eval.during_training_episodes))
            return res.scalars("eval/during/")

    result = train_ppo(
        factory,
        models.actor,
        models.critic,
        ppo,
        logger,
        aux,
        encoder=models.encoder,
        operator=models.operator,  # shared trunk (cnn, finetune): one forward per minibatch
        checkpoint_dir=run_dir / "checkpoints",
        resume=bool(cfg.resume),
        evaluate=evaluate,
        eval_every=every,
        progress=cfg.progress,
        extra_checkpoint={"mode": mode, "architecture": models.architecture},
    )
    return models, factory, result


@torch.no_grad()
def save_finetuned_encoder(
    cfg: DictConfig, run_dir: Path, logger: RunLogger, models, factory, decoder, frames: int
) -> dict:
    """Write the jointly trained encoder (and decoder) and picture its reconstructions.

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


# ============================================================================ 4. evaluation
def run_episodes(
    cfg,
    factory: PPOEnvFactory,
    policy,
    episodes: int,
    split: str = "train",
    logger: RunLogger | None = None,
    step: int | None = None,
):
    test_kwargs = (
        OmegaConf.to_container(cfg.env.test_kwargs, resolve=True) if split == "test" else {}
    )
    env = factory.with_kwargs(**test_kwargs)() if test_kwargs else factory()
    try:
        return evaluate_policy(
            env,
            policy,
            num_episodes=episodes,
            seed=int(cfg.eval.seed),
            success_threshold=cfg.env.success_threshold,
            logger=logger,
            image_name=f"eval/episode_{split}"
            if (logger is not None and cfg.eval.image_strips)
            else None,
            step=step,
            progress=cfg.progress,
        )
    finally:
        env.close()


def stage_evaluation(cfg: DictConfig, logger: RunLogger, models, factory, frames: int) -> dict:
    """Deterministic evaluation on the training split and, if any, the test split."""
    splits = ["train"] + (["test"] if (cfg.eval.test_split and cfg.env.test_kwargs) else [])
    out = {}
    for split in splits:
        res = run_episodes(
            cfg, factory, models.actor, int(cfg.eval.episodes), split, logger, frames
        )
        logger.log_scalars(res.scalars(f"eval/{split}/"), step=frames)
        out[split] = {k: v for k, v in res.to_dict().items() if k not in ("rewards", "lengths")}
        ci = res.success_ci or res.reward_ci
        rate = res.success_rate if res.success_rate is not None else res.mean_reward
        print(
            f"[eval] {split}: success/mean reward {rate:.3f} (95% CI {ci[0]:.3f}-{ci[1]:.3f}) "
            f"over {res.num_episodes} episodes, mean length {res.mean_length:.1f}"
        )
    return out


# ============================================================================ 5. report
def stage_report(cfg: DictConfig, run_dir: Path, logger: RunLogger, summary: dict) -> Path:
    """summary.json (+ wandb summary), report.md, and the resolved config beside checkpoints."""
    logger.log_summary(summary)
    hydra_cfg = run_dir / ".hydra" / "config.yaml"
    ckpt_dir = run_dir / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    if hydra_cfg.exists():
        shutil.copyfile(hydra_cfg, ckpt_dir / "config.yaml")
    else:
        OmegaConf.save(cfg, ckpt_dir / "config.yaml", resolve=True)
    lines = [
        f"# {cfg.run_name}",
        "",
        f"PPO on {cfg.env.name}, encoder mode `{cfg.encoder.mode}`"
        + (
            f", latent {cfg.vae.latent_dim}, beta {cfg.vae.beta}"
            if cfg.encoder.mode != "none"
            else ""
        )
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
    lines += [
        "",
        "Write-up 001 (single seed, 100 episodes): raw-RGB baseline 0.42, latent 10 / beta 0.1: 0.54.",
        "",
        f"Training: {summary['ppo']['frames_per_second']:.0f} frames/s over {summary['ppo']['batches']} "
        f"batches; total time {summary['time_s']:.0f} s.",
        "Files: summary.json, checkpoints/ppo_last.pt, checkpoints/config.yaml, media/, csv/"
        + (", wandb/" if logger.wandb_dir else ""),
    ]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def stop_early(cfg: DictConfig, run_dir: Path, t0: float, **stages: Any) -> dict:
    """``stop_after``: a summary of the stages that ran (no ``eval``, so sweeps skip it)."""
    summary = {
        "run_name": cfg.run_name,
        "stopped_after": cfg.stop_after,
        **stages,
        "time_s": time.perf_counter() - t0,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "run_dir": str(run_dir),
    }
    write_summary(run_dir, summary)
    where = stages.get("encoder", stages["frames"])["path"]
    print(f"[report] stopped after stage {cfg.stop_after!r}: {where}")
    return summary


def run(cfg: DictConfig, run_dir: str | Path) -> dict:
    """The whole recipe on a composed config, writing into ``run_dir``; returns the summary."""
    t0 = time.perf_counter()
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    code = code_version()  # the code this run imported, before anyone edits the checkout
    run_dir = Path(run_dir)
    check_config(cfg)
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    torch.manual_seed(cfg.seed)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    mode = cfg.encoder.mode

    # 1-2. Frames and encoder (not for the pixel baseline; not when a checkpoint is given).
    encoder = decoder = None
    encoder_info: dict = {"source": None}
    frames_info: dict = {}
    need_decoder = mode == "finetune" and cfg.encoder.aux_weight > 0
    if mode != "none":
        if cfg.encoder.checkpoint:
            encoder, decoder, encoder_info = load_pretrained(cfg, need_decoder)
        else:
            frames = stage_frames(cfg, run_dir, resolved)
            frames_info = {"path": str(frames.path), "frames": len(frames), **frames.metadata}
            provenance = {"code": code, "started": started}
            if cfg.stop_after == "frames":
                return stop_early(cfg, run_dir, t0, frames=frames_info, **provenance)
            encoder, decoder, encoder_info = stage_encoder(cfg, run_dir, frames, resolved)
            if cfg.stop_after == "encoder":
                return stop_early(
                    cfg, run_dir, t0, frames=frames_info, encoder=encoder_info, **provenance
                )

    # 3. PPO.
    logger = make_logger(cfg, run_dir, cfg.run_name, resolved)
    models, factory, result = stage_ppo(cfg, run_dir, logger, encoder, decoder)
    if mode == "finetune":
        encoder_info.update(
            save_finetuned_encoder(cfg, run_dir, logger, models, factory, decoder, result.frames)
        )

    # 4. Evaluation.
    evaluation = stage_evaluation(cfg, logger, models, factory, result.frames)

    # 5. Report.
    summary = {
        "run_name": cfg.run_name,
        "config": {
            "mode": mode,
            "env": cfg.env.name,
            "latent_dim": int(cfg.vae.latent_dim),
            "beta": float(cfg.vae.beta),
            "seed": int(cfg.seed),
            "pixel_policy": cfg.encoder.pixel_policy if mode == "none" else None,
            "critic_detach": bool(cfg.encoder.critic_detach) if mode == "finetune" else None,
        },
        "frames": frames_info,
        "encoder": encoder_info,
        "ppo": {
            "frames": result.frames,
            "batches": result.batches,
            "updates": result.updates,
            "checkpoint": result.checkpoint,
            "frames_per_second": result.frames_per_second,
            "last": result.last_metrics,
        },
        "eval": evaluation,
        "time_s": time.perf_counter() - t0,
        "code": code,
        "started": started,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "run_dir": str(run_dir),
        "wandb_dir": logger.wandb_dir,
    }
    report = stage_report(cfg, run_dir, logger, summary)
    wandb_dir = logger.wandb_dir
    logger.finish()
    print(f"[report] {report}\n[report] summary: {run_dir / 'summary.json'}")
    if wandb_dir:
        print(f"[report] wandb (offline) run: {wandb_dir}  (sync with `wandb sync {wandb_dir}`)")
    return summary


@hydra.main(config_path="configs/ppo_vae", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
