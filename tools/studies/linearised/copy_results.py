"""Copy a recipes/linearised.py run's report, a slim summary and chosen figures into results/.

    python tools/studies/linearised/copy_results.py runs/linearised/multitask-32px-seed0 \
        results/linearised/multitask --suffix _32px --figures linearised_multitask_plan_strip_box_0

The summary drops the per-trajectory lists of the multitask cells (and the read-out states of
every plan), keeping the tables; PNGs are saved with a 256-colour palette to keep git small.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from PIL import Image


def slim(obj):
    if isinstance(obj, dict):
        return {k: slim(v) for k, v in obj.items() if k not in ("cells", "plan_states")}
    if isinstance(obj, list):
        return [slim(v) for v in obj]
    return obj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("dest", type=Path)
    ap.add_argument("--suffix", default="")
    ap.add_argument("--figures", nargs="*", default=[])
    args = ap.parse_args()
    args.dest.mkdir(parents=True, exist_ok=True)
    report = (args.run / "report.md").read_text()
    (args.dest / f"report{args.suffix}.md").write_text(report)
    summary = slim(json.loads((args.run / "summary.json").read_text()))
    (args.dest / f"summary{args.suffix}.json").write_text(json.dumps(summary, indent=1) + "\n")
    for name in args.figures:
        img = Image.open(args.run / "media" / f"{name}.png").convert("RGB")
        out = args.dest / f"{name.removeprefix('linearised_')}{args.suffix}.png"
        img.quantize(256).save(out, optimize=True)
        print(out, out.stat().st_size)


if __name__ == "__main__":
    main()
