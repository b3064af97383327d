"""Section 6 over seeds: mean +- sd of the `kuka` stage's per-view table over several runs.

    python tools/studies/linearised/kuka_seeds.py runs/linearised/kuka-seed0 \
        runs/linearised/kuka-seed1 runs/linearised/kuka-seed2 --out results/linearised/kuka/seeds

Each run folder is one `preset=kuka seed=<s>` run (its `stages/kuka.json`); writes
`<out>.md` (the table) and `<out>.json` (per-seed values, means, sds, stage times).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

METRICS = [
    ("lin_spearman", "linearised Spearman"),
    ("lin_falling", "falling"),
    ("vae_spearman", "plain VAE Spearman"),
    ("vae_falling", "falling"),
    ("pixel distance_spearman", "pixel distance Spearman"),
    ("pixel distance_falling", "falling"),
    ("lin_plan_mse", "linearised plan MSE"),
    ("vae_plan_mse", "plain VAE plan MSE"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    stages = []
    for run in args.runs:
        path = run / "stages" / "kuka.json"
        if not path.is_file():
            raise SystemExit(f"{path}: no finished kuka stage (run preset=kuka there first)")
        stages.append(json.loads(path.read_text()))
    views = stages[0]["result"]["views"]
    models = [s["result"]["models"] for s in stages]
    out = {
        "runs": [str(r) for r in args.runs],
        "models": models,
        "views": {},
        "stage_time_s": [s["time_s"] for s in stages],
    }
    lines = [
        f"KukaGrasp per view, mean +- sd over {len(stages)} seeds "
        f"({', '.join(m['lin'] for m in models)} and the plain VAEs)",
        "",
        "| view | " + " | ".join(label for _, label in METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for i, view in enumerate(views):
        rows = [s["result"]["table"][i] for s in stages]
        assert all(r["view"] == view for r in rows)
        vals = {k: [float(r[k]) for r in rows] for k, _ in METRICS}
        out["views"][view] = {
            k: {
                "per_seed": v,
                "mean": float(np.mean(v)),
                "sd": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
            }
            for k, v in vals.items()
        }
        cells = []
        for k, _ in METRICS:
            nd = 4 if "mse" in k else 3
            m = out["views"][view][k]
            cells.append(f"{m['mean']:.{nd}f} +- {m['sd']:.{nd}f}")
        lines.append(f"| {view} | " + " | ".join(cells) + " |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps(out, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
