"""Issue 13 item 4 diagnosis: does an image encoder's code carry the PointMassPush mass position?

For every held-out frame, the nearest training frames in code space (k = 1 and 5, Euclidean)
give a predicted mass / block position (the mean of theirs); printed is the median error in
world units (arena 5.6 wide) over the 2236 held-out frames. A code that carries the position
precisely predicts it well; one that ignores it predicts from block and goal alone.

    PYTHONPATH=$PWD python tools/studies/linearised/mass_code_probe.py RUN/models/NAME/encoder.pt [...]

The data are the recipe's 64 px sets (``--data``, default the session-9 copy).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from heldout import split64

from trl_staterep.modules.checkpoint import load_encoder
from trl_staterep.modules.inputs import to_float_chw


def frames_and_states(td):
    m = td["mask"].bool()
    return torch.as_tensor(td["pixels"][m]), td["observation"][m].float()


def codes(enc, x: torch.Tensor) -> torch.Tensor:
    return torch.cat(
        [enc(to_float_chw(x[i : i + 512], key="pixels")) for i in range(0, len(x), 512)]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("encoders", nargs="+")
    ap.add_argument("--data", default="/work/lin64_runs/datasets/linearised")
    args = ap.parse_args()
    torch.set_num_threads(1)
    root = Path(args.data)
    tr = split64(root, "train")
    te = split64(root, "test")
    (xtr, s_tr), (xte, s_te) = frames_and_states(tr), frames_and_states(te)
    for path in args.encoders:
        enc = load_encoder(path).eval()
        with torch.no_grad():
            z_tr, z_te = codes(enc, xtr), codes(enc, xte)
        d = torch.cdist(z_te, z_tr)
        out = {}
        for k in (1, 5):
            idx = d.topk(k, largest=False).indices
            for name, sl in (("mass", slice(0, 2)), ("block", slice(4, 6))):
                pred = s_tr[:, sl][idx].mean(1)
                out[f"{name}@{k}"] = round(float((pred - s_te[:, sl]).norm(dim=1).median()), 3)
        print(path, out, flush=True)


if __name__ == "__main__":
    main()
