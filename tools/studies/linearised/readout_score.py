"""Issue 13 item 4: can a read-out head score the WHOLE latent plan, where the decoder smears the mass?

The recipe scores an image plan by locating the objects in its decoded frames by colour; the
linearised image models draw the mass mid-plan only as a smear, so the middle of their plans
cannot be scored (``disc_contact.py``). This tool tries the other route: decode each plan code
to a state with a read-out head instead of the decoder. The head is a scikit-learn MLP from
codes to the mass and block positions, fit on the codes of the training split's real frames
(standardised codes and positions, early stopping). Its L2 ``alpha`` is picked from
``--alphas`` on held-out TRAINING trajectories (the last 20 %), never on the test split.

Rows per image model (``pixels-*-lat*-lerp-seed*`` in each run folder's ``models/``):

- ``decoder floor``: the model's reconstructions of the held-out real frames, objects located
  by colour (the recipe's route): how well the decoder reads the code;
- ``read-out floor``: the head on the codes of the same held-out real frames: how well the
  head reads the code. A plan score is only meaningful where this floor is small, and its
  contact score only where the floor's own contact score is near the expert's (0.037);
- ``read-out plan``: the head on the lerp plan's codes (the recipe's plans: first and last
  frame of each of the first ``--trajectories`` held-out trajectories, as many points as the
  trajectory has frames), scored as the recipe scores plans.

    PYTHONPATH=$PWD python tools/studies/linearised/readout_score.py RUN_DIR [RUN_DIR ...] \\
        [--labels a b ...] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from heldout import split64, trajectories

from trl_staterep.eval.linearised import (
    contact_free_moves,
    locate_objects,
    plan_state_error,
    positions,
)
from trl_staterep.modules import load_decoder, load_encoder
from trl_staterep.planning.interpolation import interpolate
from trl_staterep.transforms.image import to_float_chw


@torch.no_grad()
def codes(enc, pixels: torch.Tensor, chunk: int = 512) -> np.ndarray:
    return torch.cat(
        [
            enc(to_float_chw(pixels[i : i + chunk], key="pixels"))
            for i in range(0, len(pixels), chunk)
        ]
    ).numpy()


class Head:
    """The read-out: standardise, MLP, un-standardise (positions [K, 4])."""

    def __init__(self, z: np.ndarray, y: np.ndarray, alpha: float, seed: int) -> None:
        from sklearn.neural_network import MLPRegressor

        self.mz, self.sz = z.mean(0), z.std(0) + 1e-9
        self.my, self.sy = y.mean(0), y.std(0) + 1e-9
        self.model = MLPRegressor(
            hidden_layer_sizes=(256, 256),
            alpha=alpha,
            early_stopping=True,
            max_iter=500,
            random_state=seed,
        ).fit((z - self.mz) / self.sz, (y - self.my) / self.sy)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return self.model.predict((z - self.mz) / self.sz) * self.sy + self.my


def score(paths: list[np.ndarray], experts: list[torch.Tensor], kw: dict) -> dict:
    rows = [
        {**plan_state_error(p, s), **contact_free_moves(p, **kw)}
        for p, s in zip(paths, experts, strict=True)
    ]
    moves = sum(r["moves"] for r in rows)
    invalid = sum(r["invalid"] for r in rows)
    return {
        "mass_error": float(np.nanmean([r["mass"] for r in rows])),
        "block_error": float(np.nanmean([r["block"] for r in rows])),
        "mass_found": float(np.mean([r["mass_valid"] for r in rows])),
        "block_moves": moves,
        "without_contact_fraction": invalid / moves if moves else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="recipe run folders (with models/)")
    ap.add_argument("--labels", nargs="*")
    ap.add_argument("--data", default="/work/lin64_runs/datasets/linearised")
    ap.add_argument("--trajectories", type=int, default=50)
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.01, 0.1, 1.0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    labels = args.labels or [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        raise SystemExit(f"--labels: {len(labels)} given for {len(args.runs)} runs")
    kw = {"move_tolerance": 0.02, "contact_margin": 0.1}  # the recipe's plans defaults
    train = trajectories(split64(args.data, "train"))
    test = trajectories(split64(args.data, "test"), args.trajectories)
    cut = int(0.8 * len(train))  # model selection on held-out training trajectories
    bank_px = torch.cat([p for _, p in train])
    bank_y = positions(torch.cat([s for s, _ in train]).numpy())
    n_fit = sum(len(s) for s, _ in train[:cut])
    experts = [s for s, _ in test]
    results = {"settings": vars(args), "rows": []}
    for run, label in zip(args.runs, labels, strict=True):
        for folder in sorted((Path(run) / "models").glob("pixels-*-lat*-lerp-seed*")):
            path = folder / "encoder.pt"
            enc, dec = load_encoder(path).eval(), load_decoder(path).eval()
            z_bank = codes(enc, bank_px)
            val = {}
            for a in args.alphas:
                h = Head(z_bank[:n_fit], bank_y[:n_fit], a, args.seed)
                val[a] = float(np.linalg.norm(h(z_bank[n_fit:]) - bank_y[n_fit:], axis=1).mean())
            alpha = min(val, key=val.get)
            head = Head(z_bank, bank_y, alpha, args.seed)
            floor, recon, plan = [], [], []
            with torch.no_grad():
                for _, px in test:
                    z = codes(enc, px)
                    floor.append(head(z))
                    recon.append(locate_objects(dec.reconstruct(torch.as_tensor(z))))
                    path_z = interpolate(torch.as_tensor(z[0]), torch.as_tensor(z[-1]), len(px))
                    plan.append(head(path_z.numpy()))
            row = {
                "label": f"{label}/{folder.name}",
                "alpha": alpha,
                "validation_position_error": val,
                "decoder floor": score(recon, experts, kw),
                "read-out floor": score(floor, experts, kw),
                "read-out plan": score(plan, experts, kw),
            }
            results["rows"].append(row)
            print(
                row["label"],
                f"alpha {alpha}",
                *(
                    f"| {k}: mass {row[k]['mass_error']:.3f} (found {row[k]['mass_found']:.2f}), "
                    f"block {row[k]['block_error']:.3f}, without contact "
                    f"{row[k]['without_contact_fraction']:.3f} of {row[k]['block_moves']}"
                    for k in ("decoder floor", "read-out floor", "read-out plan")
                ),
                flush=True,
            )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
        print(f"json: {args.json}")


if __name__ == "__main__":
    main()
