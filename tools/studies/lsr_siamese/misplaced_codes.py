# ruff: noqa  -- one-off study script (results/lsr_box_stacking.md, session 10)
# Which training / holdout codes sit nearest another state's centroid, per run, and which
# training images are misplaced in more than one run:
#   PYTHONPATH=$PWD python tools/studies/lsr_siamese/misplaced_codes.py name=/tmp/lsr_study/codes_<cell>.npz ...
# (the codes files that diagnose_cell.py writes)
import sys
from collections import Counter

import numpy as np

from trl_staterep.envs.box_stacking import STATES


def misplaced(path):
    d = np.load(path)
    out = {}
    for zk, tk in (("z", "ts"), ("zh", "hs")):
        z, ts = d[zk], d[tk]
        cent = np.stack([z[ts == s].mean(0) for s in range(12)])
        p = ((z[:, None] - cent[None]) ** 2).sum(-1).argmin(1)
        out[zk] = {int(i): (STATES[ts[i]], STATES[p[i]]) for i in np.flatnonzero(p != ts)}
    return out


runs = {a.split("=", 1)[0]: misplaced(a.split("=", 1)[1]) for a in sys.argv[1:]}
for name, r in runs.items():
    print(
        name,
        "train wrong",
        len(r["z"]),
        "holdout wrong",
        len(r["zh"]),
        "train (index, (true, nearest)):",
        sorted(r["z"].items())[:12],
    )
count = Counter(i for r in runs.values() for i in r["z"])
print("training images misplaced in >= 2 runs:", [(i, k) for i, k in count.most_common() if k >= 2])
