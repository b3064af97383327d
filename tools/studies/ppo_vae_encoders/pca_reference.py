"""Reference rows for the screen: linear probes on the top-k principal components of the raw
pixels (PCA fitted on the training episodes' frames), on the same held-out probe frames."""

import argparse
import json
import time
from pathlib import Path

import torch
from sklearn.decomposition import PCA

from tests.helpers import load_script
from trl_staterep.eval.representation import grasp_targets

m = load_script("recipes/compare_encoders.py", "ce")  # its frame loading and probes
torch.set_num_threads(1)
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument(
    "--frames",
    nargs="+",
    type=Path,
    default=[
        Path("datasets/enc/KukaGrasp_scripted_48px_2000_seed0"),
        Path("datasets/enc/KukaGrasp_random_48px_10000_seed0"),
    ],
)
ap.add_argument("--out", type=Path, default=Path("runs/compare_encoders/pca_reference.json"))
args = ap.parse_args()
tr, te = m.load_frames(args.frames, 0.2)
idx = torch.linspace(0, len(te) - 1, min(4000, len(te))).long()
x_tr = tr["pixels"].reshape(len(tr), -1).float().numpy() / 255
x_te = te["pixels"][idx].reshape(len(idx), -1).float().numpy() / 255
truth = {k: te[k][idx].reshape(len(idx), -1).float().numpy() for k in ("state", "object_positions")}
grasp = grasp_targets(truth["state"], truth["object_positions"])
groups = te["episode"][idx].numpy()
out = {}
for k in (10, 100):
    t = time.time()
    pca = PCA(k, svd_solver="randomized", random_state=0).fit(x_tr)
    z = pca.transform(x_te)
    out[f"pixels_pca{k}"] = {**m.probe_rows(z, truth, grasp, groups), "fit_s": time.time() - t}
    print(k, {a: round(b, 3) for a, b in out[f"pixels_pca{k}"].items()}, flush=True)
args.out.parent.mkdir(parents=True, exist_ok=True)
args.out.write_text(json.dumps(out, indent=2))
