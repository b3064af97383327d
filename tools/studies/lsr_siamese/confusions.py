# ruff: noqa  -- one-off study scripts, kept as run (results/lsr_box_stacking.md)
# Siamese study on D_f (results/lsr_box_stacking.md): run from the repo root with PYTHONPATH=$PWD.
import sys, numpy as np
from trl_staterep.envs.box_stacking import STATES

d = np.load(sys.argv[1])
z, zh, ts, hs = d["z"], d["zh"], d["ts"], d["hs"]
cent = np.stack([z[ts == s].mean(0) for s in range(12)])


def nc(x):
    return ((x[:, None] - cent[None]) ** 2).sum(-1).argmin(1)


pt, ph = nc(z), nc(zh)
print(
    "nearest-true-centroid acc: train %.4f (%d wrong), holdout %.4f (%d wrong)"
    % ((pt == ts).mean(), (pt != ts).sum(), (ph == hs).mean(), (ph != hs).sum())
)
wrong = np.flatnonzero(ph != hs)
from collections import Counter

print("holdout confusions", Counter((STATES[hs[i]], STATES[ph[i]]) for i in wrong).most_common(10))
wt = np.flatnonzero(pt != ts)
print("train confusions", Counter((STATES[ts[i]], STATES[pt[i]]) for i in wt).most_common(10))
D = np.sqrt(((cent[:, None] - cent[None]) ** 2).sum(-1))
iu = np.triu_indices(12, 1)
o = np.argsort(D[iu])[:6]
print("closest state pairs:", [(STATES[iu[0][k]], STATES[iu[1][k]], round(D[iu][k], 3)) for k in o])
