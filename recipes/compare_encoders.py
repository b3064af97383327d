"""Compare saved encoders on one frame dataset: what each latent keeps, and how far they moved.

For every encoder (``name=path`` to an ``encoder.pt`` written by ``save_encoder``, e.g. the
pre-trained VAE and the ``encoder_finetuned.pt`` of ``recipes/ppo_vae.py encoder=finetune``
runs), on the same frames:

- ``mse``: reconstruction error of the mean latent through the saved decoder (if any);
- ``r2_state`` / ``r2_objects``: test-set R^2 of a linear probe from the latent mean to the
  dataset's ground truth (KukaGrasp: end-effector xyz + angle; the objects' xyz), the
  median over the ground truth's dimensions;
- KukaGrasp, the grasp targets of :func:`~trl_staterep.eval.representation.grasp_targets`
  (mean test R^2 over each target's dimensions): ``r2_ee_xy``, ``r2_gripper_height``,
  ``r2_nearest_object`` (the nearest object's xy relative to the gripper) and
  ``r2_under_gripper`` (the 0/1 "an object lies under the gripper"; ``under_rate`` is its
  base rate among the frames);
- against the reference encoder (``--reference``): ``r2_from_reference``, how well a linear
  map of the reference latent predicts this latent (1: the same information, linearly
  re-coded), and ``shift``, the mean distance between the two latents of a frame in units of
  the reference latent's per-dimension standard deviation.

    python recipes/compare_encoders.py --frames datasets/ppo_vae_frames/<dataset> \\
        --encoders vae=runs/ppo_vae/results-vae/encoder/encoder.pt \\
                   ft0=runs/ppo_vae/results-finetune-s0/encoder/encoder_finetuned.pt \\
        --reference vae --out results/compare.json

The encoder screen (issue 15): ``--train candidates.yaml`` first trains each candidate VAE
(resumably, in ``--runs/<name>``; a finished one is reused) on the frames of the episodes
that ``--holdout`` leaves, then probes every candidate on the held-out episodes' frames and
draws a reconstruction grid of them per candidate (``--figures``). Several ``--frames``
datasets are pooled (each split by its own episodes).

    python recipes/compare_encoders.py --frames datasets/enc/<scripted> datasets/enc/<random> \\
        --train results/ppo_vae_encoders_candidates.yaml --holdout 0.2 \\
        --runs runs/compare_encoders --figures results/ppo_vae_encoders --out results/x.json

With ``--holdout`` the probes' own train/test split keeps whole episodes apart too (frames
of one episode share the object layout). ``--grid NAME`` makes write-up 001's latent x beta
grid of candidate ``NAME``'s recipe the candidates (``--latents``, ``--betas``,
``--grid-epochs``; ``--only grid_lat10_beta0.1 ...`` trains cell by cell) and ``--heatmap``
draws the probes' R^2 beside figure 8's rewards. ``--nonlinear knn mlp`` adds, beside each
linear grasp probe, a kNN / MLP probe on the same test episodes
(:func:`~trl_staterep.eval.representation.nonlinear_probe_r2`; columns ``r2_*_knn``,
``r2_*_mlp``): does a latent hold a target in a form the linear probe misses?
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tensordict import TensorDict
from tqdm.auto import tqdm

from trl_staterep.eval import linear_probe_r2
from trl_staterep.eval.representation import grasp_targets, nonlinear_probe_r2
from trl_staterep.loggers import json_safe
from trl_staterep.modules import build_decoder, build_encoder, load_decoder, load_encoder
from trl_staterep.rl.frames import open_complete_dataset
from trl_staterep.training.visuals import reconstruct
from trl_staterep.transforms.image import to_float_chw

#: The probes of the grasp targets: row label -> grasp_targets key.
GRASP_PROBES = {
    "r2_ee_xy": "ee_xy",
    "r2_gripper_height": "gripper_height",
    "r2_nearest_object": "nearest_object_xy",
    "r2_under_gripper": "object_under_gripper",
}
#: What a candidate may set, with the screen's defaults (``defaults:`` in the file overrides).
CANDIDATE_DEFAULTS = {"epochs": 5, "batch_size": 64, "lr": 1e-3, "seed": 0}
#: The optional ``stop:`` mapping of a candidate: ``epochs`` is then a ceiling, and training
#: ends after the first epoch at which the loss has plateaued or the time budget is spent.
STOP_KEYS = {"plateau", "patience", "budget_s"}


def parse_named(items: list[str]) -> dict[str, Path]:
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--encoders takes name=path pairs, got {item!r}")
        if name in out:  # the second used to replace the first without a word
            raise SystemExit(f"--encoders: the name {name!r} is given twice")
        out[name] = Path(path)
    return out


@torch.no_grad()
def encode_all(
    encoder, decoder, pixels: torch.Tensor, batch: int = 256, object_ids: torch.Tensor | None = None
):
    """Latent means of uint8 HWC ``pixels``, (with a decoder) the mean reconstruction MSE and,
    with ``object_ids`` (uint8 ``[N, H, W]``, 0: no object), the MSE over the object pixels
    only (else None): how well the decoder draws the objects, apart from tray and arm."""
    latents, err, obj_err, obj_n = [], 0.0, 0.0, 0
    ids = [None] * len(pixels.split(batch)) if object_ids is None else object_ids.split(batch)
    chunks = tqdm(pixels.split(batch), desc="encode", leave=False)
    for chunk, id_chunk in zip(chunks, ids, strict=True):
        x = to_float_chw(chunk)
        latents.append(encoder(x))
        if decoder is not None:
            sq = (reconstruct(encoder, decoder, x) - x) ** 2
            err += float(sq.mean()) * len(x)
            if id_chunk is not None:
                m = (id_chunk != 0).unsqueeze(1).expand_as(sq)
                obj_err += float(sq[m].sum())
                obj_n += int(m.sum())
    mse = err / len(pixels) if decoder is not None else None
    mse_objects = obj_err / obj_n if obj_n else None
    return torch.cat(latents).numpy(), mse, mse_objects


def split_episodes(td: TensorDict, holdout: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Row indices ``(train, held_out)``: the held-out rows are those of the last ``holdout``
    share of the episodes (all rows are both when ``holdout`` is 0, the probe-only use)."""
    rows = torch.arange(td.batch_size[0])
    if holdout == 0:
        return rows, rows
    if "episode" not in td.keys():
        raise SystemExit("--holdout needs a dataset with an 'episode' entry (collect_frames')")
    episode = td["episode"].reshape(-1)
    episodes = torch.unique(episode)
    n_out = max(1, int(round(holdout * len(episodes))))
    if n_out >= len(episodes):
        raise SystemExit(f"--holdout {holdout} leaves no training episode of {len(episodes)}")
    if n_out < 2:
        # the probes split the held-out frames by episode again (train / test episodes)
        raise SystemExit(
            f"--holdout {holdout} holds out {n_out} of {len(episodes)} episodes; the probes "
            "need at least 2 held-out episodes: raise --holdout or collect more episodes"
        )
    cut = episodes[-n_out]
    return rows[episode < cut], rows[episode >= cut]


