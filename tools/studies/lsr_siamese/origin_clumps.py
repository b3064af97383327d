# ruff: noqa  -- one-off study script (results/lsr_box_stacking.md, session 9)
# Which states make HDBSCAN's small clusters, and how close to the ReLU origin their codes sit.
#   PYTHONPATH=$PWD python tools/studies/lsr_siamese/origin_clumps.py /tmp/lsr_study/codes_<cell>.npz
# (the codes file that diagnose_cell.py writes)
import sys
from collections import Counter

import numpy as np
from sklearn.cluster import HDBSCAN
from threadpoolctl import threadpool_limits

from trl_staterep.envs.box_stacking import STATES

d = np.load(sys.argv[1])
z, ts = d["z"], d["ts"]
with threadpool_limits(1):
    lab = HDBSCAN(min_cluster_size=5, copy=True).fit_predict(z)
sizes = np.bincount(lab[lab >= 0])
big = [k for k in range(sizes.size) if sizes[k] >= 100]
small = [k for k in range(sizes.size) if sizes[k] < 100]
print(f"{len(big)} clusters of >= 100 codes, {len(small)} smaller ones")
print(
    "members of the small clusters by state:",
    Counter(STATES[s] for s in ts[np.isin(lab, small)]).most_common(),
)
print("noise by state:", Counter(STATES[s] for s in ts[lab < 0]).most_common(5))
live = z.max(0) > 0
print(f"live code dims (not 0 for every code): {int(live.sum())} of {z.shape[1]}")
print(
    "state | codes | in a big cluster | centroid norm | within-state radius | live coordinates exactly 0"
)
for s in range(12):
    sel = ts == s
    c = z[sel].mean(0)
    print(
        STATES[s],
        int(sel.sum()),
        np.isin(lab[sel], big).mean().round(3),
        np.linalg.norm(c).round(3),
        np.sqrt(((z[sel] - c) ** 2).sum(1)).mean().round(3),
        (z[sel][:, live] == 0).mean().round(2),
    )
