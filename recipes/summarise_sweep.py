"""Summarise a ``recipes/ppo_vae.py`` Hydra multirun: write-up 001's figure-8 heat map + table.

Reads every ``summary.json`` under ``SWEEP_DIR`` (one per run), groups the runs by env,
mode, ``(latent_dim, beta)`` and every other config key in which runs differ (their
``.hydra/config.yaml``: ``-m ppo.lr=1e-4,3e-4`` gives two rows, not two seeds of one),
averages the evaluation success rate (an env without a success signal: the mean episode
reward, labelled so) over seeds and writes, into ``SWEEP_DIR`` (or ``--out``):

- ``heatmap_<mode>_<split>.png`` (``heatmap_<env>_<mode>_<split>.png`` over several envs):
  latent size (rows) x beta (columns), mean over seeds, annotated with the mean and the
  number of seeds;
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
import hashlib
import json
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from trl_staterep.loggers import json_safe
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
    """Every run summary under ``sweep_dir`` (sorted by path), each with its run's composed
    config flattened (``.hydra/config.yaml``, unresolved) under ``"_settings"`` where kept."""
    from omegaconf import OmegaConf

    runs = []
    for path in sorted(sweep_dir.rglob("summary.json")):
        try:
            summary = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not valid JSON: {err}") from err
        if "config" not in summary or "eval" not in summary:
            continue  # e.g. a train_encoder summary: not a ppo_vae run
        summary["_path"] = str(path.parent)
        composed = path.parent / ".hydra" / "config.yaml"
        summary["_settings"] = (
            _flatten(OmegaConf.to_container(OmegaConf.load(composed), resolve=False))
            if composed.is_file()
            else {}
        )
        runs.append(summary)
    return runs


def unfinished_runs(sweep_dir: Path) -> list[str]:
    """Run folders (a ``.hydra`` folder) under ``sweep_dir`` without a ``summary.json``."""
    return sorted(
        str(h.parent) for h in sweep_dir.rglob(".hydra") if not (h.parent / "summary.json").exists()
    )


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: json.dumps(node, sort_keys=True) if isinstance(node, list) else node}


# Keys that differ between the seeds of one setting, or name where a run lives: not a setting.
_NOT_SETTINGS = ("seed", "run_name", "resume", "progress", "num_threads", "device", "logger.")
# Keys the row already shows (the summary's compact config).
_SHOWN = ("encoder.mode", "encoder.pixel_policy", "vae.latent_dim", "vae.beta", "env.name")


def varying_settings(runs: list[dict]) -> list[str]:
    """The composed-config keys whose values differ between runs: each is a setting of its own
    (``-m ppo.lr=1e-4,3e-4`` gives two rows, not two "seeds" of one)."""
    keys = sorted({k for s in runs for k in s.get("_settings", {})})
    out = []
    for k in keys:
        if k in _SHOWN or any(k == n or k.startswith(n) for n in _NOT_SETTINGS):
            continue
        values = {json.dumps(s.get("_settings", {}).get(k), sort_keys=True) for s in runs}
        if len(values) > 1:
            out.append(k)
    return out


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


def run_metric(summary: dict, split: str, metric: str) -> str:
    """The metric :func:`run_value` reads for this run: ``success_rate`` where the env has a
    success signal, else ``mean_reward``."""
    ev = summary["eval"].get(split) or {}
    ok = metric == "success_rate" and ev.get("success_rate") is not None
    return "success_rate" if ok else "mean_reward"


def _isnan(x: Any) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def aggregate(runs: list[dict], split: str, metric: str) -> list[dict[str, Any]]:
    """One row per setting: (env, mode, pixel_policy, latent_dim, beta) and every other
    config key that differs between runs (:func:`varying_settings`); the mean over its seeds
    and a 95 % CI.

    Raises:
        ValueError: two runs of one setting with the same seed (named): they are not seeds.
    """
    by_env: dict[Any, list[dict]] = defaultdict(list)
    for s in runs:
        by_env[s["config"].get("env")].append(s)
    # an env's own keys (max_steps...) differ from another env's: compare within each env
    varying_of = {env: varying_settings(env_runs) for env, env_runs in by_env.items()}
    groups: dict[tuple, list[tuple[float, Any, int, str]]] = defaultdict(list)
    tests: dict[tuple, list[float]] = defaultdict(list)
    kinds: dict[tuple, set[str]] = defaultdict(set)
    for s in runs:
        c = s["config"]
        latent = c["mode"] != "none"
        setting = tuple((k, s.get("_settings", {}).get(k)) for k in varying_of[c.get("env")])
        key = (
            c.get("env"),
            c["mode"],
            c.get("pixel_policy"),
            c["latent_dim"] if latent else None,
            # None: a run on an encoder checkpoint that records no beta
            float(c["beta"]) if latent and c.get("beta") is not None else None,
            setting,
        )
        # the learning curves' line: one per row of the table
        label = _group_label(c)
        s["_label"] = " ".join(
            str(x) for x in (c.get("env") or "", label, _slug(dict(setting))) if x
        )
        v = run_value(s, split, metric)
        if v is not None:
            groups[key].append((v[0], v[1], int(c["seed"]), s["_path"]))
            kinds[key].add(run_metric(s, split, metric))
        t = run_value(s, "test", metric) if split != "test" else None
        if t is not None:
            tests[key].append(t[0])
    rows = []
    for key, vals in groups.items():
        env, mode, pixel_policy, latent, beta, setting = key
        seen: dict[int, str] = {}
        for _, _, seed, path in vals:
            if seed in seen:
                raise ValueError(
                    f"summarise_sweep: runs {seen[seed]!r} and {path!r} are one setting with "
                    f"the same seed {seed}, so they are not seeds of it; they differ in no "
                    "config key this summary can read (.hydra/config.yaml). Summarise them "
                    "apart."
                )
            seen[seed] = path
        xs = [v for v, _, _, _ in vals]
        if len(xs) > 1:
            ci = t_interval(xs)
        else:
            ci = vals[0][1] or (float("nan"), float("nan"))
        ref = None
        if env in (None, "KukaGrasp") and kinds[key] == {"success_rate"} and not setting:
            ref = WRITEUP_001.get((latent, beta)) if latent is not None else WRITEUP_001_BASELINE
        rows.append(
            {
                "env": env,
                "metric": "/".join(sorted(kinds[key])),
                "setting": {k: v for k, v in setting},
                "mode": mode,
                "pixel_policy": pixel_policy,
                "latent_dim": latent,
                "beta": beta,
                "seeds": sorted(seed for _, _, seed, _ in vals),
                "n": len(xs),
                "mean": float(np.mean(xs)),
                "ci": [float(ci[0]), float(ci[1])],
                "test_mean": float(np.mean(tests[key])) if tests.get(key) else None,
                "writeup_001": ref,
            }
        )
    rows.sort(
        key=lambda r: (
            str(r["env"]),
            r["latent_dim"] is not None,
            r["mode"],
            r["latent_dim"] or 0,
            r["beta"] or 0,
            json.dumps(r["setting"], sort_keys=True, default=str),
        )
    )
    return rows


def heatmap(rows: list[dict], path: Path, title: str, mode: str = "frozen") -> Path | None:
    """Latent x beta heat map of the mean (figure 8 of write-up 001)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [
        r
        for r in rows
        if r["latent_dim"] is not None and r["beta"] is not None and r["mode"] == mode
    ]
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
    beta = "" if config.get("beta") is None else f" beta{float(config['beta']):g}"
    return f"{config['mode']} lat{config['latent_dim']}{beta}"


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
            curves[s.get("_label") or _group_label(s["config"])].append(data)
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


