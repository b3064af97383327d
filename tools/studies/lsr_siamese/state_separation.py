# ruff: noqa  -- one-off study scripts, kept as run (results/lsr_box_stacking.md)
# Siamese study on D_f (results/lsr_box_stacking.md): run from the repo root with PYTHONPATH=$PWD.
import sys, numpy as np, torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[3] / "recipes"))
torch.set_num_threads(1)
import lsr_box_stacking as R
from threadpoolctl import threadpool_limits
from study_data import pairs
from trl_staterep.modules.checkpoint import load_encoder
from trl_staterep.planning import LatentSpaceRoadmap
from trl_staterep.eval.roadmap import node_states
from trl_staterep.envs.box_stacking import STATES

train = pairs("D_f", "train")
ti, ts = R.observations(train)
n = 2500
z = R.encode_images(load_encoder(sys.argv[1]), ti, "cpu")
cent = np.stack([z[ts == s].mean(0) for s in range(12)])
D = np.sqrt(((cent[:, None] - cent[None]) ** 2).sum(-1))
iu = np.triu_indices(12, 1)
o = np.argsort(D[iu])[:5]
print("closest state pairs:", [(STATES[iu[0][k]], STATES[iu[1][k]], round(D[iu][k], 3)) for k in o])
print(
    "within radius",
    np.round([np.sqrt(((z[ts == s] - cent[s]) ** 2).sum(1)).mean() for s in range(12)], 3),
)
with threadpool_limits(1):
    for sel in ("eom", "leaf"):
        from sklearn.cluster import HDBSCAN

        lab = HDBSCAN(min_cluster_size=5, cluster_selection_method=sel).fit_predict(z)
        print(sel, "clusters", lab.max() + 1, "noise", (lab < 0).mean().round(3))
        for k in range(lab.max() + 1):
            c = np.bincount(ts[lab == k], minlength=12)
            if (c > 0).sum() > 1 or c.sum() < 50:
                print("  mixed/small node", k, {STATES[i]: int(c[i]) for i in np.flatnonzero(c)})
