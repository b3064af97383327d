"""Summarise a ``recipes/ppo_vae.py`` Hydra multirun: write-up 001's figure-8 heat map + table.

Reads every ``summary.json`` under ``SWEEP_DIR`` (one per run), groups the latent runs by
``(latent_dim, beta)``, averages the evaluation success rate (KukaGrasp: the mean episode
reward) over seeds and writes, into ``SWEEP_DIR`` (or ``--out``):

- ``heatmap_<split>.png``: latent size (rows) x beta (columns), mean over seeds, annotated
  with the mean and the number of seeds;
- ``summary.md``: one row per (latent, beta) with the mean, a 95 % Student-t interval over
  seeds (a single seed gets its run's 95 % Wilson interval over episodes), the test-split
  mean and the write-up's single-seed figure; pixel-baseline runs (``encoder.mode=none``)
  get their own rows;
- ``summary.json``: the same figures;
- ``curves_train_success_rate.png``: the training success rate (csv logs) against frames,
  mean over seeds per group.

Usage::

    python recipes/summarise_sweep.py multirun/ppo_vae/2026-01-01_12-00-00
    python recipes/summarise_sweep.py SWEEP_DIR --split test --metric mean_reward
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from trl_staterep.rl.evaluation import t_interval

# Write-up 001, figure 8 (single seed, 100 episodes; read off the figure, about +-0.01).
WRITEUP_001 = {
    (1, 0.1): 0.39,
    (1, 1.0): 0.31,
    (1, 10.0): 0.41,
    (2, 0.1): 0.51,
    (2, 1.0): 0.51,
    (2, 10.0): 0.38,
    (3, 0.1): 0.44,
    (3, 1.0): 0.42,
    (3, 10.0): 0.47,
    (4, 0.1): 0.44,
    (4, 1.0): 0.35,
    (5, 0.1): 0.32,
    (5, 1.0): 0.37,
    (5, 10.0): 0.52,
    (7, 0.1): 0.44,
    (7, 10.0): 0.44,
    (10, 0.1): 0.54,
    (10, 1.0): 0.11,
    (10, 10.0): 0.01,
    (25, 0.1): 0.47,
    (25, 1.0): 0.02,
    (50, 0.1): 0.38,
    (50, 1.0): 0.00,
    (100, 0.1): 0.23,
    (100, 1.0): 0.00,
    (1000, 0.1): 0.35,
    (1000, 1.0): 0.00,
}
WRITEUP_001_BASELINE = 0.42


def load_runs(sweep_dir: Path) -> list[dict[str, Any]]:
    """Every run summary under ``sweep_dir`` (sorted by path)."""
    runs = []
    for path in sorted(sweep_dir.rglob("summary.json")):
        try:
            summary = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not valid JSON: {err}") from err
        if "config" not in summary or "eval" not in summary:
            continue  # e.g. a train_encoder summary: not a ppo_vae run
        summary["_path"] = str(path.parent)
        runs.append(summary)
    return runs


def run_value(
    summary: dict, split: str, metric: str
) -> tuple[float, tuple[float, float] | None] | None:
    """``(value, per-run CI)`` of one run, or None if the split was not evaluated."""
    ev = summary["eval"].get(split)
    if ev is None:
        return None
    if metric == "success_rate" and ev.get("success_rate") is not None:
        ci = ev.get("success_ci")
        return float(ev["success_rate"]), tuple(ci) if ci else None
    ci = ev.get("reward_ci")
    return float(ev["mean_reward"]), tuple(ci) if ci and not any(map(_isnan, ci)) else None


def _isnan(x: Any) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def aggregate(runs: list[dict], split: str, metric: str) -> list[dict[str, Any]]:
    """One row per (mode, pixel_policy, latent_dim, beta): mean over seeds and a 95 % CI."""
    groups: dict[tuple, list[tuple[float, Any, int]]] = defaultdict(list)
    tests: dict[tuple, list[float]] = defaultdict(list)
    for s in runs:
        c = s["config"]
        latent = c["mode"] != "none"
        key = (
            c["mode"],
            c.get("pixel_policy"),
            c["latent_dim"] if latent else None,
            float(c["beta"]) if latent else None,
        )
        v = run_value(s, split, metric)
        if v is not None:
            groups[key].append((v[0], v[1], int(c["seed"])))
        t = run_value(s, "test", metric) if split != "test" else None
        if t is not None:
            tests[key].append(t[0])
    rows = []
    for key, vals in groups.items():
        mode, pixel_policy, latent, beta = key
        xs = [v for v, _, _ in vals]
        if len(xs) > 1:
            ci = t_interval(xs)
        else:
            ci = vals[0][1] or (float("nan"), float("nan"))
        ref = WRITEUP_001.get((latent, beta)) if latent is not None else WRITEUP_001_BASELINE
        rows.append(
            {
                "mode": mode,
                "pixel_policy": pixel_policy,
                "latent_dim": latent,
                "beta": beta,
                "seeds": sorted(seed for _, _, seed in vals),
                "n": len(xs),
                "mean": float(np.mean(xs)),
                "ci": [float(ci[0]), float(ci[1])],
                "test_mean": float(np.mean(tests[key])) if tests.get(key) else None,
                "writeup_001": ref,
            }
        )
    rows.sort(
        key=lambda r: (r["latent_dim"] is not None, r["mode"], r["latent_dim"] or 0, r["beta"] or 0)
    )
    return rows


def heatmap(rows: list[dict], path: Path, title: str, mode: str = "frozen") -> Path | None:
    """Latent x beta heat map of the mean (figure 8 of write-up 001)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [r for r in rows if r["latent_dim"] is not None and r["mode"] == mode]
    if not cells:
        return None
    latents = sorted({r["latent_dim"] for r in cells})
    betas = sorted({r["beta"] for r in cells})
    grid = np.full((len(latents), len(betas)), np.nan)
    counts = np.zeros_like(grid, dtype=int)
    for r in cells:
        i, j = latents.index(r["latent_dim"]), betas.index(r["beta"])
        grid[i, j], counts[i, j] = r["mean"], r["n"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(betas), 1.2 + 0.5 * len(latents)))
    im = ax.imshow(
        grid, cmap="viridis", vmin=0.0, vmax=max(1e-6, float(np.nanmax(grid))), aspect="auto"
    )
    for i in range(len(latents)):
        for j in range(len(betas)):
            if not np.isnan(grid[i, j]):
                light = grid[i, j] < 0.6 * np.nanmax(grid)
                ax.text(
                    j,
                    i,
                    f"{grid[i, j]:.2f}\n(n={counts[i, j]})",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if light else "black",
                )
    ax.set_xticks(range(len(betas)), [f"{b:g}" for b in betas])
    ax.set_yticks(range(len(latents)), [str(v) for v in latents])
    ax.set_xlabel("beta")
    ax.set_ylabel("latent dimension")
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def _group_label(config: dict) -> str:
    if config["mode"] == "none":
        return f"pixels ({config.get('pixel_policy')})"
    return f"{config['mode']} lat{config['latent_dim']} beta{float(config['beta']):g}"