def _file_name(stem: str, suffix: str, limit: int = 120) -> str:
    """``stem + suffix``, its stem cut to ``limit`` characters with a hash of the whole when
    longer: a swept checkpoint path made names past the 255 bytes a file system takes."""
    if len(stem) > limit:
        digest = hashlib.sha1(stem.encode()).hexdigest()[:10]
        stem = f"{stem[: limit - 11]}-{digest}"
    return stem + suffix


def _slug(setting: dict) -> str:
    """``ppo.lr=0.03,seed_x=1`` as a file-name part (letters, digits, ``.=-``; else ``_``)."""
    text = ",".join(f"{k}={v}" for k, v in setting.items())
    return "".join(c if c.isalnum() or c in ".=-," else "_" for c in text)


def markdown(
    rows: list[dict], split: str, metric: str, n_runs: int, unfinished: list[str] = ()
) -> str:
    def fmt(x):
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3f}"

    lines = [
        f"# PPO sweep summary ({n_runs} runs; {split} split, {metric}, mean over seeds)",
        "",
        "95% CI: Student-t over seeds (one seed: that run's Wilson interval over episodes). "
        "metric: success_rate where the env has a success signal, else mean_reward. "
        "setting: the config keys other rows differ in. write-up 001: KukaGrasp's figure 8.",
        "",
        "| env | mode | latent | beta | setting | seeds | metric | mean | 95% CI | test mean "
        "| write-up 001 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mode = r["mode"] if r["pixel_policy"] is None else f"{r['mode']} ({r['pixel_policy']})"
        latent = "-" if r["latent_dim"] is None else str(r["latent_dim"])
        beta = "-" if r["beta"] is None else f"{r['beta']:g}"
        setting = ", ".join(f"{k}={v}" for k, v in r["setting"].items()) or "-"
        lines.append(
            f"| {r['env'] or '-'} | {mode} | {latent} | {beta} | {setting} | {r['n']} | "
            f"{r['metric']} | {fmt(r['mean'])} | {fmt(r['ci'][0])}-{fmt(r['ci'][1])} | "
            f"{fmt(r['test_mean'])} | {fmt(r['writeup_001'])} |"
        )
    if unfinished:
        lines += ["", f"Not finished (no summary.json; not in the table): {len(unfinished)}"]
        lines += [f"- {u}" for u in unfinished]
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
    unfinished = unfinished_runs(sweep_dir)
    if unfinished:
        print(
            f"summarise_sweep: {len(unfinished)} run folder(s) without summary.json left out: "
            + ", ".join(unfinished),
            file=sys.stderr,
        )
    images = []
    # one heat map per env, setting and mode: latent x beta of the rows that share the rest
    panels: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        panels[(str(r["env"]), _slug(r["setting"]))].append(r)
    for (env, setting), cells in sorted(panels.items()):
        parts = [] if len(panels) == 1 else [env] if len({e for e, _ in panels}) > 1 else []
        parts += [setting] if setting else []
        for mode in ("frozen", "finetune"):
            name = _file_name("_".join(["heatmap", *parts, mode, split]), ".png")
            title = f"{env}{' ' + setting if setting else ''}: PPO {metric.replace('_', ' ')}"
            img = heatmap(cells, out / name, f"{title} ({split}), {mode}, mean over seeds", mode)
            if img is not None:
                images.append(str(img))
    curves = learning_curves(runs, out / "curves_train_success_rate.png")
    if curves is not None:
        images.append(str(curves))
    md = markdown(rows, split, metric, len(runs), unfinished)
    (out / "summary.md").write_text(md)
    result = {
        "sweep_dir": str(sweep_dir),
        "split": split,
        "metric": metric,
        "runs": len(runs),
        "unfinished": unfinished,
        "rows": rows,
        "heatmaps": images,
    }
    # NaN (a single seed without an interval) as null: strict JSON parsers refuse NaN.
    (out / "summary.json").write_text(json.dumps(json_safe(result), indent=2))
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
