"""Issue 13 item 4: the contact score of decoded image plans, on the frames that DRAW the objects.

The recipe's ``plans`` stage locates the gold mass and the red block in each decoded plan frame
by colour (:func:`~trl_staterep.eval.linearised.locate_objects`): any pixel near the colour
counts, so a gold smear or a few faint flecks count as "mass found". Here a frame draws an
object only when :func:`~trl_staterep.eval.linearised.object_spread` says so: its colour
weight is at least ``--min-weight`` of a rendered object's (mass about 12, block about 52 at
64 px) and its RMS spread at most ``--max-spread`` times a rendered one's (mass 0.12, block
0.26 world units). Decoders draw the mass faint: the plain w=20 image VAE's reconstructions of
held-out frames from their own codes have a median mass weight of 3.4, and those above the
default 0.08 (a weight of 1) with the default spread locate the mass to a median 0.07 (the
linearised a+b late-fade model's: 0.08), so the defaults accept a faint but compact dot and
reject flecks and streaks. Positions in frames that do not draw an object are set to NaN, and the plan is then
scored as the recipe scores it (``plan_state_error``, ``contact_free_moves`` with the recipe's
default tolerances): a step is checked only when both frames draw both objects ("drawn").
A block that cross-fades to its goal is split between two places, so it is not "drawn" in the
frames where it jumps; "mass_drawn" therefore asks only the mass to be drawn and takes the
block wherever its colour is found, as the recipe does.

The plans are the recipe's: for each of the first ``--trajectories`` held-out trajectories,
the model's codes of its first and last frame are interpolated (lerp) over as many points as
the trajectory has frames and decoded (``decode_path``). Rows: the expert's frames, and for
each run folder the linearised (``pixels-lin-lat64-lerp-seed*``) and plain
(``pixels-vae-lat64-lerp-seed*``) image models found in its ``models/``. The "any" columns
reproduce the recipe's ``plans`` table (a check); the "drawn" columns are the new score.

    PYTHONPATH=$PWD python tools/studies/linearised/disc_contact.py RUN_DIR [RUN_DIR ...] \\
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
    object_spread,
    plan_state_error,
)
from trl_staterep.modules import load_decoder, load_encoder
from trl_staterep.planning.interpolation import decode_path
from trl_staterep.transforms.image import to_float_chw

#: A rendered 64 px frame's colour weight and RMS spread (median over the held-out frames).
RENDERED = {"mass": (12.0, 0.12), "block": (52.0, 0.26)}


def drawn(images, min_weight: float, max_spread: float) -> np.ndarray:
    """``[N, 2]`` bool: the frame draws the mass / the block (see the module docstring)."""
    s = object_spread(images)
    out = np.zeros_like(s["weight"], dtype=bool)
    for k, name in enumerate(("mass", "block")):
        w, sp = RENDERED[name]
        out[:, k] = (s["weight"][:, k] >= min_weight * w) & (s["spread"][:, k] <= max_spread * sp)
    return out


def score(plans: list[tuple[np.ndarray, np.ndarray, torch.Tensor]], kw: dict) -> dict:
    """Recipe-style table row from ``(located [K, 4], drawn [K, 2], expert states)`` per plan."""
    out = {}
    for mode in ("any", "drawn", "mass_drawn"):
        rows = []
        for loc, ok, states in plans:
            p = loc.copy()
            if mode in ("drawn", "mass_drawn"):
                p[~ok[:, 0], :2] = np.nan
            if mode == "drawn":
                p[~ok[:, 1], 2:] = np.nan
            err = plan_state_error(p, states)
            mv = contact_free_moves(p, **kw)
            both = np.isfinite(p).all(1)
            rows.append({**err, **mv, "frames": len(p), "both": int(both.sum())})
        moves = sum(r["moves"] for r in rows)
        invalid = sum(r["invalid"] for r in rows)
        out[mode] = {
            "mass_error": float(np.nanmean([r["mass"] for r in rows])),
            "block_error": float(np.nanmean([r["block"] for r in rows])),
            "mass_found": float(np.mean([r["mass_valid"] for r in rows])),
            "block_found": float(np.mean([r["block_valid"] for r in rows])),
            "frames": int(sum(r["frames"] for r in rows)),
            "frames_with_both": int(sum(r["both"] for r in rows)),
            "steps": int(sum(r["frames"] - 1 for r in rows)),
            "steps_checked": int(sum(r["steps"] for r in rows)),
            "plans_checked": int(sum(r["steps"] > 0 for r in rows)),
            "block_moves": moves,
            "moves_without_contact": invalid,
            "without_contact_fraction": invalid / moves if moves else float("nan"),
        }
    # Where in the plan the mass is drawn: the share of frames in each third of the plan.
    thirds = [[], [], []]
    for _, ok, _ in plans:
        pos = np.linspace(0.0, 1.0, len(ok))
        for k, (lo, hi) in enumerate(((0, 1 / 3), (1 / 3, 2 / 3), (2 / 3, 1.01))):
            thirds[k] += list(ok[(pos >= lo) & (pos < hi), 0])
    out["drawn"]["mass_drawn_by_third"] = [float(np.mean(t)) for t in thirds]
    return out


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="recipe run folders (with models/)")
    ap.add_argument("--labels", nargs="*")
    ap.add_argument("--data", default="/work/lin64_runs/datasets/linearised")
    ap.add_argument("--trajectories", type=int, default=50)
    ap.add_argument("--min-weight", type=float, default=0.08, help="of a rendered object's")
    ap.add_argument("--max-spread", type=float, default=2.0, help="x a rendered object's")
    ap.add_argument("--move-tolerance", type=float, default=0.02)
    ap.add_argument("--contact-margin", type=float, default=0.1)
    ap.add_argument("--json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    labels = args.labels or [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        raise SystemExit(f"--labels: {len(labels)} given for {len(args.runs)} runs")
    kw = {"move_tolerance": args.move_tolerance, "contact_margin": args.contact_margin}
    trajs = trajectories(split64(args.data, "test"), args.trajectories)
    results = {"settings": vars(args), "rows": []}

    def report(label: str, row: dict) -> None:
        results["rows"].append({"label": label, **row})
        a, d, m = row["any"], row["drawn"], row["mass_drawn"]
        print(
            f"{label}: any: mass err {a['mass_error']:.3f}, found {a['mass_found']:.3f}, "
            f"without contact {a['without_contact_fraction']:.3f} of {a['block_moves']} moves "
            f"({a['steps_checked']}/{a['steps']} steps) | drawn: mass err {d['mass_error']:.3f}, "
            f"mass drawn {d['mass_found']:.3f}, block drawn {d['block_found']:.3f}, both in "
            f"{d['frames_with_both']}/{d['frames']} frames, by plan third "
            f"{'/'.join(f'{x:.2f}' for x in d['mass_drawn_by_third'])}, without contact "
            f"{d['without_contact_fraction']:.3f} of {d['block_moves']} moves "
            f"({d['steps_checked']} steps, {d['plans_checked']} plans) | mass drawn: without "
            f"contact {m['without_contact_fraction']:.3f} of {m['block_moves']} moves "
            f"({m['steps_checked']} steps, {m['plans_checked']} plans)",
            flush=True,
        )

    expert = [
        (locate_objects(px), drawn(px, args.min_weight, args.max_spread), s) for s, px in trajs
    ]
    report("expert frames", score(expert, kw))
    for run, label in zip(args.runs, labels, strict=True):
        for folder in sorted((Path(run) / "models").glob("pixels-*-lat*-lerp-seed*")):
            path = folder / "encoder.pt"
            if not path.exists():
                print(f"{label}/{folder.name}: no encoder.pt, skipped")
                continue
            enc, dec = load_encoder(path).eval(), load_decoder(path).eval()
            plans = []
            for s, px in trajs:
                z = enc(to_float_chw(px[[0, -1]], key="pixels"))
                imgs = decode_path(dec, z[0], z[1], len(px), "lerp")
                plans.append(
                    (locate_objects(imgs), drawn(imgs, args.min_weight, args.max_spread), s)
                )
            report(f"{label}/{folder.name}", score(plans, kw))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
        print(f"json: {args.json}")


if __name__ == "__main__":
    main()
