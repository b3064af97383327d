"""Issue 13 item 4 diagnosis: fit a fresh decoder to a frozen linearised encoder's codes of the
real training frames (``fit_frame_decoder``), then score the latent-lerp plans of the 50 held-out
64 px trajectories with it and with the model's own (joint) decoder, as the recipe's plans stage
does (objects located by colour; errors against the expert at the same progress; block moves
without contact). Writes ``scores.json`` and ``strip0.png`` (expert / joint / frame decoder).

    PYTHONPATH=$PWD python tools/studies/linearised/frame_decoder_probe.py \
        /work/fgmass_runs/pm64-fg20-seed0/models/pixels-lin-lat64-lerp-seed0/encoder.pt OUT \
        --steps 1500 --recon-weight 20 [--key-weight 100]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from heldout import split64

from trl_staterep.envs.point_mass import MASS_COLOR
from trl_staterep.eval.linearised import contact_free_moves, locate_objects, plan_state_error
from trl_staterep.modules import build_decoder
from trl_staterep.modules.checkpoint import load_decoder, load_encoder, read_checkpoint
from trl_staterep.modules.inputs import to_float_chw
from trl_staterep.objectives.linearised import fit_frame_decoder
from trl_staterep.planning.interpolation import decode_path


def score(enc, dec, te) -> tuple[dict, tuple]:
    rows, strip = [], None
    lengths = te["length"].tolist()
    for i, n in enumerate(lengths):
        px = torch.as_tensor(te["pixels"][i, :n])
        states = te["observation"][i, :n].float()
        with torch.no_grad():
            z = enc(to_float_chw(px[[0, -1]], key="pixels"))
            imgs = decode_path(dec, z[0], z[1], n, "lerp")
        plan = locate_objects(imgs)
        rows.append(
            {
                **plan_state_error(plan, states),
                **contact_free_moves(plan, move_tolerance=0.02, contact_margin=0.1),
                "plan_steps": n - 1,
            }
        )
        if i == 0:
            strip = (px, imgs)
    moves = sum(r["moves"] for r in rows)
    return {
        "mass_error": float(np.nanmean([r["mass"] for r in rows])),
        "block_error": float(np.nanmean([r["block"] for r in rows])),
        "mass_found": float(np.mean([r["mass_valid"] for r in rows])),
        "block_found": float(np.mean([r["block_valid"] for r in rows])),
        "block_moves": moves,
        "without_contact": sum(r["invalid"] for r in rows) / max(moves, 1),
        "contact_checked": sum(r["steps"] for r in rows) / sum(r["plan_steps"] for r in rows),
    }, strip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("encoder")
    ap.add_argument("out")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--recon-weight", type=float, default=20.0)
    ap.add_argument("--key-weight", type=float, default=0.0)
    ap.add_argument("--data", default="/work/lin64_runs/datasets/linearised")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(args.data)
    tr = split64(root, "train")
    te = split64(root, "test")
    enc = load_encoder(args.encoder).eval().requires_grad_(False)
    joint = load_decoder(args.encoder).eval()
    torch.manual_seed(0)
    dec = build_decoder(read_checkpoint(args.encoder)["decoder"]["config"])
    frames = torch.as_tensor(tr["pixels"][tr["mask"].bool()])
    fit = fit_frame_decoder(
        enc,
        dec,
        frames,
        steps=args.steps,
        batch_size=128,
        recon_weighting="foreground",
        recon_weight=args.recon_weight,
        key_colours=[MASS_COLOR] if args.key_weight > 0 else None,
        key_weight=args.key_weight,
        checkpoint=out / "fd_ckpt.pt",
    )
    print(fit, flush=True)
    (r1, s1), (r2, s2) = score(enc, joint, te), score(enc, dec, te)
    print("joint decoder", r1, "\nframe decoder", r2, flush=True)
    (out / "scores.json").write_text(json.dumps({"fit": fit, "joint": r1, "frame": r2}, indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    px, a = s1
    b = s2[1]
    ts = np.linspace(0, len(px) - 1, 10).round().astype(int)
    fig, ax = plt.subplots(3, 10, figsize=(15, 4.8))
    for j, t in enumerate(ts):
        ax[0, j].imshow(px[t].numpy())
        ax[1, j].imshow(a[t].permute(1, 2, 0).clamp(0, 1).numpy())
        ax[2, j].imshow(b[t].permute(1, 2, 0).clamp(0, 1).numpy())
        ax[0, j].set_title(f"t={t}", fontsize=8)
        for k in range(3):
            ax[k, j].set_xticks([])
            ax[k, j].set_yticks([])
    for k, label in enumerate(("expert", "joint dec", "frame dec")):
        ax[k, 0].set_ylabel(label, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "strip0.png", dpi=80)


if __name__ == "__main__":
    main()
