"""Session 12 (issue 15): merge the ceilings and candidate outputs into
``results/ppo_vae_encoders_s12.json`` and print the markdown rows of the results file.

    python tools/studies/ppo_vae_encoders/s12_tables.py
"""

import json
from pathlib import Path

S12 = Path("results/ppo_vae_encoders/s12")
RUNS = Path("runs/compare_encoders_s12")
PROBES = ("r2_ee_xy", "r2_gripper_height", "r2_nearest_object", "r2_under_gripper")


def fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"


def main() -> None:
    merged: dict = {"ceilings": {}, "candidates": {}}
    for name in (
        "ceilings_supervised_pca.json",
        "ceilings_vae.json",
        "ceilings_supervised_e40.json",
    ):
        path = S12 / name
        if path.exists():
            merged["ceilings"][name.removesuffix(".json")] = json.loads(path.read_text())
    for path in sorted(RUNS.glob("s12_*.json")):
        merged["candidates"][path.stem] = json.loads(path.read_text())["encoders"][path.stem]
        train = RUNS / path.stem / "screen.json"
        if train.exists():
            info = json.loads(train.read_text())
            keep = (
                "candidate",
                "train_time_s",
                "frames",
                "epochs",
                "steps",
                "final",
                "stopped",
                "epoch_losses",
            )
            (S12 / f"{path.stem}_train.json").write_text(
                json.dumps({k: info.get(k) for k in keep}, indent=2)
            )
    Path("results/ppo_vae_encoders_s12.json").write_text(json.dumps(merged, indent=2))

    print("## probes: linear / kNN / MLP (and linear, kNN at 2x probe frames)")
    print("| representation | " + " | ".join(p[3:] for p in PROBES) + " |")
    for file, out in merged["ceilings"].items():
        for rep, row in out["rows"].items():
            cells = []
            for p in PROBES:
                lin = row["linear"][p]
                knn = row.get("knn", {}).get(p + "_knn")
                mlp = row.get("mlp", {}).get(p + "_mlp")
                l2 = row.get("linear_2x", {}).get(p)
                k2 = row.get("knn_2x", {}).get(p)
                cells.append(f"{fmt(lin)} / {fmt(knn)} / {fmt(mlp)} (2x: {fmt(l2)} / {fmt(k2)})")
            print(f"| {rep} [{file}] | " + " | ".join(cells) + " |")
    print("\n## candidates")
    for name, r in merged["candidates"].items():
        train = json.loads((S12 / f"{name}_train.json").read_text())
        cells = [fmt(r.get(p)) for p in PROBES]
        nl = [f"{fmt(r.get(p + '_knn'))} / {fmt(r.get(p + '_mlp'))}" for p in PROBES]
        print(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {fmt(r.get('r2_objects'))} | {r['mse']:.4f} | {train['final']['kl']:.1f} | "
            f"{train['train_time_s'] / 60:.1f} min, {len(train['epoch_losses'])} epochs "
            f"({train['stopped']}) | " + " | ".join(nl) + " |"
        )


if __name__ == "__main__":
    main()
