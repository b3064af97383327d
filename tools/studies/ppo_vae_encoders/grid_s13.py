"""Session 13 (issue 15 step 2): write-up 001's latent x beta grid in one process.

The best recipe of the screen (``s13_edges5_long`` of
``results/ppo_vae_encoders_candidates_s13.yaml``: conv 32, edges x5) for every cell, on
session 10's frames, with the episodes that ``--holdout 0.2`` keeps for probing. It is
``recipes/compare_encoders.py --grid s13_edges5_long --only <cell> --nonlinear mlp ...`` cell
by cell, but it loads the 21k frames once (a minute each on the shared CPU) instead of once
a cell. Cells go latent 10 first, then the ends and the middle of the latent axis (10, 2,
100, 25, 1000, 1, 5, 3, 4, 7), all three betas of a latent before the next, so a grid
stopped early still spans both axes. Each cell: ``--epochs`` epochs (at most ``--budget-s``
seconds of training), then the linear and MLP probes and a reconstruction grid, written to
``<runs>/<cell>.json`` (the form ``compare_encoders.py --out`` writes). Resumable: a cell
with its JSON is skipped, a stopped one resumes from its last epoch. Before each cell, once
queue A (``tools/studies/ppo_vae/runs_s13.sh``) has trained ``s13_edges5_long``, it probes
that encoder with the kNN and MLP probes too (once).

    python tools/studies/ppo_vae_encoders/grid_s13.py --epochs 1 --budget-s 150 --stop 17:45
    python tools/studies/ppo_vae_encoders/s13_grid.py --runs runs/compare_encoders_s13_grid_e1
"""

import argparse
import datetime as dt
import importlib.util
import json
import time
from pathlib import Path

import torch

F = [
    Path("datasets/enc10/KukaGrasp_scripted_48px_3319_seed0"),
    Path("datasets/enc10/KukaGrasp_random_48px_18088_seed0"),
]
CANDS = Path("results/ppo_vae_encoders_candidates_s13.yaml")
BEST = "s13_edges5_long"
BEST_RUNS = Path("runs/compare_encoders_s13")
BEST_OUT = Path("results/ppo_vae_encoders/s13/s13_edges5_long.json")


def load_recipe():
    spec = importlib.util.spec_from_file_location(
        "compare_encoders_recipe", Path("recipes/compare_encoders.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def log(msg: str) -> None:
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    print(f"== {dt.datetime.now(dt.UTC):%H:%M:%S} load {load}: {msg}", flush=True)


def write(path: Path, rows: dict, probes: dict, holdout: float, train_frames: int) -> None:
    out = {
        "frames": [str(p) for p in F],
        "n": probes["n"],
        "reference": None,
        "holdout": holdout,
        "train_frames": train_frames,
        "encoders": rows,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, required=True, help="epochs per cell")
    ap.add_argument("--budget-s", type=float, required=True, help="training seconds per cell")
    ap.add_argument("--stop", default="23:59", help="UTC HH:MM after which no cell starts")
    ap.add_argument("--runs", type=Path, default=Path("runs/compare_encoders_s13_grid_e1"))
    ap.add_argument("--figures", type=Path, default=Path("results/ppo_vae_encoders/s13/grid"))
    ap.add_argument("--holdout", type=float, default=0.2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    stop = dt.time.fromisoformat(args.stop)
    screen = load_recipe()

    log("loading frames")
    train_td, test_td = screen.load_frames(F, args.holdout)
    probes = screen.probe_set(test_td, 4000, args.holdout)
    cands = screen.load_candidates(CANDS)
    base = screen.grid_base(cands[BEST], args.epochs, args.budget_s)
    grid = screen.grid_candidates(base, list(screen.GRID_LATENTS), list(screen.GRID_BETAS))
    log(f"{len(train_td)} training frames, {probes['n']} probe frames; {len(grid)} cells")

    def probe_best() -> None:
        enc = BEST_RUNS / BEST / "encoder.pt"
        if BEST_OUT.exists() or not (BEST_RUNS / BEST / "screen.json").exists():
            return
        log(f"probing {BEST} (linear, kNN, MLP)")
        t0 = time.perf_counter()
        _, row = screen.probe_encoder(enc, probes, ["knn", "mlp"], BEST_OUT.parent, BEST)
        row["train_time_s"] = json.loads((BEST_RUNS / BEST / "screen.json").read_text())[
            "train_time_s"
        ]
        write(BEST_OUT, {BEST: row}, probes, args.holdout, len(train_td))
        log(f"{BEST} probed in {time.perf_counter() - t0:.0f} s -> {BEST_OUT}")

    for name, cand in grid.items():
        probe_best()
        out = args.runs / f"{name}.json"
        if out.exists():
            continue
        if dt.datetime.now(dt.UTC).time() >= stop:
            log(f"stop time {args.stop} reached")
            break
        log(f"{name}: training")
        t0 = time.perf_counter()
        path, seconds = screen.train_candidate(name, cand, train_td, args.runs)
        t1 = time.perf_counter()
        _, row = screen.probe_encoder(path, probes, ["mlp"], args.figures, name)
        row["train_time_s"] = seconds
        write(out, {name: row}, probes, args.holdout, len(train_td))
        log(
            f"{name}: trained {t1 - t0:.0f} s, probed {time.perf_counter() - t1:.0f} s; "
            f"xy {row['r2_ee_xy']:.2f}/{row['r2_ee_xy_mlp']:.2f} height "
            f"{row['r2_gripper_height']:.2f}/{row['r2_gripper_height_mlp']:.2f} (linear/MLP)"
        )
    probe_best()
    log("done")


if __name__ == "__main__":
    main()
