"""Session 13 (issue 15 step 2): merge the grid cells of ``grid_s13.py`` into
``results/ppo_vae_encoders_grid_s13.json``, draw the heat maps beside write-up 001's figure-8
reward grid (linear probe and MLP probe) and print the markdown tables of the results file.

    python tools/studies/ppo_vae_encoders/s13_grid.py

It reads the per-cell outputs (``<runs>/<cell>.json`` and each cell's ``screen.json``), so it
re-probes nothing. The heat maps show the 1-epoch grid (``runs/compare_encoders_s13_grid_e1``);
the cells trained for 2 epochs (``runs/compare_encoders_s13_grid``, the first measurement of
a cell's cost) are a second table.
"""

import importlib.util
import json
from pathlib import Path

RUNS = {
    "e1": Path("runs/compare_encoders_s13_grid_e1"),
    "e2": Path("runs/compare_encoders_s13_grid"),
}
OUT = Path("results/ppo_vae_encoders_grid_s13.json")
PNG = Path("results/ppo_vae_encoders_grid_s13.png")
PNG_MLP = Path("results/ppo_vae_encoders_grid_s13_mlp.png")
PROBES = ("r2_ee_xy", "r2_gripper_height", "r2_nearest_object", "r2_under_gripper")


def load_recipe():
    spec = importlib.util.spec_from_file_location(
        "compare_encoders_recipe", Path("recipes/compare_encoders.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def load_cells(runs: Path) -> dict[str, dict]:
    rows: dict[str, dict] = {}
    for path in sorted(runs.glob("grid_*.json")):
        row = json.loads(path.read_text())["encoders"][path.stem]
        info = json.loads((runs / path.stem / "screen.json").read_text())
        row.update(
            epochs=len(info.get("epoch_losses") or []),
            stopped=info.get("stopped"),
            kl=(info.get("final") or {}).get("kl"),
            # the mean posterior std in the last epoch (1: the dimensions sit at the prior)
            posterior_std=(info.get("final") or {}).get("latent_scale"),
            final_loss=info.get("final_loss"),
            candidate=info.get("candidate"),
        )
        rows[path.stem] = row
    return rows


def table(screen, rows: dict[str, dict]) -> None:
    ref = screen.writeup_figure8()
    print(
        "| latent | beta | ee xy (lin / MLP) | height (lin / MLP) | nearest obj (lin / MLP) | "
        "under (lin / MLP) | MSE | KL | posterior std | epochs, train s | write-up reward |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for lat in screen.GRID_LATENTS:
        for beta in screen.GRID_BETAS:
            r = rows.get(screen.grid_name(lat, beta))
            if r is None:
                continue
            cells = [f"{fmt(r.get(p))} / {fmt(r.get(p + '_mlp'))}" for p in PROBES]
            kl = "-" if r.get("kl") is None else f"{r['kl']:.1f}"
            print(
                f"| {lat} | {beta:g} | "
                + " | ".join(cells)
                + f" | {r['mse']:.4f} | {kl} | {fmt(r.get('posterior_std'))}"
                f" | {r['epochs']}, {r['train_time_s']:.0f} |"
                f" {fmt(ref.get((lat, beta)))} |"
            )


def main() -> None:
    screen = load_recipe()
    cells = {tag: load_cells(runs) for tag, runs in RUNS.items()}
    rows = cells["e1"]
    if not rows:
        raise SystemExit(f"no finished grid cell under {RUNS['e1']}")
    OUT.write_text(json.dumps({"cells_1_epoch": rows, "cells_2_epochs": cells["e2"]}, indent=2))
    screen.grid_heatmap(rows, PNG, ("r2_gripper_height", "r2_ee_xy", "r2_nearest_object"))
    screen.grid_heatmap(
        rows, PNG_MLP, ("r2_gripper_height_mlp", "r2_ee_xy_mlp", "r2_nearest_object_mlp")
    )
    print(f"wrote {OUT}, {PNG}, {PNG_MLP} ({len(rows)} cells)")

    print("\n### 1 epoch a cell")
    table(screen, rows)
    print("\n### 2 epochs a cell")
    table(screen, cells["e2"])


if __name__ == "__main__":
    main()
