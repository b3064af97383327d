"""Session 12 (issue 15): the ceilings of the encoder screen. Is the information in the frames,
and is the linear probe the bottleneck?

On the screen's frames and probe set (``recipes/compare_encoders.py``: the last 20 % of each
dataset's episodes held out, 4,000 evenly spaced probe frames, the probe's own 80/20 split by
whole episodes), for each representation:

- ``linear``: the screen's ridge probe (the yardstick of every table);
- ``knn`` / ``mlp``: :func:`~trl_staterep.eval.representation.nonlinear_probe_r2` (grouped
  3-fold CV of k / alpha on the probe's training split, seed 0), same test episodes;
- ``linear_2x`` / ``knn_2x``: the same probes, with the same test episodes, fitted on the
  probe-training frames plus ``--extra`` (frames of other episodes, never trained on: a
  collection with another seed), about twice the probe-training frames.

Representations: raw-pixel PCA-10 / PCA-100 (fitted on the training frames), the VAEs of
``--encoders name=path``, and (``--supervised``) a **supervised ceiling**: the screen's
encoder architecture (conv, width 32, a linear 10-D code) plus a linear head, trained by MSE to
regress the standardised grasp targets (end-effector xy, gripper height, the nearest object's
relative xy, object under gripper) from the training frames, then probed like the others. Its
linear-probe R^2 bounds what any 10-D linear code of this architecture at 48 px reaches on this
data at this training length. The training is resumable (a checkpoint per epoch in ``--runs``).

    python tools/studies/ppo_vae_encoders/ceilings.py --frames <scripted> <random> \\
        --extra <scripted seed 50000> <random seed 50000> --supervised --epochs 20 \\
        --encoders s12_edges5_long=runs/compare_encoders_s12/s12_edges5_long/encoder.pt \\
        --out results/ppo_vae_encoders/s12/ceilings.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path

import numpy as np
import torch
from sklearn.decomposition import PCA
from torch import nn

from tests.helpers import load_script
from trl_staterep.eval.representation import grasp_targets, probe_split
from trl_staterep.modules import build_encoder, load_encoder
from trl_staterep.training import encoder_config
from trl_staterep.transforms.image import to_float_chw

m = load_script("recipes/compare_encoders.py", "ce")  # the screen's frame loading and probes

#: Supervised targets, in this order (grasp_targets keys and widths).
TARGETS = (
    ("ee_xy", 2),
    ("gripper_height", 1),
    ("nearest_object_xy", 2),
    ("object_under_gripper", 1),
)


class _FirstEpisodes:
    """A frame dataset seen through its first ``episodes`` episodes (rows are stored episode by
    episode, so they are a prefix): what ``load_frames`` reads as ``data.data[: len(data)]``."""

    def __init__(self, data, episodes: int, path):
        self.data = data.data
        episode = self.data["episode"][: len(data)].reshape(-1)
        if int(episode.max()) + 1 < episodes:
            raise SystemExit(
                f"--episodes {episodes}: {path} holds only {int(episode.max()) + 1} episodes"
            )
        self._len = int((episode < episodes).sum())

    def __len__(self) -> int:
        return self._len


@contextlib.contextmanager
def first_episodes(episodes: int | None):
    """While open, the screen's ``load_frames`` keeps only each dataset's first ``episodes``
    episodes (None: all), before its per-dataset episode split."""
    if episodes is None:
        yield
        return
    if episodes < 2:
        raise SystemExit(f"--episodes must be an integer >= 2 (got {episodes})")
    orig = m.open_complete_dataset

    def opener(path):
        data = orig(path)
        return None if data is None else _FirstEpisodes(data, episodes, path)

    m.open_complete_dataset = opener
    try:
        yield
    finally:
        m.open_complete_dataset = orig


def target_matrix(td) -> np.ndarray:
    """``[N, 6]`` grasp targets of a frame TensorDict (NaN where no object is left)."""
    n = len(td)
    g = grasp_targets(
        td["state"].reshape(n, -1).float().numpy(),
        td["object_positions"].reshape(n, -1).float().numpy(),
    )
    return np.concatenate([g[k].reshape(n, -1) for k, _ in TARGETS], 1)


@torch.no_grad()
def encode(encoder: nn.Module, pixels: torch.Tensor, batch: int = 256) -> np.ndarray:
    """Latent means of uint8 HWC ``pixels``."""
    encoder.eval()
    return torch.cat([encoder(to_float_chw(c)) for c in pixels.split(batch)]).numpy()


def train_supervised(train_td, run_dir: Path, epochs: int, latent: int, width: int, seed: int):
    """The supervised ceiling's encoder (resumable); ``(encoder, info)``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt = run_dir / "supervised.pt"
    torch.manual_seed(seed)
    cfg = encoder_config(
        {"family": "conv", "latent_dim": latent, "width": width, "stochastic": False},
        {"image_size": int(train_td["pixels"].shape[1]), "channels": 3},
    )
    enc = build_encoder(cfg)
    y = target_matrix(train_td)
    mu, sd = np.nanmean(y, 0), np.nanstd(y, 0)
    head = nn.Linear(latent, y.shape[1])
    opt = torch.optim.Adam([*enc.parameters(), *head.parameters()], lr=1e-3)
    log, start = [], 0
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        enc.load_state_dict(state["encoder"])
        head.load_state_dict(state["head"])
        opt.load_state_dict(state["opt"])
        log, start = state["log"], state["epoch"]
        print(f"[supervised] resuming after epoch {start}", flush=True)
    yt = torch.as_tensor((y - mu) / sd, dtype=torch.float32)
    ok = torch.isfinite(yt)
    yt = torch.nan_to_num(yt)
    pixels = train_td["pixels"]
    gen = torch.Generator().manual_seed(seed)
    for _ in range(start):  # the same batch order as an uninterrupted run
        torch.randperm(len(pixels), generator=gen)
    for epoch in range(start + 1, epochs + 1):
        t0 = time.perf_counter()
        enc.train()
        total, count = 0.0, 0
        for rows in torch.randperm(len(pixels), generator=gen).split(64):
            pred = head(enc(to_float_chw(pixels[rows])))
            w = ok[rows].float()
            loss = ((pred - yt[rows]) ** 2 * w).sum() / w.sum().clamp_min(1)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total, count = total + float(loss) * len(rows), count + len(rows)
        prev = log[-1]["train_s"] if log else 0.0
        log.append(
            {"epoch": epoch, "loss": total / count, "train_s": prev + time.perf_counter() - t0}
        )
        torch.save(
            {
                "encoder": enc.state_dict(),
                "head": head.state_dict(),
                "opt": opt.state_dict(),
                "log": log,
                "epoch": epoch,
            },
            ckpt,
        )
        print(
            f"[supervised] epoch {epoch} loss {total / count:.4f} ({log[-1]['train_s']:.0f} s)",
            flush=True,
        )
    info = {
        "epochs": epochs,
        "latent": latent,
        "width": width,
        "seed": seed,
        "log": log,
        "train_time_s": log[-1]["train_s"] if log else 0.0,
        "frames": len(pixels),
        "targets": [k for k, _ in TARGETS],
        "target_mean": mu.tolist(),
        "target_sd": sd.tolist(),
    }
    return enc, head, info