def learning_curves(
    runs: list[dict], path: Path, scalar: str = "train/success_rate"
) -> Path | None:
    """Mean (over seeds) of a csv scalar against frames, one line per group, seeds shaded.

    Reads ``<run>/csv/<run_name>/scalars/<scalar>.csv`` (``frames,value`` rows, as
    ``RunLogger`` writes them); runs without that file are skipped.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves: dict[str, list[np.ndarray]] = defaultdict(list)
    for s in runs:
        files = sorted(Path(s["_path"]).glob(f"csv/*/scalars/{scalar}.csv"))
        if not files:
            continue
        data = np.loadtxt(files[0], delimiter=",", ndmin=2)
        if data.size:
            curves[_group_label(s["config"])].append(data)
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for label, series in sorted(curves.items()):
        n = min(len(d) for d in series)
        x = series[0][:n, 0]
        ys = np.stack([d[:n, 1] for d in series])
        (line,) = ax.plot(x, ys.mean(0), label=f"{label} (n={len(series)})")
        if len(series) > 1:
            ax.fill_between(x, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.15)
    ax.set_xlabel("environment frames")
    ax.set_ylabel(scalar)
    ax.set_title(f"{scalar}: mean over seeds (band: min-max)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def markdown(rows: list[dict], split: str, metric: str, n_runs: int) -> str:
    def fmt(x):
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}"

    lines = [
        f"# PPO sweep summary ({n_runs} runs; {split} split, {metric}, mean over seeds)",
        "",
        "95% CI: Student-t over seeds (one seed: that run's Wilson interval over episodes).",
        "",
        "| mode | latent | beta | seeds | mean | 95% CI | test mean | write-up 001 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mode = r["mode"] if r["pixel_policy"] is None else f"{r['mode']} ({r['pixel_policy']})"
        latent = "-" if r["latent_dim"] is None else str(r["latent_dim"])
        beta = "-" if r["beta"] is None else f"{r['beta']:g}"
        lines.append(
            f"| {mode} | {latent} | {beta} | {r['n']} | {fmt(r['mean'])} | "
            f"{fmt(r['ci'][0])}-{fmt(r['ci'][1])} | {fmt(r['test_mean'])} | {fmt(r['writeup_001'])} |"
        )
    return "\n".join(lines) + "\n"


def summarise(
    sweep_dir: str | Path,
    out: str | Path | None = None,
    split: str = "train",
    metric: str = "success_rate",
) -> dict[str, Any]:
    """Write the heat map(s), ``summary.md`` and ``summary.json``; returns the figures.

    Raises:
        FileNotFoundError: no such folder, or no ppo_vae ``summary.json`` in it.
        ValueError: an unknown split or metric.
    """
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    if metric not in ("success_rate", "mean_reward"):
        raise ValueError(f"metric must be 'success_rate' or 'mean_reward', got {metric!r}")
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"summarise_sweep: {str(sweep_dir)!r} is not a folder")
    runs = load_runs(sweep_dir)
    if not runs:
        raise FileNotFoundError(
            f"summarise_sweep: no ppo_vae summary.json under {str(sweep_dir)!r} (runs still going, "
            "or not a recipes/ppo_vae.py multirun folder?)"
        )
    out = Path(out) if out is not None else sweep_dir
    out.mkdir(parents=True, exist_ok=True)
    rows = aggregate(runs, split, metric)
    images = []
    for mode in ("frozen", "finetune"):
        img = heatmap(
            rows,
            out / f"heatmap_{mode}_{split}.png",
            f"PPO {metric.replace('_', ' ')} ({split} objects), {mode} encoder, mean over seeds",
            mode,
        )
        if img is not None:
            images.append(str(img))
    curves = learning_curves(runs, out / "curves_train_success_rate.png")
    if curves is not None:
        images.append(str(curves))
    md = markdown(rows, split, metric, len(runs))
    (out / "summary.md").write_text(md)
    result = {
        "sweep_dir": str(sweep_dir),
        "split": split,
        "metric": metric,
        "runs": len(runs),
        "rows": rows,
        "heatmaps": images,
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep_dir", help="a Hydra multirun folder of recipes/ppo_vae.py")
    parser.add_argument("--out", default=None, help="output folder (default: the sweep folder)")
    parser.add_argument("--split", default="train", choices=["train", "test"])
    parser.add_argument("--metric", default="success_rate", choices=["success_rate", "mean_reward"])
    args = parser.parse_args(argv)
    result = summarise(args.sweep_dir, args.out, args.split, args.metric)
    sys.stdout.write((Path(args.out or args.sweep_dir) / "summary.md").read_text())
    for img in result["heatmaps"]:
        print(f"figure: {img}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
