"""Session 13 (issue 15 step 3): the training success rate against frames of every run under
``runs/ppo_vae_s13`` (finished or still running), one line per run, from the csv logs.

    python tools/studies/ppo_vae/curves_s13.py [--runs runs/ppo_vae_s13] [--out PNG]

A run still in progress is drawn up to its last logged batch and marked "(running)".
"""

import argparse
import csv
from pathlib import Path


def read_curve(run: Path, scalar: str = "train/success_rate") -> tuple[list[int], list[float]]:
    """``(frames, values)`` of one csv scalar of a ``recipes/ppo_vae.py`` run folder."""
    files = sorted(run.glob(f"csv/*/scalars/{scalar}.csv"))
    if not files:
        return [], []
    rows = [r for r in csv.reader(files[-1].read_text().splitlines()) if r]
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
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    drawn = 0
    for run in sorted(p for p in args.runs.iterdir() if p.is_dir()):
        frames, values = read_curve(run)
        if not frames:
            continue
        done = (run / "summary.json").exists()
        label = run.name + ("" if done else f" (running, {frames[-1]:,} frames)")
        ax.plot(frames, values, marker=".", label=label)
        drawn += 1
    if not drawn:
        raise SystemExit(f"no run with a train/success_rate csv under {args.runs}")
    ax.set_xlabel("frames")
    ax.set_ylabel("training success rate (per batch)")
    ax.set_xlim(0, 100_000)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("issue 15 step 3: PPO on the s13_edges5_long latent (write-up 001 settings)")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out} ({drawn} runs)")


if __name__ == "__main__":
    main()
