"""PPO with compressed RGB inputs for robotic grasping (write-up 001), on KukaGrasp-v0.

The method, stage by stage (each stage a function below; the config is
``trl_staterep.configs.PPOVAEConfig``, checked whole before stage 1 runs):

1. **Frames** -- the VAE's dataset: RGB frames from a behaviour policy (``frames.policy``:
   random, scripted, or ``ppo``, a pixel-baseline PPO run whose frames are kept, as the write-up
   did; its metrics are ``frames_ppo/*``). Reused when complete at ``frames.path``.
2. **Encoder** -- a VAE / beta-VAE (``vae.latent_dim``, ``vae.beta``) trained with ``VAELoss``
   by the shared ``train_encoder`` loop; or loaded from ``encoder.checkpoint``.
3. **PPO** -- TorchRL ``Collector`` + GAE + ``ClipPPOLoss`` on the observation of
   ``encoder.mode``: ``none`` (pixels: a CNN, or the write-up's raw-pixel MLP), ``frozen``
   (the latent mean, by an ``EncoderTransform`` on the env) or ``finetune`` (the encoder is the
   actor-critic's shared trunk, trained by PPO + the VAE loss, then saved with its decoder as
   ``encoder/encoder_finetuned.pt`` and its reconstructions pictured).
4. **Evaluation** -- the deterministic policy over ``eval.episodes`` episodes on the training
   objects and on the test split: success rate with a 95 % Wilson interval.
5. **Report** -- ``summary.json``, ``report.md`` (``trl_staterep.report``); metrics in csv and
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

On a SLURM cluster the sweep runs one job per point with Hydra's submitit launcher
(``pip install hydra-submitit-launcher``; ``-m hydra/launcher=submitit_slurm
hydra.launcher.partition=<p> hydra.launcher.cpus_per_task=8 hydra.launcher.timeout_min=600``).

A killed run resumes with the same command plus ``resume=true`` (under every preset; give
``run_name=`` to resume a ``preset=quick`` run): the frames continue from the last flushed
episode, the VAE from its last epoch and PPO from ``runs/ppo_vae/<run_name>/checkpoints``.
A ``-m`` sweep's folder is dated, so a killed sweep resumes with the same command plus
``hydra.sweep.dir=multirun/ppo_vae/<date> resume=true`` (the folder of the killed sweep; every
point of it must have started, since a point with no run to resume is an error).
A resume under settings that change what the run computes (``ppo.lr``, ``ppo.clip_epsilon``,
``vae.beta``, the env...) is refused before anything is written, naming each key: the PPO
checkpoint's optimiser state would drop a new lr, and a new clip was taken midway.
``RESUME_NEUTRAL_KEYS`` lists what may change (logging, final evaluation, device, and
``ppo.total_frames``, to extend a run, unless a schedule is annealed over it).

A run without ``resume=true`` into a folder that holds a run is refused before anything is
written there; Hydra's ``.hydra/*.yaml``, which Hydra rewrites before the recipe starts, are
put back from the copy the run kept in ``.hydra/accepted/``.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from trl_staterep import configs, report
from trl_staterep.configs import make_env_factory as env_factory
from trl_staterep.configs import ppo_config
from trl_staterep.data import FrameSink, collect_frames, open_complete_dataset
from trl_staterep.data.store import dataset_status
from trl_staterep.loggers import RunLogger, code_version, restore_hydra_files
from trl_staterep.modules import build_decoder, build_encoder, load_decoder, load_encoder
from trl_staterep.modules.checkpoint import weights_checksum
from trl_staterep.objectives.vae import VAELoss
from trl_staterep.report import PrefixedLogger as _Prefixed
from trl_staterep.report import make_logger
from trl_staterep.rl.config import PPOConfig, resolve_device
from trl_staterep.rl.evaluation import evaluate_policy
from trl_staterep.rl.loop import train_ppo
from trl_staterep.rl.models import make_ppo_models
from trl_staterep.rl.update import RepresentationAuxLoss
from trl_staterep.training import FrameData, encoder_config, make_loss, train_encoder
from trl_staterep.training.encoder import check_resume_config

configs.register_configs("ppo_vae")  # the dataclass schemas recipes/configs/ppo_vae extends


# ============================================================================ 1. frames
def stage_frames(cfg: DictConfig, run_dir: Path, resolved: dict):
    """The frame dataset for the VAE: reused if complete, else collected (resumably).

    A dataset at ``frames.path`` made with other parameters (env, policy, seed, image size,
    size) is refused, as train_encoder refuses it: reused, it trained the VAE on another env's
    frames and the summary reported this run's parameters."""
    fr = cfg.frames
    path = Path(str(fr.path))
    if fr.policy == "ppo":
        ds = open_complete_dataset(path, min_frames=fr.size, params=ppo_frames_params(cfg))
        if ds is not None:
            print(f"[frames] reusing {len(ds)} frames at {path}")
            return ds
        return stage_frames_ppo(cfg, run_dir, resolved, path)
    reused = dataset_status(path)[0] == "complete"  # collect_frames checks its parameters
    env_kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    # PointMassPush's scripted policy is its expert pusher.
    policy = (
        "expert" if (fr.policy == "scripted" and cfg.env.name == "PointMassPush") else fr.policy
    )
    steps = env_kwargs.get("max_steps") or env_kwargs.get("max_episode_steps") or 200
    ds = collect_frames(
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
    if reused:
        print(f"[frames] reusing {len(ds)} frames at {path}")
    return ds


def ppo_frames_params(cfg: DictConfig) -> dict:
    """The parameters a ``frames.policy=ppo`` dataset records (``FrameSink``'s metadata)."""
    return {
        "kind": "frames",
        "policy": "ppo",
        "env": cfg.env.name,
        "image_size": cfg.env.image_size,
    }


def stage_frames_ppo(cfg: DictConfig, run_dir: Path, resolved: dict, path: Path):
    """``frames.policy=ppo``: the frames a pixel-baseline PPO run trains on (write-up 001's
    dataset), kept batch by batch. Only frames of batches the PPO checkpoint counts are kept,
    so a resume repeats none; its metrics are logged as ``frames_ppo/*``."""
    sink = FrameSink(
        path,
        cfg.frames.size,
        metadata={k: v for k, v in ppo_frames_params(cfg).items() if k not in ("kind", "policy")},
        checkpoint=run_dir / "frames_ppo" / "ppo_last.pt",
    )
    factory = env_factory(cfg)
    models = make_ppo_models(factory.single()(), "cnn", device=resolve_device(cfg.device))
    logger = make_logger(cfg, run_dir, f"{cfg.run_name}-frames", resolved)
    ppo = ppo_config(
        cfg, total_frames=int(cfg.frames.size), critic_detach=False, aux_loss_weight=0.0
    )
    train_ppo(
        factory,
        models.actor,
        models.critic,
        ppo,
        _Prefixed(logger, "frames_ppo"),
        checkpoint_dir=run_dir / "frames_ppo",
        resume=cfg.resume,
        on_batch=sink,
        progress=cfg.progress,
    )
    logger.finish()
    return sink.finish()


# ============================================================================ 2. encoder
def load_pretrained(cfg: DictConfig, need_decoder: bool):
    """The encoder (and decoder) at ``encoder.checkpoint``, checked against the config and
    against the env's frames (their channels too), before any stage runs."""
    path = str(cfg.encoder.checkpoint)
    size, channels = int(cfg.env.image_size), configs.PPO_VAE_FRAME_CHANNELS
    expected = {"latent_dim": int(cfg.vae.latent_dim), "image_size": size, "channels": channels}
    try:
        encoder = load_encoder(path, expected_config=expected)
    except ValueError as err:
        # An encoder of 1-channel images passed here and failed inside EncoderTransform,
        # naming no key: the env's frames are named beside the checkpoint's (in err).
        raise ValueError(
            f"encoder.checkpoint={path!r} does not match this run: env.name={cfg.env.name} "
            f"renders {channels}-channel (RGB) {size}x{size} frames (env.image_size={size}) "
            f"and vae.latent_dim={cfg.vae.latent_dim}; {err}"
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
    info = encoder.checkpoint_info
    return encoder, decoder, {"source": "checkpoint", "path": path, **checkpoint_identity(info)}


def checkpoint_identity(info: dict) -> dict:
    """An encoder file's ``beta`` (its training's last, if it recorded one) and ``checksum``
    (None when the file predates them): what the summary and the PPO checkpoint record."""
    extra = info.get("extra") or {}
    history = extra.get("history") or [{}]
    beta = extra.get("beta", history[-1].get("beta"))
    return {"beta": None if beta is None else float(beta), "checksum": info.get("checksum")}


def stage_encoder(cfg: DictConfig, run_dir: Path, frames, resolved: dict):
    """Train the VAE on the frames (resumable); returns ``(encoder, decoder, info)``."""
    v = cfg.vae
    data = FrameData(frames, key="pixels", batch_size=v.batch_size, seed=cfg.seed, state_key=None)
    spec = {k: v[k] for k in configs.VAE_ENCODER_KEYS}
    enc_cfg = encoder_config({**spec, "stochastic": True}, data.input_fields())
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
        device=resolve_device(cfg.device),
        config=resolved,
        progress=cfg.progress,
        resume_neutral_keys=resume_neutral_keys(cfg),
    )
    logger.finish()
    info = {"source": "trained", "path": str(result.encoder_path), **result.summary()}
    return encoder.cpu().eval(), decoder.cpu().eval(), info


# ============================================================================ 3. PPO
def check_resumed_encoder(checkpoint: Path, identity: dict) -> None:
    """Refuse to resume PPO at ``checkpoint`` on another encoder file than it started on.

    ``identity`` is ``{"encoder_path", "encoder_checksum"}`` of this run's
    ``encoder.checkpoint``; a PPO checkpoint from before it was stored is not checked.
    """
    if not checkpoint.exists() or identity.get("encoder_checksum") is None:
        return
    from trl_staterep.rl.loop import load_ppo_checkpoint

    stored = load_ppo_checkpoint(checkpoint).get("extra") or {}
    was = stored.get("encoder_checksum")
    if was is not None and was != identity["encoder_checksum"]:
        raise ValueError(
            f"resume=true: {str(checkpoint)!r} trained PPO on the encoder "
            f"{stored.get('encoder_path')!r} (checksum {was[:12]}), but encoder.checkpoint="
            f"{identity['encoder_path']!r} holds another (checksum "
            f"{identity['encoder_checksum'][:12]}); resume with the first file, or start a new "
            "run (another run_name) for the second"
        )


def stage_ppo(
    cfg: DictConfig,
    ppo: PPOConfig,
    run_dir: Path,
    logger: RunLogger,
    encoder,
    decoder,
    identity: dict | None = None,
):
    """The env and actor-critic of ``encoder.mode``, trained with PPO.

    ``identity`` (the ``encoder.checkpoint`` file's path and checksum) is stored in the PPO
    checkpoint, and a resume on another file is refused.
    """
    mode, device = cfg.encoder.mode, resolve_device(cfg.device)
    identity = dict(identity or {})
    if cfg.resume:
        check_resumed_encoder(run_dir / "checkpoints" / "ppo_last.pt", identity)
    if encoder is not None and encoder.latent_dim != cfg.vae.latent_dim:
        raise ValueError(
            f"the encoder's latent size is {encoder.latent_dim} but vae.latent_dim is "
            f"{cfg.vae.latent_dim}"
        )
    factory = env_factory(cfg, encoder if mode == "frozen" else None)
    trunk = {}  # frozen: the env writes the latent; none: pixels; finetune: the encoder
    if mode == "none":
        trunk = {"scale_pixels": cfg.encoder.scale_pixels}
    elif mode == "finetune":
        encoder.train().requires_grad_(True)
        trunk = {"encoder": encoder.to(device), "freeze_batchnorm": cfg.encoder.freeze_batchnorm}
    models = make_ppo_models(
        factory.single()(),
        configs.policy_architecture(cfg.encoder),
        device=device,
        **trunk,
        hidden_sizes=list(cfg.ppo.hidden_sizes),
        activation=cfg.ppo.activation,
    )
    aux = None  # finetune: the VAE loss on the same minibatch's pixels
    if mode == "finetune" and cfg.encoder.aux_weight > 0:
        aux = RepresentationAuxLoss(
            VAELoss(encoder, decoder.to(device), beta=float(cfg.vae.beta)),
            posterior_keys=models.posterior_keys,
        )
    every, evaluate = int(cfg.eval.during_training_every), None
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
        extra_checkpoint={"mode": mode, "architecture": models.architecture, **identity},
    )
    return models, factory, result