def load_frames(paths: list[Path], holdout: float) -> tuple[TensorDict, TensorDict]:
    """``(train, held_out)`` frames pooled over the datasets (pixels + ground truth)."""
    parts: dict[str, list[TensorDict]] = {"train": [], "test": []}
    keys = None
    offset = 0  # episode ids made unique over the pooled datasets (the probe's groups)
    for path in paths:
        data = open_complete_dataset(path)
        if data is None:
            raise SystemExit(f"{path}: no complete frame dataset there")
        td = data.data[: len(data)].to_tensordict()
        if "pixels" not in td.keys():
            raise SystemExit(
                f"{path}: no 'pixels' entry (uint8 [N, H, W, C] frames, as collect_frames "
                f"writes them); the dataset holds {sorted(map(str, td.keys()))}"
            )
        own = [
            k
            for k in ("pixels", "state", "object_positions", "episode", "object_ids")
            if k in td.keys()
        ]
        missing = [k for k in ("state", "object_positions") if k not in own]
        if missing:
            print(f"[frames] {path}: no {missing}: those probe targets are left out", flush=True)
        if keys is not None and set(keys) - set(own):
            print(
                f"[frames] {path} lacks {sorted(set(keys) - set(own))} that the datasets "
                "before it have: pooled, those targets are left out for all",
                flush=True,
            )
        keys = own if keys is None else [k for k in keys if k in own]
        if "episode" in td.keys():
            td["episode"] = td["episode"] + offset
            offset = int(td["episode"].max()) + 1
        tr, te = split_episodes(td, holdout)
        parts["train"].append(td[tr])
        parts["test"].append(td[te])
    out = []
    for name in ("train", "test"):
        tds = [t.select(*keys) for t in parts[name]]
        out.append(torch.cat(tds, 0))
    return out[0], out[1]


