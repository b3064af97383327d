"""Train a state encoder on a dataset from our environments.

Models (``model=``): ``ae`` (autoencoder), ``vae`` (VAE / beta-VAE, write-ups 001-002),
``linearised`` (write-up 000's linearised latent space), ``vae_a`` (write-up 002's VAE with
action loss) and ``siamese`` (write-up 002's contrastive encoder). Data (``data=``):
``point_mass_frames``, ``kuka_frames``, ``point_mass_trajectories``, ``box_stacking``; each is
generated from our envs into ``datasets/`` the first time and reused afterwards. ``frames``
reads frames you wrote yourself, from any env (a ``MemmapDataset`` or ``TensorDict.memmap_``
folder at ``data.path``).

Examples::

    python recipes/train_encoder.py model=vae data=point_mass_frames
    python recipes/train_encoder.py model=linearised data=point_mass_trajectories
    python recipes/train_encoder.py model=vae data=box_stacking model.encoder.latent_dim=12
    python recipes/train_encoder.py model=vae_a data=box_stacking \\
        model.margin_reference=runs/train_encoder/vae-box_stacking-seed0
    python recipes/train_encoder.py model=siamese data=box_stacking data.variant=D_m
    python recipes/train_encoder.py model=ae data=kuka_frames preset=quick
    python recipes/train_encoder.py model=vae data=frames data.path=/my/frames
    python recipes/train_encoder.py model=vae data=point_mass_frames resume=true   # continue

Outputs (in ``runs/train_encoder/<run_name>``, the Hydra run folder, which also holds
``.hydra/config.yaml``): ``checkpoints/epoch_XXXX.pt`` + ``.yaml`` (resumable),
``encoder.pt`` (final encoder + decoder, for ``EncoderTransform.from_checkpoint``),
``media/*.png``, ``csv/``, ``wandb/`` (offline) and ``summary.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from trl_staterep.configs import register_configs
from trl_staterep.loggers import (
    RunLogger,
    check_logger,
    keep_hydra_files,
    refuse_run_over_run,
    restore_hydra_files,
)
from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.training import (
    PairData,
    check_optimizer,
    describe,
    encoder_config,
    fit_objective_to_training,
    make_loss,
    make_training_data,
    train_encoder,
    training_units,
)
from trl_staterep.training.encoder import check_resume_run
from trl_staterep.training.visuals import epoch_figures, latent_scatter_figure, loss_curve_figure

register_configs("train_encoder")  # the dataclass schemas recipes/configs/train_encoder extends


def representation_metrics(latents: torch.Tensor, states: torch.Tensor | None) -> dict:
    """Ground-truth metrics of the final codes (trl_staterep.eval), where states are known."""
    if states is None or len(states) < 10:
        return {}
    from trl_staterep.eval.representation import (
        ground_truth_correlation,
        knn_mse,
        linear_probe_r2,
    )

    return {
        "eval/ground_truth_correlation": ground_truth_correlation(latents, states)["mean"],
        "eval/knn_mse": knn_mse(latents, states, k=5),
        "eval/linear_probe_r2": linear_probe_r2(latents, states)["r2"],
    }


def run(cfg: DictConfig, run_dir: str | Path) -> dict:
    """The recipe on a composed config, writing into ``run_dir``; returns the summary."""
    run_dir = Path(run_dir)
    if not cfg.resume:  # before anything is written over the earlier run's records
        refuse_run_over_run(
            run_dir,
            ("checkpoints", "encoder.pt", "summary.json", "csv"),
            "encoder.yaml (checkpoints/epoch_*.yaml while it trains)",
        )
    if not cfg.resume:
        keep_hydra_files(run_dir)  # what a later refused call into the folder puts back
    check_logger(cfg.logger)  # backends and mode, before the data is generated
    resolved = OmegaConf.to_container(cfg, resolve=True)
    check_optimizer(resolved["train"]["optimizer"], "train.optimizer", owner="train_encoder")
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    torch.manual_seed(cfg.seed)
    t0 = time.perf_counter()

    # 1. Data: generated from our envs on first use, loss-ready batches per epoch.
    data = make_training_data(
        resolved["data"], loss=cfg.model.loss, batch_size=cfg.train.batch_size, seed=cfg.seed
    )

    # 2. Model: the encoder family from the model config, its input size from the data.
    enc_cfg = encoder_config(resolved["model"]["encoder"], data.input_fields())
    encoder = build_encoder(enc_cfg)
    decoder = None if cfg.model.loss == "contrastive" else build_decoder(enc_cfg)

    # 3. Loss: VAELoss / LinearisedVAELoss / ActionContrastiveLoss / ContrastiveLoss. A linear
    # beta / gamma with null steps or delay is laid over this training (VAE-A's gamma: 0 for a
    # tenth of it, then 40 -> 100, write-up 002's 50 + 450 of 500 epochs at any length).
    train = cfg.train
    units = training_units(train.epochs, train.steps, len(data), train.schedule_unit)
    resolved["model"] = fit_objective_to_training(resolved["model"], units)
    loss = make_loss(
        resolved["model"],
        encoder,
        decoder,
        frame_key=data.frame_key,
        margin_pairs=data.pair_batches() if isinstance(data, PairData) else None,
    )

    # 4. Train: progress bar, csv + wandb scalars, pictures and a checkpoint each epoch.
    if cfg.resume:
        # Before the logger writes into the run: a resume under another loss weight, data or
        # batch size (a -m sweep resumed with its values in another order...) is refused,
        # naming the keys; Hydra's rewritten .hydra/*.yaml are put back.
        try:
            check_resume_run(run_dir, resolved)
        except ValueError:
            restore_hydra_files(run_dir)
            raise
        keep_hydra_files(run_dir)
    logger = RunLogger(
        run_dir,
        cfg.run_name,
        backends=list(cfg.logger.backends),
        project=cfg.logger.project,
        mode=cfg.logger.mode,
        config=resolved,
        group=cfg.logger.group,
    )
    result = train_encoder(
        loss,
        data,
        run_dir=run_dir,
        epochs=train.epochs,
        steps=train.steps,
        optimizer=resolved["train"]["optimizer"],
        logger=logger,
        log_every=train.log_every,
        checkpoint_every=train.checkpoint_every,
        keep_checkpoints=train.keep_checkpoints,
        resume=cfg.resume,
        schedule_unit=train.schedule_unit,
        grad_clip=train.grad_clip,
        device=cfg.device,
        config=resolved,
        progress=train.progress,
    )

    # 5. Final pictures and summary: codes of held-out observations against ground truth.
    encoder.eval()
    ev = data.eval_set(cfg.eval.samples)
    with torch.no_grad():
        latents = encoder(ev["frames"].to(cfg.device)).cpu()
    states = ev["states"]
    logger.log_image("final/loss_curve", loss_curve_figure(result.history, cfg.run_name))
    logger.log_image(
        "final/latent",
        latent_scatter_figure(
            latents,
            labels=ev["labels"],
            values=None if states is None else states[:, 0],
            label_name=ev["label_name"] or ("state[0]" if states is not None else ""),
            title=f"{cfg.model.name} codes, {data.info.get('name')}",
        ),
    )
    for name, fig in epoch_figures(loss, data.preview()).items():
        logger.log_image(name.replace("encoder/", "final/"), fig)
    metrics = representation_metrics(latents, states)
    summary = {
        "run_name": cfg.run_name,
        "model": cfg.model.name,
        "loss": type(loss).__name__,
        "encoder": enc_cfg.to_dict(),
        "data": describe(data),
        **result.summary(),
        **metrics,
        "total_time_s": time.perf_counter() - t0,
    }
    if hasattr(loss, "margin"):
        summary["margin"] = float(loss.margin)
    logger.log_summary(summary)
    logger.finish()
    print(
        f"{cfg.run_name}: {result.steps} steps, loss {result.first_loss:.4g} -> "
        f"{result.final_loss:.4g}; encoder at {result.encoder_path}"
    )
    return summary


@hydra.main(config_path="configs/train_encoder", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
