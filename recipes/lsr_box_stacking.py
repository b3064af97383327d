"""Write-up 002's box-stacking study: encoders, the Latent Space Roadmap, its metrics, executed plans.

Stages, top to bottom, as the write-up's method section runs:

1. **Data** -- the four pair datasets D_f, D_l, D_r, D_m (2500 pairs each, 1598 of them action
   pairs) and a holdout set of the same size per dataset, rendered from ``BoxStacking-v0`` into
   ``data.root`` on first use and reused when complete.
2. **Models** -- per dataset and seed: the write-up's beta-VAE, VAE-A and Siamese (12-D
   codes; beta 0 -> 1.5; VAE-A's gamma 0 for a warm-up, then 40 -> 100, with d_m measured on
   the same dataset's beta-VAE; Siamese: the write-up's layers with ceil pooling, a linear
   L2-normalised code and the follow-up code's Hadsell loss, margin 1, see
   ``model/siamese.yaml``), and three baselines: raw pixels, PCA
   (scikit-learn) and a plain autoencoder. Trained ones go through the shared
   ``train_encoder`` loop (checkpointed, resumable).
3. **Roadmap** -- the training observations' codes (both images of every pair) clustered with
   HDBSCAN into a ``LatentSpaceRoadmap``, joined along the action pairs, each edge carrying its
   ``(from_column, to_column)`` moves.
4. **Metrics** -- the write-up's table (clusters, homogeneity, edges, edge correctness, "% all",
   "% any" over 1000 holdout start/goal pairs), V-measure and silhouette, and what the write-up
   did not do: every planned path executed in the env (the share reaching the goal exactly, how
   often a hop maps to no legal move). Plus a t-SNE plot of holdout codes coloured by true
   state, and the roadmap drawn over a PCA projection.
5. **Report** -- the table over seeds (mean and spread) beside the write-up's numbers, in
   ``report.md`` and ``summary.json``; scalars and PNGs in csv and wandb (offline).

A *cell* is one (model, dataset, seed). Its folder ``<out_dir>/cells/<model>-<dataset>-seed<seed>``
holds ``train/`` (the train_encoder run), ``roadmap.npz``, ``roadmap.png``, ``tsne.png`` and
``metrics.json``. A cell with ``metrics.json`` is finished: later runs with the same
``run_name`` reuse it (after checking it was made with the same settings), so ``-m`` sweeps
over seeds share cells, and a final run over all seeds only writes the table. A killed run
continues with the same command plus ``resume=true`` (half-trained cells resume from their
newest epoch checkpoint).

A run's own records (``report.md``, ``summary.json``, the scalars and PNGs of its logger)
cover the cells of its selection; a later run into the same folder, ``report_only`` included,
replaces them whole (the cells are what is kept and reused), after refusing any finished cell
made with other settings.

A ``-m`` sweep runs each job in ``<out_dir>/sweep/<date>/<job number>`` (its ``report.md``,
``summary.json`` and logs; dated, so a second sweep does not overwrite the first's), and all
jobs share the cells in ``<out_dir>/cells``. That suits a sweep over ``seeds``; a sweep over
any other setting would put its points' cells in one folder, and every point after the first
is refused ("made with other settings"). Name each point's run after the swept value, so
each has its own ``out_dir``: ``-m model.pixels.pool=4,8 'run_name=pool${model.pixels.pool}'``
(cells in ``runs/lsr_box_stacking/pool4`` and ``pool8``; with an explicit ``out_dir``, put
the value there: ``'out_dir=/data/lsr/pool${model.pixels.pool}'``).

Examples::

    python recipes/lsr_box_stacking.py                       # 6 models x 4 datasets x 3 seeds
    python recipes/lsr_box_stacking.py preset=quick          # a few minutes end to end
    python recipes/lsr_box_stacking.py 'models=[vae,vae_a,siamese]' 'datasets=[D_f,D_m]' seeds=0
    python recipes/lsr_box_stacking.py -m seeds=0,1,2        # one job per seed, then:
    python recipes/lsr_box_stacking.py 'seeds=[0,1,2]'       # reuses the cells, writes the table
    python recipes/lsr_box_stacking.py -m model.pixels.pool=4,8 'run_name=pool${model.pixels.pool}'
    python recipes/lsr_box_stacking.py resume=true           # after a kill
    python recipes/lsr_box_stacking.py report_only=true      # the table of the cells done so far
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from trl_staterep.configs import as_list, check_like_defaults, yaml_defaults
from trl_staterep.envs.box_stacking import STATES
from trl_staterep.eval import roadmap_metrics, state_labels
from trl_staterep.loggers import (
    RunLogger,
    check_logger,
    code_version,
    keep_hydra_files,
    restore_hydra_files,
    write_summary,
)
from trl_staterep.modules import EncoderConfig, build_decoder, build_encoder
from trl_staterep.planning import LatentSpaceRoadmap
from trl_staterep.training import (
    box_stacking_pairs,
    check_optimizer,
    encoder_config,
    fit_objective_to_training,
    make_loss,
    make_training_data,
    train_encoder,
)
from trl_staterep.transforms.image import to_float_chw
from trl_staterep.validation import as_config_error, check_bool, check_int

CONFIG_DIR = Path(__file__).resolve().parent / "configs" / "lsr_box_stacking"
_OWNER = "lsr_box_stacking"  # leads the messages of what the config checks refuse
DATASETS = ("D_f", "D_l", "D_r", "D_m")
MODEL_KINDS = ("pixels", "pca", "encoder")
# Cells run in this order within a dataset and seed: vae_a's d_m is measured on the beta-VAE.
MODEL_ORDER = ("pixels", "pca", "ae", "vae", "vae_a", "siamese")

#: Write-up 002's tables 1-2 (shared/reference/results.md): clusters, homogeneity, edges,
#: edge correctness, % all, % any.
WRITEUP: dict[tuple[str, str], tuple[float, ...]] = {
    ("vae", "D_f"): (715, 0.98, 617, 0.95, 8.05, 8.3),
    ("vae_a", "D_f"): (12, 1.0, 24, 1.0, 100.0, 100.0),
    ("siamese", "D_f"): (12, 1.0, 25, 0.96, 94.21, 98.1),
    ("vae", "D_m"): (757, 0.95, 644, 0.93, 1.0, 1.0),
    ("vae_a", "D_m"): (87, 0.86, 91, 0.85, 17.89, 20.3),
    ("siamese", "D_m"): (25, 0.95, 64, 0.88, 49.47, 52.6),
    ("vae", "D_r"): (740, 0.96, 646, 0.95, 5.95, 6.4),
    ("vae_a", "D_r"): (734, 0.99, 687, 0.98, 48.73, 49.2),
    ("siamese", "D_r"): (778, 0.99, 763, 0.99, 48.21, 49.6),
    ("vae", "D_l"): (41, 0.91, 44, 0.7, 10.1, 10.1),
    ("vae_a", "D_l"): (10, 0.94, 19, 1.0, 76.3, 76.3),
    ("siamese", "D_l"): (24, 0.94, 65, 0.82, 68.87, 77.5),
}
WRITEUP_NAMES = {"vae": "beta-VAE", "vae_a": "VAE-A", "siamese": "Siamese"}

#: The table's columns: (metric key, header, decimals).
TABLE_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("n_clusters", "clusters", 1),
    ("homogeneity", "homog.", 2),
    ("n_edges", "edges", 1),
    ("edge_correctness", "edge corr.", 2),
    ("paths_all_pct", "% all", 1),
    ("paths_any_pct", "% any", 1),
    ("exec_all_pct", "exec all %", 1),
    ("exec_any_pct", "exec any %", 1),
    ("no_legal_move_pct", "no legal move % (hops)", 1),
)
EXTRA_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("noise_fraction", "noise", 2),
    ("v_homogeneity", "V-hom.", 2),
    ("v_completeness", "V-compl.", 2),
    ("silhouette", "silhouette", 2),
    ("no_path_pct", "no path %", 1),
    ("mean_paths", "paths/pair", 2),
    ("exec_first_pct", "exec first %", 1),
    ("plans_with_no_legal_move_pct", "plans w/ illegal hop %", 1),
    ("time_cell_s", "cell time (s)", 0),
)


# ============================================================================ config
def check_config(cfg: DictConfig) -> None:
    """Refuse values of the wrong kind or range before any dataset is rendered, naming the key.

    Kinds come from the recipe's YAML defaults (:func:`~trl_staterep.configs.check_like_defaults`);
    the roadmap settings are checked by :class:`~trl_staterep.planning.LatentSpaceRoadmap`
    itself, and the sizes the stages read here.
    """
    check_like_defaults(cfg, yaml_defaults(CONFIG_DIR), owner=_OWNER)
    check_logger(cfg.logger)  # backends and mode
    r = cfg.roadmap
    try:
        LatentSpaceRoadmap(
            min_cluster_size=r.min_cluster_size,
            min_samples=r.min_samples,
            allow_single_cluster=r.get("allow_single_cluster", False),
        )
    except (TypeError, ValueError) as err:
        fields = ("min_cluster_size", "min_samples", "allow_single_cluster")
        keys = {f: f"roadmap.{f}" for f in fields}
        raise as_config_error(err, keys, node="roadmap", owner=_OWNER) from None
    for key, minimum in (
        ("data.size", 1),
        ("data.holdout_size", 1),
        ("data.image_size", 8),
        ("data.seed", 0),
        ("train.batch_size", 1),
        ("train.log_every", 1),
        ("eval.n_pairs", 1),
        ("eval.seed", 0),
        ("eval.tsne_points", 2),
        ("eval.tsne_pca_dims", 1),
        ("eval.tsne_iter", 250),
    ):
        check_int(key, OmegaConf.select(cfg, key), minimum, owner=_OWNER)
    check_int(
        "eval.silhouette_sample_size",
        cfg.eval.silhouette_sample_size,
        2,
        owner=_OWNER,
        allow_none=True,
    )
    for name, model in cfg.model.items():
        if model.get("kind") == "encoder":
            check_int(f"model.{name}.epochs", model.get("epochs"), 1, owner=_OWNER)
            check_encoder(name, model, int(cfg.data.image_size))
            check_objective(name, model, int(cfg.data.image_size))
    check_optimizer(
        OmegaConf.to_container(cfg.train.optimizer, resolve=True), "train.optimizer", owner=_OWNER
    )
    for key in ("num_threads", "eval.threads", "train.keep_checkpoints"):
        check_int(key, OmegaConf.select(cfg, key), 1, owner=_OWNER, allow_none=True)
    for key in ("resume", "report_only", "progress", "eval.execute", "train.visuals"):
        check_bool(key, OmegaConf.select(cfg, key), owner=_OWNER)


def check_encoder(name: str, model: DictConfig, image_size: int) -> None:
    """``model.<name>.objective.encoder`` checked by building its
    :class:`~trl_staterep.modules.EncoderConfig` as :func:`train_cell` does (box-stacking
    frames are RGB of ``data.image_size``), so ``latent_dim=0`` is refused before rendering."""
    key = f"model.{name}.objective.encoder"
    spec = OmegaConf.select(model, "objective.encoder")
    spec = OmegaConf.to_container(spec, resolve=True) if isinstance(spec, DictConfig) else spec
    if not isinstance(spec, Mapping):
        raise ValueError(f"lsr_box_stacking: {key} must be a mapping, got {spec!r}")
    try:
        encoder_config(spec, {"image_size": image_size, "channels": 3})
    except (TypeError, ValueError) as err:
        # encoder_config names its fields as train_encoder's ``model.encoder.*``; here they
        # live under this model's node.
        msg = str(err).replace("model.encoder.", "EncoderConfig.", 1)
        fields = dict.fromkeys([*(f.name for f in dataclasses.fields(EncoderConfig)), *spec])
        keys = {f: f"{key}.{f}" for f in fields}
        raise as_config_error(ValueError(msg), keys, node=key, owner=_OWNER) from None


def check_objective(name: str, model: DictConfig, image_size: int) -> None:
    """``model.<name>.objective``'s loss options checked by building its loss as
    :func:`train_cell` does (schedules laid over the epochs, :func:`make_loss` around an
    encoder of the model's own config), so ``margin=-1`` is refused before rendering, naming
    ``model.<name>.objective.margin``; before, it was refused when the cell's turn came, after
    the datasets were rendered and the earlier cells trained. VAE-A's ``margin: auto`` is
    measured on the beta-VAE cell then: here it stands in as a number."""
    node = f"model.{name}.objective"
    objective = OmegaConf.to_container(model.objective, resolve=True)
    keys = {k: f"{node}.{k}" for k in objective if k != "encoder"}
    try:
        objective = scaled_objective(model)
        if objective.get("loss") == "vae_a" and objective.get("margin") in (None, "auto"):
            objective = {**objective, "margin": 1.0}
        enc_cfg = encoder_config(objective["encoder"], {"image_size": image_size, "channels": 3})
        with torch.random.fork_rng(devices=[]):  # the cells' seeded inits stay as they were
            encoder = build_encoder(enc_cfg)
            decoder = None if objective.get("loss") == "contrastive" else build_decoder(enc_cfg)
            make_loss(objective, encoder, decoder)
    except (TypeError, ValueError) as err:
        raise as_config_error(err, keys, node=node, owner=_OWNER) from None


def selection(cfg: DictConfig) -> tuple[list[str], list[str], list[int]]:
    """The models (in run order), datasets and seeds a config selects, checked."""
    known = list(cfg.model.keys())
    models = as_list(cfg.models, "models", known, owner=_OWNER)
    for name in models:
        kind = cfg.model[name].get("kind")
        if kind not in MODEL_KINDS:
            raise ValueError(f"model.{name}.kind must be one of {list(MODEL_KINDS)}, got {kind!r}")
    vae_a_auto = "vae_a" in models and str(cfg.model.vae_a.objective.get("margin")) == "auto"
    if vae_a_auto and "vae" not in models:
        models.append("vae")  # d_m is measured on the beta-VAE of the same dataset and seed
        print("[config] vae_a with margin=auto measures d_m on the beta-VAE: adding model vae")
    rank = {m: i for i, m in enumerate(MODEL_ORDER)}
    models.sort(key=lambda m: rank.get(m, len(rank)))
    return (
        models,
        as_list(cfg.datasets, "datasets", DATASETS, owner=_OWNER),
        as_list(cfg.seeds, "seeds", owner=_OWNER),
    )


def scaled_objective(model_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The model's loss config with its schedules laid over its epochs.

    A linear ``beta`` with ``steps: null`` runs over all epochs; a ``gamma`` with ``delay`` /
    ``steps`` null waits ``round(warmup_fraction * epochs)`` epochs (write-up: 50 of 500),
    then rises over the rest. Epoch ``e`` (from 0) trains at schedule step ``e``, so a ramp
    over ``E`` epochs has ``E - 1`` steps: the last epoch trains at the end value (1.5, 100),
    as "scheduled 0 -> 1.5 over training" says. (Before session 18 the ramps had ``E`` and
    ``E - delay`` steps, so the last epoch trained at ``(E - 1) / E`` of the way: beta 1.35,
    gamma 93.3 at 10 epochs; the recorded cells of results/lsr_box_stacking.md were so trained.)

    Example:
        >>> obj = scaled_objective({"epochs": 20, "warmup_fraction": 0.1, "objective": {
        ...     "beta": {"kind": "linear", "start": 0.0, "end": 1.5, "steps": None},
        ...     "gamma": {"kind": "linear", "start": 40.0, "end": 100.0, "steps": None,
        ...               "delay": None}}})
        >>> obj["beta"]["steps"], obj["gamma"]["delay"], obj["gamma"]["steps"]
        (19, 2, 17)
    """
    if OmegaConf.is_config(model_cfg):
        model_cfg = OmegaConf.to_container(model_cfg, resolve=True)
    epochs = int(model_cfg["epochs"])
    obj = json.loads(json.dumps(model_cfg["objective"]))  # a plain deep copy
    return fit_objective_to_training(obj, epochs, float(model_cfg.get("warmup_fraction", 0.0)))


def cell_name(model: str, variant: str, seed: int) -> str:
    """``<model>-<dataset>-seed<seed>``, the cell's folder name."""
    return f"{model}-{variant}-seed{seed}"


def cell_spec(cfg: DictConfig, model: str, variant: str, seed: int) -> dict[str, Any]:
    """Everything a cell's figures depend on; a finished cell is reused only if it matches."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    m = dict(resolved["model"][model])
    if m["kind"] == "encoder":
        m["objective"] = scaled_objective(m)
    data = {k: resolved["data"][k] for k in ("size", "holdout_size", "image_size", "seed")}
    spec = {"model": model, "dataset": variant, "seed": seed, "config": m, "data": data}
    if m["kind"] == "encoder":
        spec["train"] = {k: resolved["train"][k] for k in ("batch_size", "optimizer")}
    spec["roadmap"] = resolved["roadmap"]
    spec["eval"] = resolved["eval"]
    return spec


def _spec_diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _spec_diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: cell {a!r}, requested {b!r}"]


# ============================================================================ 1. data
def stage_data(cfg: DictConfig, datasets: Iterable[str]) -> dict[str, dict[str, Any]]:
    """Render (first time) or open the training and holdout pairs of every dataset."""
    out = {}
    d = cfg.data
    for variant in datasets:
        sets = {}
        for split, size, pattern in (
            ("train", d.size, d.train_path),
            ("holdout", d.holdout_size, d.holdout_path),
        ):
            path = Path(str(pattern).format(variant=variant))
            sets[split] = box_stacking_pairs(
                path,
                variant,
                int(size),
                image_size=int(d.image_size),
                seed=int(d.seed),
                split=split,
                progress=bool(cfg.progress),
            )
            sets[f"{split}_path"] = str(path)
        out[variant] = sets
        print(
            f"[data] {variant}: {sets['train'].shape[0]} training pairs "
            f"({int(sets['train']['action'].sum())} action pairs), "
            f"{sets['holdout'].shape[0]} holdout pairs ({sets['train_path']})"
        )
    return out


def observations(pairs: Any) -> tuple[torch.Tensor, np.ndarray]:
    """All images of a pair set (image1 rows, then image2 rows) and their true state indices."""
    images = torch.cat([torch.as_tensor(pairs["image1"]), torch.as_tensor(pairs["image2"])])
    states = np.concatenate([np.asarray(pairs["state1"]), np.asarray(pairs["state2"])])
    return images, state_labels(states)


# ============================================================================ 2. models
def pooled_pixels(images: torch.Tensor, pool: int, batch: int = 512) -> np.ndarray:
    """uint8 ``[N, H, W, 3]`` images as ``[N, 3 * (H/pool) * (W/pool)]`` floats in [0, 1]."""
    rows = []
    for start in range(0, images.shape[0], batch):
        x = to_float_chw(images[start : start + batch], key="image")
        if pool > 1:
            x = torch.nn.functional.avg_pool2d(x, pool)
        rows.append(x.flatten(1).numpy())
    return np.concatenate(rows).astype(np.float32)


@torch.no_grad()
def encode_images(encoder: torch.nn.Module, images: torch.Tensor, device: str, batch: int = 256):
    """The encoder's codes (the mean for a stochastic one) of uint8 ``[N, H, W, 3]`` images."""
    encoder.eval()
    rows = []
    for start in range(0, images.shape[0], batch):
        x = to_float_chw(images[start : start + batch], key="image").to(device)
        rows.append(encoder(x).cpu().numpy())
    return np.concatenate(rows).astype(np.float64)


def fit_baseline(spec: Mapping[str, Any], train_images: torch.Tensor, seed: int):
    """The encode function of a ``pixels`` or ``pca`` baseline, fitted on the training images."""
    pool = int(spec.get("pool", 1))
    if spec["kind"] == "pixels":
        return lambda images: pooled_pixels(images, pool).astype(np.float64)
    from sklearn.decomposition import PCA

    pca = PCA(int(spec["latent_dim"]), whiten=bool(spec.get("whiten", False)), random_state=seed)
    pca.fit(pooled_pixels(train_images, pool))
    return lambda images: pca.transform(pooled_pixels(images, pool)).astype(np.float64)


def train_cell(
    cfg: DictConfig, model: str, variant: str, seed: int, cell_dir: Path, spec: dict
) -> torch.nn.Module:
    """Train (or resume, or reopen when already trained) one encoder with ``train_encoder``."""
    m = spec["config"]
    objective = m["objective"]
    data_cfg = {
        "name": "box_stacking",
        "variant": variant,
        "size": int(cfg.data.size),
        "image_size": int(cfg.data.image_size),
        "seed": int(cfg.data.seed),
        "split": "train",
        "path": str(cfg.data.train_path).format(variant=variant),
    }
    data = make_training_data(
        data_cfg,
        loss=objective["loss"],
        batch_size=int(cfg.train.batch_size),
        seed=seed,
        progress=bool(cfg.progress),
    )
    torch.manual_seed(seed)
    enc_cfg = encoder_config(objective["encoder"], data.input_fields())
    encoder = build_encoder(enc_cfg)
    decoder = None if objective["loss"] == "contrastive" else build_decoder(enc_cfg)
    if objective["loss"] == "vae_a" and objective.get("margin") in (None, "auto"):
        ref = cell_dir.parent / cell_name("vae", variant, seed) / "train"
        objective = {**objective, "margin_reference": str(ref)}
    loss = make_loss(
        objective,
        encoder,
        decoder,
        frame_key=data.frame_key,
        margin_pairs=data.pair_batches() if objective["loss"] == "vae_a" else None,
    )
    run_dir = cell_dir / "train"
    logger = RunLogger(run_dir, cell_dir.name, backends=["csv"], config=spec)
    try:
        result = train_encoder(
            loss,
            data,
            run_dir=run_dir,
            epochs=int(m["epochs"]),
            optimizer=OmegaConf.to_container(cfg.train.optimizer, resolve=True),
            logger=logger,
            log_every=int(cfg.train.log_every),
            keep_checkpoints=(
                None if cfg.train.keep_checkpoints is None else int(cfg.train.keep_checkpoints)
            ),
            resume=bool(cfg.resume),
            schedule_unit=objective.get("schedule_unit", "step"),
            device=cfg.device,
            visuals=bool(cfg.train.visuals),
            config=spec,
            progress=bool(cfg.progress),
        )
    except FileExistsError as err:
        raise FileExistsError(
            f"cell {cell_dir.name} was interrupted during or after training ({err}). Rerun the "
            "same command with resume=true to continue it."
        ) from None
    finally:
        logger.finish()
    train_info = result.summary()
    if hasattr(loss, "margin"):
        train_info["margin"] = float(loss.margin)
    (cell_dir / "train_summary.json").write_text(json.dumps(train_info, indent=2, default=str))
    return loss.encoder


# ============================================================================ 3-4. roadmap, metrics, plots
def tsne_figure(
    z: np.ndarray, labels: np.ndarray, title: str, seed: int, pca_dims: int, max_iter: int = 1000
):
    """t-SNE (scikit-learn) of codes, coloured by true state (the 12 STATES, legend by heights)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from sklearn.manifold import TSNE

    x = z
    if x.shape[1] > pca_dims:
        from sklearn.decomposition import PCA

        x = PCA(pca_dims, random_state=seed).fit_transform(x)
    perplexity = min(30.0, max(2.0, (x.shape[0] - 1) / 3))
    xy = TSNE(
        2, perplexity=perplexity, init="pca", random_state=seed, max_iter=max_iter
    ).fit_transform(x)
    fig = Figure(figsize=(6.2, 5.0))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    colours = [f"C{i}" for i in range(10)] + ["black", "gold"]
    for k, state in enumerate(STATES):
        sel = labels == k
        if sel.any():
            ax.scatter(xy[sel, 0], xy[sel, 1], s=5, c=colours[k], label=str(state), alpha=0.7)
    ax.legend(
        fontsize=6,
        markerscale=2,
        loc="center left",
        bbox_to_anchor=(1.0, 0.5),
        title="heights",
        title_fontsize=7,
    )
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    return fig


def evaluate_cell(
    cfg: DictConfig, encode, data: Mapping[str, Any], cell_dir: Path, title: str, seed: int
) -> dict[str, float]:
    """Codes of the training and holdout observations -> roadmap -> metrics -> PNGs."""
    train, hold = data["train"], data["holdout"]
    n = train.shape[0]
    train_images, train_states = observations(train)
    hold_images, hold_states = observations(hold)
    t0 = time.perf_counter()
    z = encode(train_images)
    z_hold = encode(hold_images)
    t_encode = time.perf_counter() - t0

    t0 = time.perf_counter()
    lsr = LatentSpaceRoadmap.from_pair_encodings(
        z[:n],
        z[n:],
        np.asarray(train["action"]),
        np.asarray(train["move"]),
        min_cluster_size=int(cfg.roadmap.min_cluster_size),
        min_samples=cfg.roadmap.min_samples,
        inverse_action="swap",
        allow_single_cluster=bool(cfg.roadmap.get("allow_single_cluster", False)),
    )
    lsr.save(cell_dir / "roadmap.npz")
    t_roadmap = time.perf_counter() - t0

    t0 = time.perf_counter()
    ev = cfg.eval
    # A roadmap without nodes scores no path for every pair (roadmap_metrics says so).
    metrics = roadmap_metrics(
        lsr,
        train_states,
        z_hold,
        hold_states,
        n_pairs=int(ev.n_pairs),
        seed=int(ev.seed),
        execute=bool(ev.execute),
        silhouette_sample_size=ev.silhouette_sample_size,
    )
    t_metrics = time.perf_counter() - t0

    t0 = time.perf_counter()
    lsr.draw(
        cell_dir / "roadmap.png",
        point_labels=train_states,
        projection="pca",
        title=f"{title}: roadmap, {lsr.n_nodes} nodes, {lsr.n_edges} edges (colour: true state)",
    )
    rng = np.random.default_rng(int(ev.seed))
    pick = np.sort(
        rng.choice(z_hold.shape[0], min(int(ev.tsne_points), z_hold.shape[0]), replace=False)
    )
    fig = tsne_figure(
        z_hold[pick],
        hold_states[pick],
        f"{title}: t-SNE of {pick.size} holdout codes",
        int(ev.seed),
        int(ev.tsne_pca_dims),
        int(ev.tsne_iter),
    )
    fig.savefig(cell_dir / "tsne.png", dpi=110)
    t_plots = time.perf_counter() - t0
    metrics.update(
        latent_dim=float(z.shape[1]),
        time_encode_s=t_encode,
        time_roadmap_s=t_roadmap,
        time_metrics_s=t_metrics,
        time_plots_s=t_plots,
    )
    return metrics


def finished_cells(
    cfg: DictConfig,
    models: Sequence[str],
    datasets: Sequence[str],
    seeds: Sequence[int],
    cells_dir: Path,
) -> tuple[list[dict[str, Any]], list[str], dict[str, list[str]]]:
    """The selection's finished cells as they are, without running or checking any.

    For ``report_only=true``: a run still filling ``cells_dir`` (or one killed half-way) can be
    tabulated at any time. Unlike :func:`run_cell`, a cell made with other settings than
    ``cfg`` is not refused but kept and named, with what differs.

    Returns:
        ``(cells, missing, stale)``: the finished cells (status ``"reused"``), the names of
        the selected cells without ``metrics.json``, and ``{name: [differences]}`` for the
        finished cells whose settings differ from ``cfg``'s.
    """
    cells, missing, stale = [], [], {}
    for seed in seeds:
        for variant in datasets:
            for model in models:
                name = cell_name(model, variant, seed)
                done = cells_dir / name / "metrics.json"
                if not done.exists():
                    missing.append(name)
                    continue
                cell = json.loads(done.read_text())
                diff = _spec_diff(cell["spec"], cell_spec(cfg, model, variant, seed))
                if diff:
                    stale[name] = diff
                cell["status"] = "reused"
                cells.append(cell)
    return cells, missing, stale


def _stale_cell(name: str, cells_dir: Path, diff: Sequence[str]) -> ValueError:
    return ValueError(
        f"cell {name} in {cells_dir} was made with other settings ({'; '.join(diff)}). "
        "Use another run_name for these settings (in a -m sweep over a setting, one per point: "
        "e.g. 'run_name=pool${model.pixels.pool}', or the value in out_dir if out_dir is "
        "given), or delete that cell folder."
    )


def run_cell(
    cfg: DictConfig, model: str, variant: str, seed: int, data: Mapping[str, Any], cells_dir: Path
) -> dict[str, Any]:
    """One (model, dataset, seed) cell: reused when finished, otherwise trained and evaluated."""
    name = cell_name(model, variant, seed)
    cell_dir = cells_dir / name
    spec = cell_spec(cfg, model, variant, seed)
    done = cell_dir / "metrics.json"
    if done.exists():
        cell = json.loads(done.read_text())
        diff = _spec_diff(cell["spec"], spec)
        if diff:
            raise _stale_cell(name, cells_dir, diff)
        cell["status"] = "reused"
        return cell
    cell_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    kind = spec["config"]["kind"]
    if kind == "encoder":
        encoder = train_cell(cfg, model, variant, seed, cell_dir, spec)
        encode = lambda images: encode_images(encoder, images, cfg.device)  # noqa: E731
    else:
        encode = fit_baseline(spec["config"], observations(data["train"])[0], seed)
    t_train = time.perf_counter() - t0
    title = f"{model} on {variant}, seed {seed}"
    from threadpoolctl import threadpool_limits

    # Capped OpenMP/BLAS threads: on a busy machine scikit-learn's t-SNE ran 20x slower with
    # the default pool (spinning threads) than with one.
    with threadpool_limits(limits=cfg.eval.threads):
        metrics = evaluate_cell(cfg, encode, data, cell_dir, title, seed)
    metrics["time_train_s"] = t_train
    metrics["time_cell_s"] = time.perf_counter() - t0
    train_summary = cell_dir / "train_summary.json"
    cell = {
        "name": name,
        "spec": spec,
        "metrics": metrics,
        "train": json.loads(train_summary.read_text()) if train_summary.exists() else None,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "code": code_version(),
    }
    tmp = done.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(cell, indent=2, default=str))
    os.replace(tmp, done)  # metrics.json appears only when the cell is complete
    cell["status"] = "ran"
    return cell


# ============================================================================ 5. report
def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan")


def summarise(cells: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Table rows from finished cells: per (model, dataset), each metric's mean and spread.

    Spread = the sample standard deviation over seeds (NaN for a single seed). Each row also
    carries the write-up's numbers where it has them (``writeup``: None otherwise).

    Example:
        >>> cells = [{"spec": {"model": "vae_a", "dataset": "D_f", "seed": s},
        ...           "metrics": {"n_clusters": c, "paths_all_pct": p}}
        ...          for s, c, p in ((0, 12.0, 100.0), (1, 13.0, 90.0))]
        >>> row = summarise(cells)[0]
        >>> row["seeds"], row["mean"]["n_clusters"], round(row["std"]["paths_all_pct"], 3)
        ([0, 1], 12.5, 7.071)
        >>> row["writeup"]["paths_all_pct"]
        100.0
    """
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for cell in cells:
        key = (cell["spec"]["model"], cell["spec"]["dataset"])
        groups.setdefault(key, []).append(cell)
    rank_m = {m: i for i, m in enumerate(MODEL_ORDER)}
    rank_d = {d: i for i, d in enumerate(DATASETS)}
    rows = []
    for (model, variant), group in sorted(
        groups.items(), key=lambda kv: (rank_d.get(kv[0][1], 9), rank_m.get(kv[0][0], 9))
    ):
        keys = sorted({k for c in group for k in c["metrics"]})
        mean, std = {}, {}
        for k in keys:
            mean[k], std[k] = _mean_std([c["metrics"].get(k) for c in group])
        paper = WRITEUP.get((model, variant))
        rows.append(
            {
                "model": model,
                "dataset": variant,
                "seeds": sorted(int(c["spec"]["seed"]) for c in group),
                "mean": mean,
                "std": std,
                "writeup": None
                if paper is None
                else dict(zip((k for k, _, _ in TABLE_COLUMNS[:6]), paper, strict=True)),
            }
        )
    return rows


def _fmt(mean: float, std: float, decimals: int) -> str:
    if mean is None or not math.isfinite(mean):
        return "-"
    text = f"{mean:.{decimals}f}"
    return text if std is None or not math.isfinite(std) else f"{text} ± {std:.{decimals}f}"


def format_table(rows: Sequence[Mapping[str, Any]], columns=TABLE_COLUMNS, writeup=True) -> str:
    """A markdown table of :func:`summarise` rows (mean ± spread), with the write-up's row.

    Example:
        >>> rows = summarise([{"spec": {"model": "pca", "dataset": "D_m", "seed": 0},
        ...                    "metrics": {"n_clusters": 30.0}}])
        >>> print(format_table(rows, columns=TABLE_COLUMNS[:1]))
        | model | dataset | seeds | clusters |
        |---|---|---|---|
        | pca | D_m | 0 | 30.0 |
    """
    head = ["model", "dataset", "seeds", *(h for _, h, _ in columns)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [_fmt(r["mean"].get(k), r["std"].get(k), d) for k, _, d in columns]
        seeds = ",".join(str(s) for s in r["seeds"])
        lines.append(f"| {r['model']} | {r['dataset']} | {seeds} | " + " | ".join(cells) + " |")
        if writeup and r.get("writeup"):
            paper = [f"{r['writeup'][k]:g}" if k in r["writeup"] else "" for k, _, _ in columns]
            lines.append(
                f"| *write-up {WRITEUP_NAMES[r['model']]}* | {r['dataset']} | 1 | "
                + " | ".join(paper)
                + " |"
            )
    return "\n".join(lines)


def _cell_values(cells: Sequence[Mapping[str, Any]], key: str) -> list[Any]:
    """The distinct values of ``key`` (``data.size``) in the cells' recorded specs, in order."""
    out: list[Any] = []
    for cell in cells:
        value: Any = cell.get("spec", {})
        for part in key.split("."):
            value = value.get(part) if isinstance(value, Mapping) else None
        if value is not None and value not in out:
            out.append(value)
    return out


def _cells_setting(cells: Sequence[Mapping[str, Any]], key: str, default: Any) -> str:
    """``key``'s value in the cells' specs, for the report: ``"200"``, ``"150 or 200 (the
    tabulated cells differ)"``, or ``default`` where no cell records it.

    Example:
        >>> cells = [{"spec": {"eval": {"n_pairs": n}}} for n in (200, 200, 150)]
        >>> _cells_setting(cells, "eval.n_pairs", 1), _cells_setting(cells[:2], "eval.n_pairs", 1)
        ('200 or 150 (the tabulated cells differ)', '200')
    """
    values = _cell_values(cells, key) or [default]
    if len(values) == 1:
        return str(values[0])
    return f"{' or '.join(map(str, values))} (the tabulated cells differ)"


def stage_report(
    cfg: DictConfig,
    run_dir: Path,
    logger: RunLogger,
    cells: list[dict],
    t_total: float,
    missing: Sequence[str] = (),
    stale: Mapping[str, Sequence[str]] | None = None,
) -> Path:
    """report.md and summary.json in the run folder (the wandb summary too).

    ``missing`` / ``stale`` (from :func:`finished_cells`, ``report_only=true``): the selected
    cells not finished yet, and the finished ones made with other settings, named in the
    report so a partial table says what it stands on.
    """
    stale = dict(stale or {})
    rows = summarise(cells)
    ran = [c["name"] for c in cells if c.get("status") == "ran"]
    summary = {
        "run_name": cfg.run_name,
        "cells_dir": str(Path(cfg.out_dir) / "cells"),
        "table": rows,
        "cells": {c["name"]: c["metrics"] for c in cells},
        "ran": ran,
        "reused": [c["name"] for c in cells if c.get("status") == "reused"],
        "missing": list(missing),
        "stale": stale,
        "time_s": t_total,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "code": code_version(),
    }
    logger.log_summary({k: v for k, v in summary.items() if k != "cells"})
    write_summary(run_dir, summary)

    # The settings the tabulated cells were made with (report_only tabulates cells of other
    # settings than cfg's: audit 22's header said 150 pairs over cells of 200).
    def made(key: str) -> str:
        return _cells_setting(cells, key, OmegaConf.select(cfg, key))

    execute = {bool(v) for v in _cell_values(cells, "eval.execute")}
    executed = {
        frozenset({True}): "every path also executed in BoxStacking",
        frozenset({False}): "paths not executed in BoxStacking (eval.execute=false)",
    }.get(frozenset(execute), "paths executed in BoxStacking in some cells only")
    lines = [
        f"# Latent Space Roadmap on box stacking: {cfg.run_name}",
        "",
        f"Datasets: {made('data.size')} training and {made('data.holdout_size')} holdout pairs "
        f"per dataset, {made('data.image_size')} px, data seed {made('data.seed')}. Roadmap: "
        f"HDBSCAN min cluster size {made('roadmap.min_cluster_size')}. Path scores over "
        f"{made('eval.n_pairs')} holdout (start, goal) pairs (seed {made('eval.seed')}); "
        f"{executed}. (The settings the tabulated cells were made with.)",
        "Mean ± sample standard deviation over the seeds listed; the write-up's row below ours.",
        "exec all / any %: pairs whose every / some planned path, run in the env from the start "
        "state, ends in the goal state exactly; no legal move %: executed hops that map to no "
        "legal move (no action on the edge, or illegal in the state reached).",
        "",
        format_table(rows),
        "",
        "## More cluster and path figures",
        "",
        format_table(rows, EXTRA_COLUMNS, writeup=False),
        "",
        f"Cells ran this time: {len(ran)} of {len(cells)}; total time {t_total:.0f} s; "
        f"the cells' own wall time: {sum(c['metrics'].get('time_cell_s', 0.0) for c in cells):.0f} s. "
        f"Per cell: {summary['cells_dir']}/<model>-<dataset>-seed<seed>/ "
        "(metrics.json, roadmap.png, tsne.png, roadmap.npz, train/).",
    ]
    if missing:
        lines += [
            "",
            f"Not finished ({len(missing)}, left out of the table): {', '.join(missing)}.",
        ]
    if stale:
        lines += ["", f"Made with other settings than this config ({len(stale)}, in the table):"]
        lines += [f"- {name}: {'; '.join(diff)}" for name, diff in stale.items()]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def start_run_records(run_dir: Path, run_name: str) -> None:
    """Clear the records an earlier run left in ``run_dir``, before this run writes its own.

    A run (or ``report_only``) logs every cell of its selection from step 0, reused cells
    included, and writes ``summary.json`` and ``report.md``: the folder's records are one
    table of the cells, rebuilt whole by every run. So the earlier run's go first: both
    summaries, the scalars in ``csv/`` and ``tb/`` of the run and of its ``-report``, the PNGs
    in ``media/``, and the wandb run ids (a new wandb run: the old one dropped steps that went
    back). Audit 20: a rerun appended its rows to the earlier run's at the same steps
    (``seed.csv`` held ``0,0.0`` and ``0,1.0``), a plain rerun doubled every CSV, and the
    CSVs no longer matched ``summary.json``; a killed rerun now leaves no summary, as a killed
    first run does. A rerun is not refused, as ``train_encoder``'s is
    (``refuse_run_over_run``): what lasts here, the cells under ``<out_dir>/cells``, is
    reused after a settings check (stale cells are refused before this is called).
    """
    for exp_name in (f"lsr_box_stacking-{run_name}", f"lsr_box_stacking-{run_name}-report"):
        RunLogger.clear_logs(run_dir, exp_name)
    if (run_dir / "media").is_dir():
        shutil.rmtree(run_dir / "media")
    for name in ("summary.json", "report.md"):
        (run_dir / name).unlink(missing_ok=True)


def _log_cell(logger: RunLogger, cell: Mapping[str, Any], cells_dir: Path, step: int) -> None:
    # One wandb step per cell (wandb drops steps that go back), its scalars and PNGs together.
    spec = cell["spec"]
    prefix = f"lsr/{spec['model']}/{spec['dataset']}"
    scalars = {
        f"{prefix}/{k}": v
        for k, v in cell["metrics"].items()
        if isinstance(v, (int, float)) and math.isfinite(v)
    }
    scalars["lsr/seed"] = spec["seed"]
    logger.log_scalars(scalars, step=step)
    from matplotlib.image import imread

    for png in ("tsne", "roadmap"):
        path = cells_dir / cell["name"] / f"{png}.png"
        if path.exists():
            logger.log_image(f"{png}/{cell['name']}", imread(path), step=step)


# ============================================================================ the recipe
def run(cfg: DictConfig, run_dir: str | Path) -> dict:
    """The whole study on a composed config, writing into ``run_dir``; returns the summary."""
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        check_config(cfg)  # before the datasets are rendered
        models, datasets, seeds = selection(cfg)
        cells_dir = Path(cfg.out_dir) / "cells"
        if cfg.get("report_only", False):
            cells, missing, stale = finished_cells(cfg, models, datasets, seeds, cells_dir)
            if not cells:
                raise FileNotFoundError(
                    f"report_only=true: no finished cell (metrics.json) of this selection in "
                    f"{cells_dir}."
                )
        else:
            # A finished cell made with other settings is refused before anything is rendered
            # or cleared (run_cell refuses it too, but only when its turn came).
            for name, diff in finished_cells(cfg, models, datasets, seeds, cells_dir)[2].items():
                raise _stale_cell(name, cells_dir, diff)
    except Exception as err:
        # Hydra rewrote .hydra/*.yaml with this refused config before the call started, while
        # the folder's summary.json, report.md and cells stay the accepted run's (audit 22).
        if restore_hydra_files(run_dir):
            err.add_note("Nothing of the run was changed: its .hydra/*.yaml were put back.")
        elif (run_dir / ".hydra").is_dir() and (run_dir / "summary.json").is_file():
            err.add_note(
                "Nothing of the run was changed except .hydra/*.yaml, which Hydra rewrote with "
                "this refused config (the folder's accepted run kept no copy of them)."
            )
        raise
    keep_hydra_files(run_dir)  # what a later refused call into the folder puts back
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    if cfg.get("report_only", False):
        return report_only(cfg, run_dir, cells, missing, stale, t0)
    start_run_records(run_dir, str(cfg.run_name))

    data = stage_data(cfg, datasets)  # 1. data

    logger = RunLogger(
        run_dir,
        f"lsr_box_stacking-{cfg.run_name}",
        backends=list(cfg.logger.backends),
        project=cfg.logger.project,
        mode=cfg.logger.mode,
        group=cfg.logger.group,
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    plan = [(s, v, m) for s in seeds for v in datasets for m in models]
    cells = []
    bar = tqdm(plan, desc="cells", disable=not cfg.progress, dynamic_ncols=True)
    try:
        for index, (seed, variant, model) in enumerate(bar):  # 2-4. models, roadmap, metrics
            bar.set_postfix_str(cell_name(model, variant, seed))
            cell = run_cell(cfg, model, variant, seed, data[variant], cells_dir)
            cells.append(cell)
            _log_cell(logger, cell, cells_dir, step=index)
            m = cell["metrics"]
            tqdm.write(
                f"[{cell['status']}] {cell['name']}: {m['n_clusters']:.0f} clusters, "
                f"{m['n_edges']:.0f} edges, edge corr. {m['edge_correctness']:.2f}, "
                f"% all {m['paths_all_pct']:.1f}, % any {m['paths_any_pct']:.1f}, "
                f"exec all {m.get('exec_all_pct', float('nan')):.1f} "
                f"({m['time_cell_s']:.0f} s)"
            )
        report = stage_report(cfg, run_dir, logger, cells, time.perf_counter() - t0)  # 5.
    finally:
        bar.close()
        logger.finish()
    print(f"[report] {report}\n[report] summary: {run_dir / 'summary.json'}")
    return json.loads((run_dir / "summary.json").read_text())


def report_only(
    cfg: DictConfig,
    run_dir: Path,
    cells: list[dict],
    missing: Sequence[str],
    stale: Mapping[str, Sequence[str]],
    t0: float,
) -> dict:
    """Stage 5 alone over the cells finished so far (:func:`finished_cells`, at least one):
    nothing rendered, trained or checked."""
    start_run_records(run_dir, str(cfg.run_name))
    logger = RunLogger(
        run_dir,
        f"lsr_box_stacking-{cfg.run_name}-report",
        backends=list(cfg.logger.backends),
        project=cfg.logger.project,
        mode=cfg.logger.mode,
        group=cfg.logger.group,
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    try:
        report = stage_report(
            cfg, run_dir, logger, cells, time.perf_counter() - t0, missing=missing, stale=stale
        )
    finally:
        logger.finish()
    print(
        f"[report] {len(cells)} finished cells, {len(missing)} not finished, "
        f"{len(stale)} with other settings\n[report] {report}"
    )
    return json.loads((run_dir / "summary.json").read_text())


@hydra.main(config_path="configs/lsr_box_stacking", config_name="config", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