def probe_rows(
    z: np.ndarray,
    truth: dict[str, np.ndarray],
    grasp: dict | None,
    groups: np.ndarray | None = None,
    probe: str = "linear",
) -> dict:
    """Every probe's test R^2 for the latents ``z`` of the probe frames (split by ``groups``,
    the frames' episodes, when given: the probe then never sees a test frame's layout).

    ``probe``: ``"linear"`` (the closed-form ridge probe, the screen's yardstick) or a kind of
    :func:`~trl_staterep.eval.representation.nonlinear_probe_r2` (``"knn"``, ``"mlp"``), whose
    labels get a ``_knn`` / ``_mlp`` suffix. The nonlinear probes read the grasp targets only.
    """

    def fit(x: np.ndarray, y: np.ndarray, g: np.ndarray | None) -> dict:
        if probe == "linear":
            return linear_probe_r2(x, y, groups=g)
        return nonlinear_probe_r2(x, y, kind=probe, groups=g)

    sfx = "" if probe == "linear" else f"_{probe}"
    row: dict[str, Any] = {}
    for key, label in (("state", "r2_state"), ("object_positions", "r2_objects")):
        if key in truth and probe == "linear":
            # The median over dimensions: an object coordinate that hardly varies
            # among the test frames gives a large negative R^2 that swamps a mean.
            r2 = fit(z, truth[key], groups)["r2_per_dim"]
            row[label] = float(np.nanmedian(r2))
    if grasp is not None:
        for label, key in GRASP_PROBES.items():
            y = grasp[key].reshape(len(z), -1)
            ok = np.isfinite(y).all(1)  # frames whose objects all fell have no nearest one
            g = None if groups is None else groups[ok]
            row[label + sfx] = float(fit(z[ok], y[ok], g)["r2"])
        if probe == "linear":
            row["under_rate"] = float(grasp["object_under_gripper"].mean())
    return row


def load_candidates(path: Path) -> dict[str, dict]:
    """Candidates ``{name: {encoder, loss, epochs, batch_size, lr, seed}}`` from a YAML file."""
    spec = yaml.safe_load(path.read_text())
    if not isinstance(spec, dict) or not isinstance(spec.get("candidates"), dict):
        raise SystemExit(f"{path}: expected a mapping with 'candidates: {{name: {{...}}}}'")
    defaults = {**CANDIDATE_DEFAULTS, **(spec.get("defaults") or {})}
    out = {}
    for name, cand in spec["candidates"].items():
        cand = {**defaults, **(cand or {})}
        unknown = set(cand) - {"encoder", "loss", "stop", *CANDIDATE_DEFAULTS}
        if unknown or not isinstance(cand.get("encoder"), dict):
            raise SystemExit(
                f"{path}: candidate {name!r} needs an 'encoder' mapping and may set 'loss', "
                f"'stop', {sorted(CANDIDATE_DEFAULTS)}; got unknown keys {sorted(unknown)}"
            )
        if "stop" in cand:
            check_stop(cand["stop"], f"{path}: candidate {name!r}")
        out[str(name)] = cand
    return out


def check_candidates(cands: dict[str, dict], frames: torch.Tensor, where: str) -> None:
    """Refuse, before the first candidate trains, what :func:`train_candidate` would refuse
    only when it reaches that candidate (perhaps hours into a grid): sizes, the optimiser's
    ``lr``, the encoder config against these ``frames``, the loss options."""
    from trl_staterep.training import (
        FrameData,
        check_optimizer,
        encoder_config,
        make_loss,
    )
    from trl_staterep.validation import check_int

    probe = FrameData(
        TensorDict({"pixels": frames[:2]}, [min(2, len(frames))]),
        key="pixels",
        batch_size=1,
        seed=0,
        state_key=None,
    )
    fields = probe.input_fields()
    for name, cand in cands.items():
        try:
            check_int("epochs", cand["epochs"], 1)
            check_int("batch_size", cand["batch_size"], 1)
            check_int("seed", cand["seed"])
            check_optimizer({"name": "adam", "lr": cand["lr"]}, {"lr": "lr"})
            encoder_config({**cand["encoder"], "stochastic": True}, fields)
            # The loss options on a tiny encoder of these frames: they do not depend on its size.
            tiny = {"family": "conv", "latent_dim": 2, "width": 2, "stochastic": True}
            tiny = encoder_config(tiny, fields)
            loss = {"loss": "vae", **(cand.get("loss") or {})}
            make_loss(loss, build_encoder(tiny), build_decoder(tiny))
        except (TypeError, ValueError) as err:
            raise SystemExit(f"{where}: candidate {name!r}: {err}") from None