# ============================================================================ 4. evaluation
def run_episodes(cfg, factory, policy, episodes: int, split="train", logger=None, step=None):
    """``episodes`` deterministic episodes on ``split`` (``test``: with ``env.test_kwargs``)."""
    test_kwargs = (
        OmegaConf.to_container(cfg.env.test_kwargs, resolve=True) if split == "test" else {}
    )
    # One env, whatever collector.num_envs the training batched (evaluate_policy steps one).
    env = factory.single().with_kwargs(**test_kwargs)()
    strips = logger is not None and cfg.eval.image_strips
    try:
        return evaluate_policy(
            env,
            policy,
            num_episodes=episodes,
            seed=int(cfg.eval.seed),
            success_threshold=cfg.env.success_threshold,
            logger=logger,
            image_name=f"eval/episode_{split}" if strips else None,
            step=step,
            progress=cfg.progress,
        )
    finally:
        env.close()


def stage_evaluation(cfg: DictConfig, logger: RunLogger, models, factory, frames: int) -> dict:
    """Deterministic evaluation on the training split and, if any, the test split."""
    splits = ["train"] + (["test"] if (cfg.eval.test_split and cfg.env.test_kwargs) else [])
    if cfg.resume:  # a kill during the evaluation: its rows are logged again below
        logger.forget("eval/", frames)
    out = {}
    for split in splits:
        res = run_episodes(
            cfg, factory, models.actor, int(cfg.eval.episodes), split, logger, frames
        )
        logger.log_scalars(res.scalars(f"eval/{split}/"), step=frames)
        out[split] = {k: v for k, v in res.to_dict().items() if k not in ("rewards", "lengths")}
        report.print_evaluation(split, res)
    return out


