"""Issue 13 item 4: score the lerp plans of image-model checkpoints (also mid-training ones).

For each encoder checkpoint (an ``encoder.pt`` or a ``train_encoder`` checkpoint with a decoder),
the codes of a held-out trajectory's first and last frame are lerped over as many points as the
trajectory has frames, decoded, and the gold mass and red block are located by colour
(``locate_objects``). Printed per checkpoint: the mean distance of the located mass / block to
the expert's at the same step (pooled over the points where the object was found), the share
of plan frames with a mass, the share of decoded start / goal frames with one, and the same
for reconstructions of 320 held-out frames from their own codes (mass found, median error).
This is a quick probe, not the recipe's ``plans`` stage: its errors are pooled over points
(the recipe averages per plan), so compare checkpoints with each other, not with the recipe's
table. ``--strip OUT.png`` draws held-out trajectory ``--index`` as a strip: the expert's frames,
then each checkpoint's decoded plan.

    PYTHONPATH=$PWD python tools/studies/linearised/checkpoint_plan_probe.py CKPT [CKPT ...] \
        [--labels a b ...] [--trajectories 50] [--strip OUT.png --index 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from heldout import split64

from trl_staterep.eval.linearised import locate_objects
from trl_staterep.modules import load_decoder, load_encoder
from trl_staterep.modules.inputs import to_float_chw


@torch.no_grad()
def plan(enc, dec, frames: torch.Tensor) -> torch.Tensor:
    """Decoded lerp plan ``[T, 3, H, W]`` between a trajectory's first and last frame."""
    z = enc(to_float_chw(frames[[0, -1]], key="pixels"))
    c = torch.linspace(0, 1, len(frames))[:, None]
    return torch.sigmoid(dec(z[0] * (1 - c) + z[1] * c))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--labels", nargs="*")
    ap.add_argument("--data", default="/work/lin64_runs/datasets/linearised")
    ap.add_argument("--trajectories", type=int, default=50)
    ap.add_argument("--strip")
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--frames", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    labels = args.labels or [
        Path(p).parent.parent.name + "/" + Path(p).name for p in args.checkpoints
    ]
    te = split64(args.data, "test")
    lengths = te["length"].tolist()
    m = te["mask"].bool()
    xs = torch.as_tensor(te["pixels"][m])[::7][:320]
    true = locate_objects(xs)
    strips = []
    for path, label in zip(args.checkpoints, labels, strict=True):
        enc, dec = load_encoder(path).eval(), load_decoder(path).eval()
        errs, berrs, found, ends = [], [], [], []
        for i in range(min(args.trajectories, len(lengths))):
            x = torch.as_tensor(te["pixels"][i, : lengths[i]])
            s = te["observation"][i, : lengths[i]].float().numpy()
            img = plan(enc, dec, x)
            if i == args.index:
                strips.append((label, img))
            loc = locate_objects(img)
            f, b = np.isfinite(loc[:, 0]), np.isfinite(loc[:, 2])
            found.append(f.mean())
            ends.append(f[[0, -1]].mean())
            errs += list(np.linalg.norm(loc[f, :2] - s[f, :2], axis=1))
            berrs += list(np.linalg.norm(loc[b, 2:4] - s[b, 4:6], axis=1))
        with torch.no_grad():
            rec = torch.sigmoid(dec(enc(to_float_chw(xs, key="pixels"))))
        loc = locate_objects(rec)
        f = np.isfinite(loc[:, 0])
        own = np.linalg.norm(loc[f, :2] - true[f, :2], axis=1)
        print(
            f"{label}: plan mass error {np.mean(errs):.3f}, mass found {np.mean(found):.2f} "
            f"(ends {np.mean(ends):.2f}), block error {np.mean(berrs):.3f}; own-code "
            f"reconstructions: mass found {f.mean():.2f}, median error "
            f"{np.median(own) if len(own) else float('nan'):.2f}"
        )
    if args.strip:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = torch.as_tensor(te["pixels"][args.index, : lengths[args.index]])
        pick = np.linspace(0, len(x) - 1, args.frames).round().astype(int)
        rows = [("expert", x[pick].numpy())] + [
            (lab, img[pick].permute(0, 2, 3, 1).numpy()) for lab, img in strips
        ]
        fig, axes = plt.subplots(
            len(rows), len(pick), figsize=(1.2 * len(pick), 1.35 * len(rows)), squeeze=False
        )
        for r, (lab, imgs) in enumerate(rows):
            for c in range(len(pick)):
                ax = axes[r, c]
                ax.imshow(imgs[c])
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    ax.set_ylabel(lab, fontsize=6, rotation=0, ha="right", va="center")
                if r == 0:
                    ax.set_title(f"t={pick[c]}", fontsize=7)
        fig.tight_layout()
        fig.savefig(args.strip, dpi=90)
        print(f"strip: {args.strip}")


if __name__ == "__main__":
    main()