def check_stop(stop: Any, where: str) -> None:
    """Validate a candidate's ``stop:`` mapping (see :data:`STOP_KEYS`)."""
    if not isinstance(stop, dict) or not stop or set(stop) - STOP_KEYS:
        raise SystemExit(
            f"{where}: 'stop' must be a mapping of {sorted(STOP_KEYS)} (plateau: a relative "
            f"loss drop, patience: epochs, budget_s: seconds), got {stop!r}"
        )
    for key in STOP_KEYS & set(stop):
        value = stop[key]
        bad = isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0
        if key == "patience" and not bad:
            bad = not float(value).is_integer()
        if bad:
            kind = "a positive integer" if key == "patience" else "a positive number"
            raise SystemExit(f"{where}: stop.{key} must be {kind}, got {value!r}")
    if "patience" in stop and "plateau" not in stop:
        raise SystemExit(f"{where}: stop.patience needs stop.plateau")


def should_stop(log: list[dict], stop: dict) -> str | None:
    """Why training stops after the last epoch of ``log`` (rows ``{"epoch", "loss",
    "train_s"}``, ``train_s`` cumulative), or None to go on.

    ``plateau``: the best loss of the last ``patience`` epochs (default 2) is less than
    ``plateau`` (relative) below the best loss before them. ``budget_s``: the cumulative
    training time has reached the budget.

    Example:
        >>> log = [{"epoch": e, "loss": l, "train_s": 10.0 * e}
        ...        for e, l in enumerate([100.0, 90.0, 89.9, 89.8], 1)]
        >>> should_stop(log, {"plateau": 0.01})
        'plateau: best of the last 2 epochs 89.8 vs 90 before (0.22 % < 1 %)'
        >>> should_stop(log[:3], {"plateau": 0.01}) is None  # 2 epochs back is the first
        True
        >>> should_stop(log, {"budget_s": 40})
        'budget: 40 s of training >= 40 s'
    """
    if not log:
        return None
    if "budget_s" in stop and log[-1]["train_s"] >= float(stop["budget_s"]):
        return f"budget: {log[-1]['train_s']:.0f} s of training >= {float(stop['budget_s']):g} s"
    if "plateau" in stop:
        patience = int(stop.get("patience", 2))
        if len(log) > patience + 1:  # the first epoch's loss is no baseline (it starts high)
            before = min(r["loss"] for r in log[:-patience])
            recent = min(r["loss"] for r in log[-patience:])
            drop = (before - recent) / abs(before)
            if drop < float(stop["plateau"]):
                return (
                    f"plateau: best of the last {patience} epochs {recent:.4g} vs "
                    f"{before:.4g} before ({100 * drop:.2f} % < {100 * float(stop['plateau']):g} %)"
                )
    return None


#: Write-up 001's latent x beta grid (figure 8).
GRID_LATENTS = (1, 2, 3, 4, 5, 7, 10, 25, 100, 1000)
GRID_BETAS = (0.1, 1.0, 10.0)


def grid_name(latent: int, beta: float) -> str:
    """The candidate name of one grid cell, e.g. ``grid_lat10_beta0.1``."""
    return f"grid_lat{latent}_beta{beta:g}"


def grid_candidates(
    base: dict, latents: list[int], betas: list[float], order: str = "informative"
) -> dict[str, dict]:
    """The grid's cells as candidates: ``base`` with ``latent_dim`` and ``beta`` replaced.

    ``order="informative"`` trains latent 10 first, then the ends and the middle of the
    latent axis, so a grid stopped early still spans it.
    """
    if order == "informative":
        rank = {v: i for i, v in enumerate((10, 2, 100, 25, 1000, 1, 5, 3, 4, 7))}
        latents = sorted(latents, key=lambda v: (rank.get(v, len(rank)), v))
    out = {}
    for latent in latents:
        for beta in betas:
            cand = json.loads(json.dumps(base))  # a deep copy
            cand["encoder"] = {**cand["encoder"], "latent_dim": int(latent)}
            cand["loss"] = {**(cand.get("loss") or {}), "beta": float(beta)}
            out[grid_name(latent, beta)] = cand
    return out