# ============================================================================ the run
# The keys of ppo_vae's config that may change when a run is resumed (a key names itself and
# everything under it; check_resume_config refuses a change of any other key, naming it).
# They decide how the run reports and where it runs, not what a training step computes:
# ``stop_after`` (a run stopped after its frames or encoder continues to PPO), logging, the
# final evaluation (eval.episodes, eval.seed, eval.test_split, eval.image_strips,
# eval.reconstruction_frames: read after PPO has finished; eval.during_training_* are
# compared, since they run the policy amid the training), the checkpoint interval, the log
# interval of the VAE, and the path of a given encoder.checkpoint (its contents are compared
# by their checksum, check_resumed_encoder). ppo.total_frames may grow, to extend a run,
# unless ppo.anneal_lr or ppo.anneal_clip_epsilon lay a schedule over it (then the frames
# already trained were under another schedule, and it is compared too).
RESUME_NEUTRAL_KEYS = (
    "resume",
    "run_name",
    "device",
    "ppo.device",
    "collector.encoder_device",
    "num_threads",
    "progress",
    "stop_after",
    "logger",
    "eval.episodes",
    "eval.seed",
    "eval.test_split",
    "eval.image_strips",
    "eval.reconstruction_frames",
    "ppo.checkpoint_every",
    "vae.log_every",
    "encoder.checkpoint",
)


