"""Mean +- sd over seeds of sections 2-4 of results/linearised.md, from recipe run folders.

Reads ``<run>/stages/{progress,interpolation,plans}.json`` of runs of ``recipes/linearised.py``
that differ only in ``seed`` and prints the markdown tables (one column per seed, then the
mean and the sample sd over the seeds). Model names lose their ``-seed<s>`` suffix so the
rows of different seeds line up.

    python tools/studies/linearised/summarize_seeds.py RUN_SEED0 RUN_SEED1 RUN_SEED2 [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path


def _stage(run: Path, name: str) -> dict | None:
    path = run / "stages" / f"{name}.json"
    return json.loads(path.read_text())["result"] if path.is_file() else None


def _name(s: str) -> str:
    return re.sub(r"-seed\d+", "", s)


def _stats(values: list[float]) -> tuple[float, float]:
    v = [x for x in values if x is not None and not math.isnan(x)]
    if not v:
        return float("nan"), float("nan")
    m = sum(v) / len(v)
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return m, sd


def _f(x: float | None, nd: int = 3) -> str:
    return "-" if x is None or math.isnan(x) else f"{x:.{nd}f}"


def collect(runs: list[Path]) -> dict[str, dict[str, list[float]]]:
    """``{table: {row | column: [value per run]}}`` for the progress, interpolation and plan tables."""
    out: dict[str, dict[str, list]] = {}

    def put(table: str, key: str, i: int, value: float | None) -> None:
        out.setdefault(table, {}).setdefault(key, [None] * len(runs))[i] = value

    for i, run in enumerate(runs):
        prog = _stage(run, "progress")
        if prog:
            for name, r in prog["models"].items():
                for col in (
                    "spearman_mean",
                    "spearman_median",
                    "spearman_min",
                    "spearman_single_push",
                    "spearman_several_pushes",
                    "falling_fraction_mean",
                ):
                    put("progress", f"{_name(name)} | {col}", i, r.get(col))
        interp = _stage(run, "interpolation")
        if interp:
            for r in interp["table"]:
                put(
                    "lerp_slerp",
                    f"{_name(r['model'])} | trained {r['trained']} | decoded {r['decoded']}",
                    i,
                    r["mse"],
                )
            for name, s in interp["norms"].items():
                for col in (
                    "mean",
                    "relative_spread",
                    "gaussian_relative_spread",
                    "skew",
                    "excess_kurtosis",
                ):
                    put("norms", f"{_name(name)} | {col}", i, s.get(col))
        plans = _stage(run, "plans")
        if plans:
            for r in plans["table"]:
                for col in (
                    "mass_error",
                    "block_error",
                    "mass_found",
                    "block_found",
                    "mass_found_ends",
                    "block_moves",
                    "without_contact_fraction",
                    "plans_with_invalid_move",
                    "contact_checked_fraction",
                ):
                    put("plans", f"{_name(r['plan'])} | {col}", i, r.get(col))
    return out


def markdown(data: dict, n: int) -> str:
    lines = []
    for table, rows in data.items():
        lines += [
            f"### {table}",
            "",
            "| row | column | " + " | ".join(f"run {i}" for i in range(n)) + " | mean | sd |",
            "|---|---|" + "---|" * (n + 2),
        ]
        for key, values in rows.items():
            row, col = key.rsplit(" | ", 1)
            nd = 4 if table == "lerp_slerp" else 3
            m, sd = _stats(values)
            lines.append(
                f"| {row} | {col} | "
                + " | ".join(_f(v, nd) for v in values)
                + f" | {_f(m, nd)} | {_f(sd, nd)} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders, one per seed")
    ap.add_argument("--json", type=Path, default=None, help="also write the values here")
    args = ap.parse_args(argv)
    missing = [str(r) for r in args.runs if not (r / "stages").is_dir()]
    if missing:
        ap.error(f"runs: no stages/ folder in {missing} (expected recipe run folders)")
    data = collect(args.runs)
    print(markdown(data, len(args.runs)))
    if args.json:
        summary = {
            t: {k: {"values": v, "mean": _stats(v)[0], "sd": _stats(v)[1]} for k, v in rows.items()}
            for t, rows in data.items()
        }
        args.json.write_text(json.dumps({"runs": [str(r) for r in args.runs], **summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