def fixed_split_r2(
    kind: str, z, y, tr, te, groups, z_extra=None, y_extra=None, g_extra=None
) -> float:
    """Mean R^2 on rows ``te`` of a probe fitted on rows ``tr`` (plus the extra rows): the
    linear probe is ``linear_probe_r2``'s ridge; kNN as ``nonlinear_probe_r2`` (k by 3-fold
    CV grouped by episode, distance-weighted, standardised inputs)."""
    z, y = np.asarray(z, np.float64), np.asarray(y, np.float64)
    ok = np.isfinite(y).all(1)
    tr, te = tr[ok[tr]], te[ok[te]]
    x_fit, y_fit, g_fit = z[tr], y[tr], groups[tr]
    if z_extra is not None:
        ok_e = np.isfinite(y_extra).all(1)
        x_fit = np.r_[x_fit, np.asarray(z_extra, np.float64)[ok_e]]
        y_fit = np.r_[y_fit, y_extra[ok_e]]
        g_fit = np.r_[g_fit, g_extra[ok_e] + groups.max() + 1]
    if kind == "linear":
        mu_z, mu_y = x_fit.mean(0), y_fit.mean(0)
        x = x_fit - mu_z
        gram = x.T @ x
        gram = gram + 1e-6 * max(float(np.diag(gram).mean()), 1e-12) * np.eye(len(gram))
        w = np.linalg.lstsq(gram, x.T @ (y_fit - mu_y), rcond=None)[0]
        pred = (z[te] - mu_z) @ w + mu_y
    else:
        from sklearn.model_selection import GridSearchCV, GroupKFold
        from sklearn.neighbors import KNeighborsRegressor

        mu, sd = x_fit.mean(0), x_fit.std(0)
        sd = np.where(sd > 1e-12, sd, 1.0)
        # the targets standardised as nonlinear_probe_r2 does (the CV score averages dims)
        mu_y, sd_y = y_fit.mean(0), np.where(y_fit.std(0) > 1e-12, y_fit.std(0), 1.0)
        search = GridSearchCV(
            KNeighborsRegressor(weights="distance"),
            {"n_neighbors": (5, 10, 20, 40)},
            cv=GroupKFold(3),
            scoring="r2",
        ).fit((x_fit - mu) / sd, (y_fit - mu_y) / sd_y, groups=g_fit)
        pred = search.predict((z[te] - mu) / sd).reshape(len(te), -1) * sd_y + mu_y
    ss_res = ((y[te] - pred) ** 2).sum(0)
    ss_tot = ((y[te] - y[te].mean(0)) ** 2).sum(0)
    return float(np.mean(1 - ss_res / ss_tot))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", nargs="+", type=Path, required=True)
    ap.add_argument("--extra", nargs="*", type=Path, default=[], help="probe-only frames (2x)")
    ap.add_argument("--encoders", nargs="*", default=[], help="name=path/to/encoder.pt")
    ap.add_argument("--pca", nargs="*", type=int, default=[10, 100])
    ap.add_argument("--supervised", action="store_true", help="train the supervised ceiling")
    ap.add_argument("--latent", type=int, default=10)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--runs", type=Path, default=Path("runs/ceilings_s12"))
    ap.add_argument("--nonlinear", nargs="*", default=["knn", "mlp"], choices=["knn", "mlp"])
    ap.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="keep only the first N episodes of each --frames dataset (before the split)",
    )
    ap.add_argument(
        "--extra-episodes",
        type=int,
        default=None,
        help="keep only the first N episodes of each --extra dataset",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)

    with first_episodes(args.episodes):
        train_td, test_td = m.load_frames(args.frames, 0.2)
    idx = torch.linspace(0, len(test_td) - 1, min(4000, len(test_td))).long()
    probe_td = test_td[idx]
    n = len(idx)
    truth = {k: probe_td[k].reshape(n, -1).float().numpy() for k in ("state", "object_positions")}
    grasp = grasp_targets(truth["state"], truth["object_positions"])
    groups = probe_td["episode"].numpy()
    y_probe = {k: grasp[k].reshape(n, -1) for k, _ in TARGETS}
    tr, te = (t.numpy() for t in probe_split(n, 0.8, 0, groups))
    extra_td = None
    if args.extra:
        with first_episodes(args.extra_episodes):
            extra_td = m.load_frames(args.extra, 0.0)[1]
        ye = target_matrix(extra_td)
        g_extra = extra_td["episode"].reshape(-1).numpy()
        y_extra, col = {}, 0
        for k, w in TARGETS:
            y_extra[k], col = ye[:, col : col + w], col + w
    print(
        f"train {len(train_td)} frames; probe {n} ({len(tr)} fit / {len(te)} test); "
        f"extra {0 if extra_td is None else len(extra_td)}",
        flush=True,
    )

    reps: dict[str, tuple] = {}  # name -> (z_probe, z_extra, info)
    x_tr = train_td["pixels"].reshape(len(train_td), -1).float().numpy() / 255
    for k in args.pca:
        t = time.time()
        pca = PCA(k, svd_solver="randomized", random_state=0).fit(x_tr)
        ze = None
        if extra_td is not None:
            ze = pca.transform(extra_td["pixels"].reshape(len(extra_td), -1).float().numpy() / 255)
        zp = pca.transform(probe_td["pixels"].reshape(n, -1).float().numpy() / 255)
        reps[f"pixels_pca{k}"] = (zp, ze, {"fit_s": time.time() - t})
    del x_tr
    for name, path in m.parse_named(args.encoders).items():
        enc = load_encoder(path)
        ze = None if extra_td is None else encode(enc, extra_td["pixels"])
        reps[name] = (encode(enc, probe_td["pixels"]), ze, {"path": str(path)})
    sup_name = f"supervised_conv{args.width}_lat{args.latent}"
    if args.supervised:
        enc, head, info = train_supervised(
            train_td, args.runs / sup_name, args.epochs, args.latent, args.width, seed=0
        )
        zp = encode(enc, probe_td["pixels"])
        with torch.no_grad():  # the head's own predictions on all probe frames (no refit)
            pred = head(torch.as_tensor(zp)).numpy() * np.array(info["target_sd"]) + np.array(
                info["target_mean"]
            )
        col, direct = 0, {}
        for k, w in TARGETS:
            y = y_probe[k]
            ok = np.isfinite(y).all(1)
            p = pred[:, col : col + w]
            col += w
            r2 = 1 - ((y[ok] - p[ok]) ** 2).sum(0) / ((y[ok] - y[ok].mean(0)) ** 2).sum(0)
            direct[f"r2_{k}_head"] = float(np.mean(r2))
        info["head_r2_all_probe_frames"] = direct
        ze = None if extra_td is None else encode(enc, extra_td["pixels"])
        reps[sup_name] = (zp, ze, info)

    out = {
        "train_frames": len(train_td),
        "probe_frames": n,
        "probe_fit": len(tr),
        "probe_test": len(te),
        "extra_frames": 0 if extra_td is None else len(extra_td),
        "rows": {},
    }
    for name, (zp, ze, info) in reps.items():
        t = time.time()
        row = {"linear": m.probe_rows(zp, truth, grasp, groups)}
        for kind in args.nonlinear:
            row[kind] = m.probe_rows(zp, truth, grasp, groups, probe=kind)
        for kind in ("linear", "knn"):
            for label, key in m.GRASP_PROBES.items():
                row.setdefault(f"{kind}_1x_fixed", {})[label] = fixed_split_r2(
                    kind, zp, y_probe[key], tr, te, groups
                )
                if ze is not None:
                    row.setdefault(f"{kind}_2x", {})[label] = fixed_split_r2(
                        kind, zp, y_probe[key], tr, te, groups, ze, y_extra[key], g_extra
                    )
        row["info"] = {k: v for k, v in info.items() if k != "log"}
        row["probe_s"] = time.time() - t
        out["rows"][name] = row
        print(
            name,
            json.dumps({k: v for k, v in row.items() if k != "info"}, default=float),
            flush=True,
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=2, default=float))
    if args.supervised:
        (args.out.parent / f"{sup_name}_train.json").write_text(
            json.dumps(info, indent=2, default=float)
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