def resume_neutral_keys(cfg: DictConfig) -> tuple[str, ...]:
    """:data:`RESUME_NEUTRAL_KEYS`, with ``ppo.total_frames`` where no schedule is laid over it."""
    annealed = bool(cfg.ppo.get("anneal_lr")) or bool(cfg.ppo.get("anneal_clip_epsilon"))
    return RESUME_NEUTRAL_KEYS + (() if annealed else ("ppo.total_frames",))


def stored_run_config(run_dir: Path) -> tuple[dict | None, Path | None]:
    """The config a run in ``run_dir`` was started (and last resumed) with: ``run.json``'s,
    written at every start before any stage, else ``checkpoints/config.yaml``, written when
    a run finishes (``(None, None)``: neither holds one)."""
    record = run_dir / report.RUN_RECORD
    if record.is_file():
        import json

        config = json.loads(record.read_text()).get("config")
        if config is not None:
            return config, record
    saved = run_dir / "checkpoints" / "config.yaml"
    if saved.is_file():
        return OmegaConf.to_container(OmegaConf.load(saved), resolve=False), saved
    return None, None


def check_resumed_config(cfg: DictConfig, run_dir: Path, resolved: dict) -> None:
    """Refuse ``resume=true`` under settings that change the numbers, before anything is
    written: the optimiser state loaded from the PPO checkpoint dropped a changed
    ``ppo.lr`` without a word, a changed ``ppo.clip_epsilon`` was taken midway, and
    ``run.json`` / ``checkpoints/config.yaml`` then recorded only the new values. Hydra's
    rewritten ``.hydra/*.yaml`` are put back."""
    stored, source = stored_run_config(run_dir)
    if stored is None:
        if (run_dir / "checkpoints").is_dir() or (run_dir / "encoder").is_dir():
            check_resume_config(None, resolved, source=f"the run in {run_dir}")  # warns
        return
    try:
        check_resume_config(
            stored,
            resolved,
            neutral=resume_neutral_keys(cfg),
            source=f"the run's config ({source})",
            hint=(
                "Resume with the run's own settings (those keys as stored), or start a new run "
                "(another run_name) for the new ones."
            ),
        )
    except ValueError:
        restore_hydra_files(run_dir)
        raise


