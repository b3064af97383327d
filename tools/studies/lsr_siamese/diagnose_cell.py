# ruff: noqa  -- one-off study scripts, kept as run (results/lsr_box_stacking.md)
# Siamese study on D_f (results/lsr_box_stacking.md): run from the repo root with PYTHONPATH=$PWD.
import sys, json, numpy as np, torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[3] / "recipes"))
torch.set_num_threads(1)
from threadpoolctl import threadpool_limits
import lsr_box_stacking as R
from study_data import pairs
from trl_staterep.modules.checkpoint import load_encoder
from trl_staterep.planning import LatentSpaceRoadmap
from trl_staterep.eval import roadmap_metrics
from trl_staterep.eval.roadmap import node_states
from trl_staterep.envs.box_stacking import STATES

cell = sys.argv[1]
variant = sys.argv[2] if len(sys.argv) > 2 else "D_f"
train = pairs(variant, "train")
hold = pairs(variant, "holdout")
enc = load_encoder(f"{cell}/train/encoder.pt")
ti, ts = R.observations(train)
hi, hs = R.observations(hold)
z = R.encode_images(enc, ti, "cpu")
zh = R.encode_images(enc, hi, "cpu")
np.savez("/tmp/lsr_study/codes_%s.npz" % cell.rstrip("/").split("/")[-1], z=z, zh=zh, ts=ts, hs=hs)
n = train.shape[0]
print("zero dims (all codes 0):", int((z.max(0) <= 0).sum()), "dim max", np.round(z.max(0), 2))
with threadpool_limits(1):
    for mcs, ms in [(5, None), (5, 1), (5, 3), (10, None), (20, None), (50, None)]:
        lsr = LatentSpaceRoadmap.from_pair_encodings(
            z[:n],
            z[n:],
            np.asarray(train["action"]),
            np.asarray(train["move"]),
            min_cluster_size=mcs,
            min_samples=ms,
            inverse_action="swap",
        )
        m = roadmap_metrics(
            lsr, ts, zh, hs, n_pairs=1000, seed=0, execute=False, silhouette_sample_size=2000
        )
        ns = node_states(lsr, ts)
        sizes = np.bincount(lsr.labels[lsr.labels >= 0])
        print(
            f"mcs={mcs} ms={ms}: {m['n_clusters']:.0f} cl, {m['n_edges']:.0f} edges, corr {m['edge_correctness']:.2f}, all {m['paths_all_pct']:.1f} any {m['paths_any_pct']:.1f}, noise {m['noise_fraction']:.3f}; sizes {sorted(sizes.tolist())}"
        )
        if mcs == 5 and ms is None:
            for k in range(lsr.n_nodes):
                mem = ts[lsr.labels == k]
                c = np.bincount(mem, minlength=12)
                print(
                    " node",
                    k,
                    "size",
                    sizes[k],
                    "state",
                    STATES[ns[k]],
                    "members",
                    {STATES[i]: int(c[i]) for i in np.flatnonzero(c)},
                    "deg",
                    lsr.graph.degree[k],
                )
            # state centroids and distances
            cent = np.stack([z[ts == s].mean(0) for s in range(12)])
            d = np.sqrt(((cent[:, None] - cent[None]) ** 2).sum(-1))
            print(
                "min inter-state centroid dist", np.round(np.sort(d[np.triu_indices(12, 1)])[:8], 3)
            )
            spread = [np.sqrt(((z[ts == s] - cent[s]) ** 2).sum(1)).mean() for s in range(12)]
            print("mean within-state radius", np.round(spread, 3))