def grid_base(base: dict, epochs: int | None = None, budget_s: float | None = None) -> dict:
    """The grid's recipe: ``base`` with its ``epochs`` and its ``stop.budget_s`` (training
    seconds per cell) replaced where given; the other ``stop`` keys are kept.

    Example:
        >>> base = {"epochs": 100, "stop": {"plateau": 0.001, "budget_s": 1500}}
        >>> grid_base(base, epochs=4, budget_s=200)
        {'epochs': 4, 'stop': {'plateau': 0.001, 'budget_s': 200.0}}
        >>> grid_base(base) == base
        True
    """
    out = dict(base)
    if epochs is not None:
        if isinstance(epochs, bool) or int(epochs) != epochs or epochs < 1:
            raise SystemExit(f"--grid-epochs must be a positive integer, got {epochs!r}")
        out["epochs"] = int(epochs)
    if budget_s is not None:
        if isinstance(budget_s, bool) or not budget_s > 0:
            raise SystemExit(
                f"--grid-budget-s must be a positive number of seconds, got {budget_s!r}"
            )
        out["stop"] = {**(base.get("stop") or {}), "budget_s": float(budget_s)}
    return out


def writeup_figure8() -> dict[tuple[int, float], float]:
    """Write-up 001's figure-8 rewards, from ``recipes/summarise_sweep.py`` (one place)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "summarise_sweep", Path(__file__).with_name("summarise_sweep.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return dict(module.WRITEUP_001)


def grid_heatmap(rows: dict[str, dict], path: Path, metrics: tuple[str, ...]) -> Path:
    """Figure 8's reward grid beside one probe-R^2 heat map per metric (latent x beta)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = writeup_figure8()
    latents = sorted({k[0] for k in ref} | set(GRID_LATENTS))
    betas = list(GRID_BETAS)
    panels = [("write-up 001 fig. 8: PPO reward", lambda lat, b: ref.get((lat, b)), 0.6)]
    for m in metrics:
        panels.append(
            (f"probe {m[3:]} R^2", lambda lat, b, m=m: rows.get(grid_name(lat, b), {}).get(m), 1.0)
        )
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 5.2))
    for ax, (title, value, vmax) in zip(np.atleast_1d(axes), panels, strict=True):
        grid = np.full((len(latents), len(betas)), np.nan)
        for i, lat in enumerate(latents):
            for j, b in enumerate(betas):
                v = value(lat, b)
                grid[i, j] = np.nan if v is None else v
        im = ax.imshow(np.clip(grid, 0, None), cmap="viridis", vmin=0.0, vmax=vmax, aspect="auto")
        for i in range(len(latents)):
            for j in range(len(betas)):
                text = "-" if np.isnan(grid[i, j]) else f"{grid[i, j]:.2f}"
                ax.text(j, i, text, ha="center", va="center", fontsize=8, color="w")
        ax.set_xticks(range(len(betas)), [f"{b:g}" for b in betas])
        ax.set_yticks(range(len(latents)), [str(v) for v in latents])
        ax.set_xlabel("beta")
        ax.set_ylabel("latent dimension")
        ax.set_title(title, fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def frames_fingerprint(pixels: torch.Tensor) -> str:
    """A short hash of the frames' shape and of up to 256 evenly spaced frames."""
    import hashlib

    step = max(1, len(pixels) // 256)
    sample = pixels[::step].contiguous()
    digest = hashlib.sha256(str(tuple(pixels.shape)).encode())
    digest.update(sample.numpy().tobytes())
    return digest.hexdigest()[:16]


def train_candidate(
    name: str, cand: dict, frames: TensorDict | torch.Tensor, runs: Path
) -> tuple[Path, float]:
    """Train (or reuse) one candidate VAE on ``frames`` (uint8 HWC ``pixels``, or a TensorDict
    with them and the entry a ``loss.recon_mask_key`` reads); ``(encoder.pt, seconds)``."""
    from trl_staterep.training import FrameData, encoder_config, make_loss, train_encoder

    run_dir = runs / name
    done = run_dir / "screen.json"
    if isinstance(frames, torch.Tensor):
        frames = TensorDict({"pixels": frames}, [len(frames)])
    fingerprint = frames_fingerprint(frames["pixels"])
    if done.exists():
        info = json.loads(done.read_text())
        if info.get("candidate") != cand:
            raise SystemExit(
                f"{run_dir} was trained with another spec; delete it or rename {name!r}"
            )
        # A finished candidate is reused only on the frames it was trained on (older
        # screen.json files record the count only).
        same = (
            info.get("frames") == len(frames)
            and info.get("frames_fingerprint", fingerprint) == fingerprint
        )
        if not same:
            raise SystemExit(
                f"{run_dir} was trained on other frames ({info.get('frames')} frames, "
                f"fingerprint {info.get('frames_fingerprint')}; these: {len(frames)}, "
                f"{fingerprint}); delete it, or give another --runs folder"
            )
        print(f"[{name}] reusing {info['encoder_path']}")
        return Path(info["encoder_path"]), float(info["train_time_s"])
    mask_key = (cand.get("loss") or {}).get("recon_mask_key")
    if mask_key is not None and mask_key not in frames.keys():
        raise SystemExit(
            f"[{name}] loss.recon_mask_key {mask_key!r} is not in the frames (keys: "
            f"{sorted(frames.keys())}); collect them with env_kwargs={{'object_mask': True}} "
            "(tools/studies/ppo_vae_encoders/collect_s11.py)"
        )
    keep = ["pixels"] if mask_key is None else ["pixels", mask_key]
    torch.manual_seed(int(cand["seed"]))
    data = FrameData(
        frames.select(*keep),
        key="pixels",
        batch_size=int(cand["batch_size"]),
        seed=int(cand["seed"]),
        state_key=None,
    )
    # FrameData's batches hold its frame key only; the loss also reads the mask entry (a
    # uint8 [B, H, W] that FrameData's image conversion leaves as it is).
    data.keys = tuple(keep)
    enc_cfg = encoder_config({**cand["encoder"], "stochastic": True}, data.input_fields())
    encoder, decoder = build_encoder(enc_cfg), build_decoder(enc_cfg)
    loss = make_loss({"loss": "vae", **(cand.get("loss") or {})}, encoder, decoder)
    # The per-epoch log (kept over resumes: a resumed run drops the epochs it will redo).
    log_path = run_dir / "epochs.jsonl"
    log: list[dict] = []
    if log_path.exists():
        log = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    stop_spec = cand.get("stop") or {}
    stopped: dict[str, Any] = {}
    t0 = time.perf_counter()
    mark = [t0]

    def on_epoch_end(info: dict) -> bool:
        now = time.perf_counter()
        del log[info["epoch"] - 1 :]  # a resume redoes epochs past its checkpoint
        prev = log[-1]["train_s"] if log else 0.0
        log.append(
            {"epoch": info["epoch"], "loss": float(info["loss"]), "train_s": prev + now - mark[0]}
        )
        mark[0] = now
        log_path.write_text("".join(json.dumps(r) + "\n" for r in log))
        print(f"[{name}] epoch {info['epoch']} loss {info['loss']:.2f}", flush=True)
        why = should_stop(log, stop_spec) if stop_spec else None
        if why is not None:
            stopped["reason"] = why
            print(f"[{name}] stopping after epoch {info['epoch']}: {why}", flush=True)
        return why is not None

    result = train_encoder(
        loss,
        data,
        run_dir=run_dir,
        epochs=int(cand["epochs"]),
        optimizer={"name": "adam", "lr": float(cand["lr"])},
        resume=True,
        visuals=False,
        config={"candidate": cand, "frames": len(frames)},
        progress=False,
        on_epoch_end=on_epoch_end,
    )
    seconds = log[-1]["train_s"] if log else time.perf_counter() - t0
    info = {
        "candidate": cand,
        "encoder_path": str(result.encoder_path),
        "train_time_s": seconds,
        "frames": len(frames),
        "frames_fingerprint": fingerprint,
        **result.summary(),
        "stopped": stopped.get("reason"),
        "epoch_losses": [r["loss"] for r in log],
    }
    done.write_text(json.dumps(info, indent=2))
    return Path(result.encoder_path), seconds


@torch.no_grad()
def save_grid(encoder, decoder, pixels: torch.Tensor, path: Path, title: str) -> None:
    """Input frames above their mean-latent reconstructions, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from trl_staterep.training.visuals import reconstruction_figure

    x = to_float_chw(pixels)
    fig = reconstruction_figure(x, reconstruct(encoder, decoder, x), title=title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)


def probe_set(test_td: TensorDict, n: int, holdout: float) -> dict[str, Any]:
    """The probe frames and their ground truth: ``n`` evenly spaced frames of ``test_td``.

    Returns ``{"n", "pixels", "object_ids", "truth", "grasp", "groups", "grid_idx"}``:
    ``truth`` the dataset's ``state`` / ``object_positions`` rows, ``grasp`` the
    :func:`grasp_targets` (KukaGrasp rows, else None), ``groups`` the episodes (with
    ``holdout > 0``: the probes' own split keeps whole episodes apart, as frames of one
    episode share the object layout) and ``grid_idx`` the frames of the reconstruction grid.
    """
    idx = torch.linspace(0, len(test_td) - 1, min(n, len(test_td))).long()
    keys = test_td.keys()
    truth = {
        k: test_td[k][idx].reshape(len(idx), -1).float().numpy()
        for k in ("state", "object_positions")
        if k in keys
    }
    groups = test_td["episode"][idx].numpy() if holdout > 0 and "episode" in keys else None
    grasp = None
    if "state" in truth and "object_positions" in truth and truth["state"].shape[1] == 4:
        grasp = grasp_targets(truth["state"], truth["object_positions"])  # KukaGrasp rows
        # The grid: the probe frames with the gripper lowest (near the objects) and a spread.
        order = np.argsort(grasp["gripper_height"])
        grid_idx = torch.as_tensor(np.r_[order[:5], order[:: max(1, len(order) // 5)][:5]])
    else:
        grid_idx = torch.linspace(0, len(idx) - 1, min(10, len(idx))).long()
    return {
        "n": int(len(idx)),
        "pixels": test_td["pixels"][idx].clone(),
        "object_ids": test_td["object_ids"][idx].clone() if "object_ids" in keys else None,
        "truth": truth,
        "grasp": grasp,
        "groups": groups,
        "grid_idx": grid_idx,
    }


def probe_encoder(
    path: Path,
    probes: dict[str, Any],
    nonlinear: list[str] | tuple[str, ...] = (),
    figures: Path | None = None,
    name: str = "encoder",
) -> tuple[np.ndarray, dict]:
    """One encoder on a :func:`probe_set`: ``(latent means, row)``; the row holds ``mse``
    (and ``mse_objects``), the linear probes, the ``nonlinear`` ones (``r2_*_knn`` /
    ``r2_*_mlp``) and, with ``figures``, the reconstruction grid's path."""
    enc = load_encoder(path)
    try:
        dec = load_decoder(path).eval()
    except ValueError:
        dec = None
    z, mse, mse_objects = encode_all(enc, dec, probes["pixels"], object_ids=probes["object_ids"])
    truth, grasp, groups = probes["truth"], probes["grasp"], probes["groups"]
    row = {"path": str(path), "mse": mse, **probe_rows(z, truth, grasp, groups)}
    for kind in nonlinear:
        row.update(probe_rows(z, truth, grasp, groups, probe=kind))
    if mse_objects is not None:
        row["mse_objects"] = mse_objects
    if figures is not None and dec is not None:
        png = figures / f"{name}_reconstruction.png"
        save_grid(enc, dec, probes["pixels"][probes["grid_idx"]], png, name)
        row["grid"] = str(png)
    return z, row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", nargs="+", type=Path, required=True, help="frame dataset(s)")
    ap.add_argument("--encoders", nargs="*", default=[], help="name=path/to/encoder.pt")
    ap.add_argument("--reference", help="the encoder the others are compared to")
    ap.add_argument("--n", type=int, default=4000, help="probe frames used (evenly spaced)")
    ap.add_argument("--out", type=Path, help="write the figures as JSON")
    ap.add_argument("--train", type=Path, help="a YAML of candidate VAEs to train first")
    ap.add_argument("--only", nargs="+", help="train/probe only these candidates")
    ap.add_argument("--runs", type=Path, default=Path("runs/compare_encoders"))
    ap.add_argument(
        "--holdout",
        type=float,
        default=0.0,
        help="probe on the last share of each dataset's episodes, train on the rest",
    )
    ap.add_argument("--figures", type=Path, help="write a reconstruction grid per encoder here")
    ap.add_argument(
        "--grid",
        help="a candidate of --train: train write-up 001's latent x beta grid with its recipe",
    )
    ap.add_argument("--latents", nargs="+", type=int, default=list(GRID_LATENTS))
    ap.add_argument("--betas", nargs="+", type=float, default=list(GRID_BETAS))
    ap.add_argument("--grid-epochs", type=int, help="epochs per grid cell (default: the base's)")
    ap.add_argument(
        "--grid-budget-s",
        type=float,
        help="training seconds per grid cell (replaces the base's stop.budget_s; default: the base's)",
    )
    ap.add_argument("--heatmap", type=Path, help="--grid: the heat map PNG beside figure 8")
    ap.add_argument(
        "--nonlinear",
        nargs="*",
        default=[],
        choices=["knn", "mlp"],
        help="also probe the grasp targets with these nonlinear probes (columns r2_*_knn/_mlp)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    if not 0.0 <= args.holdout < 1.0:
        raise SystemExit(f"--holdout must be in [0, 1), got {args.holdout}")

    encoders = parse_named(args.encoders)
    if args.only and args.train is None:
        raise SystemExit(
            "--only picks among the candidates of --train; without --train, list only the "
            "encoders to probe in --encoders"
        )
    train_td, test_td = load_frames(args.frames, args.holdout)
    times: dict[str, float] = {}
    if args.train is not None:
        cands = load_candidates(args.train)
        if args.grid is not None:
            if args.grid not in cands:
                raise SystemExit(f"--grid {args.grid!r} is not a candidate of {args.train}")
            base = grid_base(cands[args.grid], args.grid_epochs, args.grid_budget_s)
            grid = grid_candidates(base, args.latents, args.betas)
            # With --grid the grid's cells are the candidates (and --only picks among them).
            cands = {**grid, **{k: v for k, v in cands.items() if k in (args.only or [])}}
        if args.only:
            missing = sorted(set(args.only) - set(cands))
            if missing:
                raise SystemExit(f"--only {missing}: not in {args.train} ({sorted(cands)})")
            cands = {k: v for k, v in cands.items() if k in args.only}
        check_candidates(cands, train_td["pixels"], str(args.train))
        known = set(encoders) | set(cands)
        if args.reference is not None and args.reference not in known:
            raise SystemExit(f"--reference {args.reference!r} is not one of {sorted(known)}")
        for name, cand in cands.items():
            print(f"[{name}] training on {len(train_td)} frames: {cand}", flush=True)
            encoders[name], times[name] = train_candidate(name, cand, train_td, args.runs)
    if not encoders:
        raise SystemExit("nothing to compare: give --encoders and/or --train")
    if args.reference is not None and args.reference not in encoders:
        raise SystemExit(f"--reference {args.reference!r} is not one of {sorted(encoders)}")

    probes = probe_set(test_td, args.n, args.holdout)
    latents, rows = {}, {}
    for name, path in encoders.items():
        latents[name], rows[name] = probe_encoder(
            path, probes, args.nonlinear, figures=args.figures, name=name
        )
        if name in times:
            rows[name]["train_time_s"] = times[name]
    if args.reference is not None:
        ref = latents[args.reference]
        sd = ref.std(0).clip(1e-8)
        for name, z in latents.items():
            rows[name]["r2_from_reference"] = linear_probe_r2(ref, z)["r2"]
            rows[name]["shift"] = float(np.linalg.norm((z - ref) / sd, axis=1).mean())

    cols = [
        "mse",
        "mse_objects",
        "r2_state",
        "r2_objects",
        *GRASP_PROBES,
        *(f"{c}_{k}" for k in args.nonlinear for c in GRASP_PROBES),
        "under_rate",
        "r2_from_reference",
        "shift",
        "train_time_s",
    ]
    cols = [c for c in cols if any(c in r for r in rows.values())]
    frames = " + ".join(map(str, args.frames))
    print(f"{probes['n']} probe frames of {frames} (train frames: {len(train_td)})")
    print("| encoder | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols))
    for name, r in rows.items():
        cells = ["-" if r.get(c) is None else f"{r[c]:.4f}" for c in cols]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.heatmap is not None:
        # (not named probes: that is the probe set, whose "n" --out writes below)
        targets = ("r2_gripper_height", "r2_ee_xy", "r2_nearest_object")
        print(f"wrote {grid_heatmap(rows, args.heatmap, targets)}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        result = {
            "frames": [str(p) for p in args.frames]
            if len(args.frames) > 1
            else str(args.frames[0]),
            "n": int(probes["n"]),
            "reference": args.reference,
            "holdout": args.holdout,
            "train_frames": int(len(train_td)),
            "encoders": rows,
        }
        # NaN (a constant target's R^2) as null: strict JSON parsers refuse NaN.
        args.out.write_text(json.dumps(json_safe(result), indent=2))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