def run(cfg: DictConfig, run_dir: str | Path) -> dict:
    """The whole recipe on a composed config, writing into ``run_dir``; returns the summary."""
    t0 = time.perf_counter()
    # The code this run imported, before anyone edits the checkout.
    provenance = {"code": code_version(), "started": report.now()}
    run_dir = Path(run_dir)
    ppo = configs.check_ppo_vae_config(cfg)  # every value, before any stage runs
    resolved = OmegaConf.to_container(cfg, resolve=True)
    if cfg.resume:  # before any record is rewritten
        check_resumed_config(cfg, run_dir, resolved)
    # First: a fresh run over an earlier one is refused before any record is rewritten.
    report.open_run(run_dir, cfg.run_name, resume=cfg.resume, config=resolved)
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    torch.manual_seed(cfg.seed)
    mode = cfg.encoder.mode

    # 1-2. Frames and encoder (not for the pixel baseline; not when a checkpoint is given).
    encoder = decoder = None
    encoder_info: dict = {"source": None}
    frames_info: dict = {}
    if mode != "none" and cfg.encoder.checkpoint:
        encoder, decoder, encoder_info = load_pretrained(
            cfg, need_decoder=mode == "finetune" and cfg.encoder.aux_weight > 0
        )
    elif mode != "none":
        frames = stage_frames(cfg, run_dir, resolved)
        frames_info = {"path": str(frames.path), "frames": len(frames), **frames.metadata}
        if cfg.stop_after == "frames":
            return report.stop_early(cfg, run_dir, t0, frames=frames_info, **provenance)
        encoder, decoder, encoder_info = stage_encoder(cfg, run_dir, frames, resolved)
        if cfg.stop_after == "encoder":
            return report.stop_early(
                cfg, run_dir, t0, frames=frames_info, encoder=encoder_info, **provenance
            )

    # 3. PPO.
    logger = make_logger(cfg, run_dir, cfg.run_name, resolved)
    identity = {}
    if encoder_info["source"] == "checkpoint":
        identity = {
            "encoder_path": encoder_info["path"],
            "encoder_checksum": encoder_info["checksum"] or weights_checksum(encoder.state_dict()),
        }
    models, factory, result = stage_ppo(cfg, ppo, run_dir, logger, encoder, decoder, identity)
    if mode == "finetune":
        encoder_info.update(
            report.save_finetuned_encoder(
                cfg, run_dir, logger, models, factory, decoder, result.frames
            )
        )

    # 4. Evaluation.
    evaluation = stage_evaluation(cfg, logger, models, factory, result.frames)

    # 5. Report.
    wandb_dir = logger.wandb_dir
    summary = report.ppo_vae_summary(
        cfg, run_dir, frames_info, encoder_info, result, evaluation, t0, provenance, wandb_dir
    )
    report_path = report.write_report(cfg, run_dir, logger, summary)
    logger.finish()
    print(f"[report] {report_path}\n[report] summary: {run_dir / 'summary.json'}")
    if wandb_dir:
        print(f"[report] wandb (offline) run: {wandb_dir}  (sync with `wandb sync {wandb_dir}`)")
    return summary


@hydra.main(config_path="configs/ppo_vae", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
