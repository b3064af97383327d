"""Session 13 (issue 15 step 3): the training success rate against frames of every run under
``runs/ppo_vae_s13`` (finished or still running), one line per run, from the csv logs.

    python tools/studies/ppo_vae/curves_s13.py [--runs runs/ppo_vae_s13] [--out PNG]

A run still in progress is drawn up to its last logged batch and marked "(running)".
Run folders do not outlive the machine, so a finished run's curve is also kept in git
(``results/ppo_vae_runs/s13-<name>_success_rate.csv``, copied by ``runs_s13.sh``); a run whose
folder is gone is drawn from that copy.
"""

import argparse
import csv
from pathlib import Path


def read_curve(run: Path, scalar: str = "train/success_rate") -> tuple[list[int], list[float]]:
    """``(frames, values)`` of one csv scalar of a ``recipes/ppo_vae.py`` run folder."""
    files = sorted(run.glob(f"csv/*/scalars/{scalar}.csv"))
    if not files:
        return [], []
    return read_csv(files[-1])


def read_csv(path: Path) -> tuple[list[int], list[float]]:
    """``(frames, values)`` of a csv logger's ``step,value`` file."""
    rows = [r for r in csv.reader(path.read_text().splitlines()) if r]
    pts = {}
    for r in rows:
        try:
            pts[int(float(r[0]))] = float(r[1])  # a resumed run logs some batches again
        except ValueError:
            continue  # a header
    frames = sorted(pts)
    return frames, [pts[f] for f in frames]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs/ppo_vae_s13"))
    ap.add_argument("--out", type=Path, default=Path("results/ppo_vae_runs/s13_curves.png"))
    ap.add_argument("--kept", type=Path, default=Path("results/ppo_vae_runs"))
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    curves = {}
    if args.runs.is_dir():
        for run in sorted(p for p in args.runs.iterdir() if p.is_dir()):
            frames, values = read_curve(run)
            if frames:
                done = (run / "summary.json").exists()
                curves[run.name] = (frames, values, done)
    for kept in sorted(args.kept.glob("s13-*_success_rate.csv")):
        name = kept.name[len("s13-") : -len("_success_rate.csv")]
        if name not in curves:  # its run folder is gone (another machine)
            curves[name] = (*read_csv(kept), True)
    # tab20 with a line style per group of runs: the default 10-colour cycle gave two runs
    # the same colour once there were more than 10.
    colours = plt.get_cmap("tab20").colors
    for i, (name, (frames, values, done)) in enumerate(sorted(curves.items())):
        label = name + ("" if done else f" (running, {frames[-1]:,} frames)")
        style = "--" if name.startswith("cell-") else ":" if name.startswith("frozen") else "-"
        ax.plot(
            frames,
            values,
            marker=".",
            ls=style,
            color=colours[(2 * i) % 20 + (2 * i) // 20 % 2],
            label=label,
        )
    drawn = len(curves)
    if not drawn:
        raise SystemExit(f"no run with a train/success_rate csv under {args.runs}")
    ax.set_xlabel("frames")
    ax.set_ylabel("training success rate (per batch)")
    ax.set_xlim(0, 100_000)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(
        "issue 15 step 3: PPO on the s13_edges5_long latent (write-up 001 settings)\n"
        "cell-b1 / cell-b10: the same recipe at beta 1 / 10",
        fontsize=10,
    )
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out} ({drawn} runs)")


if __name__ == "__main__":
    main()
