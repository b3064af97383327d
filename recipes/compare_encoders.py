"""Compare saved encoders on one frame dataset: what each latent keeps, and how far they moved.

For every encoder (``name=path`` to an ``encoder.pt`` written by ``save_encoder``, e.g. the
pre-trained VAE and the ``encoder_finetuned.pt`` of ``recipes/ppo_vae.py encoder=finetune``
runs), on the same frames:

- ``mse``: reconstruction error of the mean latent through the saved decoder (if any);
- ``r2_state`` / ``r2_objects``: test-set R^2 of a linear probe from the latent mean to the
  dataset's ground truth (KukaGrasp: end-effector xyz + angle; the objects' xyz), the
  median over the ground truth's dimensions;
- against the reference encoder (``--reference``): ``r2_from_reference``, how well a linear
  map of the reference latent predicts this latent (1: the same information, linearly
  re-coded), and ``shift``, the mean distance between the two latents of a frame in units of
  the reference latent's per-dimension standard deviation.

    python recipes/compare_encoders.py --frames datasets/ppo_vae_frames/<dataset> \\
        --encoders vae=runs/ppo_vae/results-vae/encoder/encoder.pt \\
                   ft0=runs/ppo_vae/results-finetune-s0/encoder/encoder_finetuned.pt \\
        --reference vae --out results/compare.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from trl_staterep.eval import linear_probe_r2
from trl_staterep.modules import load_decoder, load_encoder
from trl_staterep.rl.frames import open_complete_dataset
from trl_staterep.training.visuals import reconstruct
from trl_staterep.transforms.image import to_float_chw


def parse_named(items: list[str]) -> dict[str, Path]:
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--encoders takes name=path pairs, got {item!r}")
        out[name] = Path(path)
    return out


@torch.no_grad()
def encode_all(encoder, decoder, pixels: torch.Tensor, batch: int = 256):
    """Latent means of uint8 HWC ``pixels`` and (with a decoder) the mean reconstruction MSE."""
    latents, err = [], 0.0
    for chunk in tqdm(pixels.split(batch), desc="encode", leave=False):
        x = to_float_chw(chunk)
        latents.append(encoder(x))
        if decoder is not None:
            err += float(((reconstruct(encoder, decoder, x) - x) ** 2).mean()) * len(x)
    mse = err / len(pixels) if decoder is not None else None
    return torch.cat(latents).numpy(), mse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", required=True, help="a frame dataset (MemmapDataset folder)")
    ap.add_argument("--encoders", nargs="+", required=True, help="name=path/to/encoder.pt")
    ap.add_argument("--reference", help="the encoder the others are compared to")
    ap.add_argument("--n", type=int, default=4000, help="frames used (evenly spaced)")
    ap.add_argument("--out", type=Path, help="write the figures as JSON")
    args = ap.parse_args()
    torch.set_num_threads(1)

    encoders = parse_named(args.encoders)
    if args.reference is not None and args.reference not in encoders:
        raise SystemExit(f"--reference {args.reference!r} is not one of {sorted(encoders)}")
    data = open_complete_dataset(args.frames)
    if data is None:
        raise SystemExit(f"{args.frames}: no complete frame dataset there")
    td = data.data
    idx = torch.linspace(0, len(data) - 1, min(args.n, len(data))).long()
    pixels = td["pixels"][idx].clone()
    truth = {k: td[k][idx].reshape(len(idx), -1).float().numpy()
             for k in ("state", "object_positions") if k in td.keys()}

    latents, rows = {}, {}
    for name, path in encoders.items():
        enc = load_encoder(path)
        try:
            dec = load_decoder(path).eval()
        except ValueError:
            dec = None
        z, mse = encode_all(enc, dec, pixels)
        latents[name] = z
        row = {"path": str(path), "mse": mse}
        for key, label in (("state", "r2_state"), ("object_positions", "r2_objects")):
            if key in truth:
                # The median over dimensions: an object coordinate that hardly varies
                # among the test frames gives a large negative R^2 that swamps a mean.
                row[label] = float(np.nanmedian(linear_probe_r2(z, truth[key])["r2_per_dim"]))
        rows[name] = row
    if args.reference is not None:
        ref = latents[args.reference]
        sd = ref.std(0).clip(1e-8)
        for name, z in latents.items():
            rows[name]["r2_from_reference"] = linear_probe_r2(ref, z)["r2"]
            rows[name]["shift"] = float(np.linalg.norm((z - ref) / sd, axis=1).mean())

    cols = ["mse", "r2_state", "r2_objects", "r2_from_reference", "shift"]
    cols = [c for c in cols if any(c in r for r in rows.values())]
    print(f"{len(idx)} frames of {args.frames}")
    print("| encoder | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols))
    for name, r in rows.items():
        cells = ["-" if r.get(c) is None else f"{r[c]:.4f}" for c in cols]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        result = {"frames": str(args.frames), "n": int(len(idx)), "reference": args.reference,
                  "encoders": rows}
        args.out.write_text(json.dumps(result, indent=2))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
