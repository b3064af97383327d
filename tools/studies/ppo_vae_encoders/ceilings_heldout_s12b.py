"""Session 12b (issue 15): the supervised ceilings' own heads scored on one common held-out set.

The runs of ``queue_s12b.sh`` each probe their own held-out episodes (the last 20 % of theirs),
so their test sets differ in size (210-714 frames). This scores every run's trained encoder +
linear head (no refit) on the same frames: the first ``--episodes`` episodes of the seed-50000
collection at the run's resolution, never trained on.

    python tools/studies/ppo_vae_encoders/ceilings_heldout_s12b.py \\
        --run 96px=/work/ceil15_data/runs_96px:/work/ceil15_data/KukaGrasp_random_96px_2100_seed50000 \\
        --out results/ppo_vae_encoders/s12b/heads_on_seed50000.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from ceilings import TARGETS, encode, first_episodes, m, target_matrix
from torch import nn

from trl_staterep.modules import build_encoder
from trl_staterep.training import encoder_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", nargs="+", required=True, help="name=run_dir:frames_dir")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {}
    for spec in args.run:
        name, rest = spec.split("=", 1)
        run_dir, frames = rest.split(":", 1)
        with first_episodes(args.episodes):
            td = m.load_frames([Path(frames)], 0.0)[1]
        state = torch.load(
            Path(run_dir) / "supervised_conv32_lat10" / "supervised.pt", weights_only=False
        )
        info = json.loads(Path(args.out.parent / f"ceil_{name}.json").read_text())
        info = info["rows"]["supervised_conv32_lat10"]["info"]
        cfg = encoder_config(
            {"family": "conv", "latent_dim": 10, "width": 32, "stochastic": False},
            {"image_size": int(td["pixels"].shape[1]), "channels": 3},
        )
        enc = build_encoder(cfg)
        enc.load_state_dict(state["encoder"])
        head = nn.Linear(10, 6)
        head.load_state_dict(state["head"])
        z = encode(enc, td["pixels"])
        with torch.no_grad():
            pred = head(torch.as_tensor(z)).numpy() * np.array(info["target_sd"])
        pred = pred + np.array(info["target_mean"])
        y = target_matrix(td)
        row, col = {"frames": len(td), "epochs": state["epoch"], "log": state["log"]}, 0
        for k, w in TARGETS:
            yk, pk = y[:, col : col + w], pred[:, col : col + w]
            col += w
            ok = np.isfinite(yk).all(1)
            r2 = 1 - ((yk[ok] - pk[ok]) ** 2).sum(0) / ((yk[ok] - yk[ok].mean(0)) ** 2).sum(0)
            row[f"r2_{k}_head"] = float(np.mean(r2))
        out[name] = row
        print(name, {k: round(v, 3) for k, v in row.items() if k.startswith("r2")}, flush=True)
    args.out.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
