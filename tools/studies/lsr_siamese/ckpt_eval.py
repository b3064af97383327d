# ruff: noqa  -- one-off study scripts, kept as run (results/lsr_box_stacking.md)
"""Roadmap metrics of every epoch checkpoint of one Siamese training run (D_f, data seed 0)."""

import sys, json, numpy as np, torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[3] / "recipes"))
torch.set_num_threads(1)
from pathlib import Path
from threadpoolctl import threadpool_limits
import lsr_box_stacking as R
from study_data import pairs
from trl_staterep.modules.checkpoint import load_encoder
from trl_staterep.planning import LatentSpaceRoadmap
from trl_staterep.eval import roadmap_metrics

run = Path(sys.argv[1])
wanted = {int(e) for e in sys.argv[2].split(",")}
variant = "D_f"
train = pairs(variant, "train")
hold = pairs(variant, "holdout")
ti, ts = R.observations(train)
hi, hs = R.observations(hold)
n = train.shape[0]
res = Path(sys.argv[3])
out = json.load(open(res)) if res.exists() else {}
for ck in sorted((run / "checkpoints").glob("epoch_*.pt")):
    ep = int(ck.stem.split("_")[1])
    if ep not in wanted or str(ep) in out:
        continue
    enc = load_encoder(ck)
    z = R.encode_images(enc, ti, "cpu")
    zh = R.encode_images(enc, hi, "cpu")
    cent = np.stack([z[ts == s].mean(0) for s in range(12)])
    acc = lambda x, y: float((((x[:, None] - cent[None]) ** 2).sum(-1).argmin(1) == y).mean())
    row = {
        "train_acc": acc(z, ts),
        "hold_acc": acc(zh, hs),
        "dead_dims": int((z.max(0) <= 0).sum()),
    }
    with threadpool_limits(1):
        for mcs in (5, 10):
            lsr = LatentSpaceRoadmap.from_pair_encodings(
                z[:n],
                z[n:],
                np.asarray(train["action"]),
                np.asarray(train["move"]),
                min_cluster_size=mcs,
                inverse_action="swap",
            )
            m = roadmap_metrics(
                lsr,
                ts,
                zh,
                hs,
                n_pairs=1000,
                seed=0,
                execute=(mcs == 5),
                silhouette_sample_size=2000,
            )
            row[mcs] = {
                k: round(float(m[k]), 3)
                for k in (
                    "n_clusters",
                    "n_edges",
                    "edge_correctness",
                    "paths_all_pct",
                    "paths_any_pct",
                    "exec_all_pct",
                )
                if k in m
            }
    out[str(ep)] = row
    json.dump(out, open(res, "w"), indent=1)
    print(ep, json.dumps(row), flush=True)
