# ruff: noqa  -- one-off study scripts, kept as run (results/lsr_box_stacking.md)
# Siamese study on D_f (results/lsr_box_stacking.md): run from the repo root with PYTHONPATH=$PWD.
import sys, numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[3] / "recipes"))
import lsr_box_stacking as R
from study_data import pairs
from trl_staterep.envs.box_stacking import STATES
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

d = np.load(sys.argv[1])
z, ts = d["z"], d["ts"]
train = pairs("D_f", "train")
imgs, _ = R.observations(train)
cent = np.stack([z[ts == s].mean(0) for s in range(12)])
p = ((z[:, None] - cent[None]) ** 2).sum(-1).argmin(1)
w = np.flatnonzero(p != ts)[:16]
fig, ax = plt.subplots(2, 8, figsize=(16, 4.5))
for a, i in zip(ax.flat, w):
    a.imshow(imgs[i].numpy())
    a.set_title(f"true {STATES[ts[i]]}\ncode near {STATES[p[i]]}", fontsize=8)
    a.axis("off")
for a in ax.flat[len(w) :]:
    a.axis("off")
fig.tight_layout()
fig.savefig(sys.argv[2], dpi=80)
print(len(w), "shown; action-pair members among them:", [int(i % 2500) for i in w])
