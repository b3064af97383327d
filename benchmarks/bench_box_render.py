"""BoxStacking renderer throughput (images/s per size and view, one core) and the montage.

The issue's bar is >= 200 images/s at 64x64 on one core. The process is pinned to one CPU
core (where the OS allows it) so the figure is per core, whatever the machine.

Usage::

    python benchmarks/bench_box_render.py                      # 64, 128, 256 px
    python benchmarks/bench_box_render.py --sizes 64 --seconds 3
    python benchmarks/bench_box_render.py --montage docs/box_stacking_montage.png

The montage shows the 12 states (columns, in ``STATES`` order) from the three views (rows)
at 64x64, each drawn with fresh nuisance and upscaled 2x without interpolation, then two
states from all three views at 256x256.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from trl_staterep.envs.box_render import VIEWS, BoxStackingRenderer
from trl_staterep.envs.box_stacking import STATES


def _pin_one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    return "not pinned (no sched_setaffinity)"


def bench(sizes: list[int], seconds: float, shadows: bool) -> list[dict]:
    rows = []
    for size in sizes:
        renderer = BoxStackingRenderer(size, shadows=shadows)
        rng = np.random.default_rng(0)
        for view in VIEWS:
            for k in range(5):  # warm-up
                renderer.render(STATES[k], view, rng)
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds:
                renderer.render(STATES[n % len(STATES)], view, rng)
                n += 1
            rate = n / (time.perf_counter() - start)
            rows.append({"image_size": size, "view": view, "images_per_s": rate, "n": n})
            print(f"{size:>4}x{size:<4} {view:<6} {rate:8.1f} images/s  ({n} images)", flush=True)
        renderer.close()
    return rows


def bench_dataset(n_pairs: int) -> float:
    from trl_staterep.data.box_stacking import make_box_stacking_dataset

    start = time.perf_counter()
    make_box_stacking_dataset("D_m", n_pairs=n_pairs, image_size=64, progress=False)
    rate = n_pairs / (time.perf_counter() - start)
    print(f"D_m dataset at 64x64, in memory: {rate:.1f} pairs/s ({n_pairs} pairs)")
    return rate


def montage(path: str, seed: int = 0) -> None:
    from PIL import Image, ImageDraw

    rng = np.random.default_rng(seed)
    small = BoxStackingRenderer(64)
    scale, tile, label_h = 2, 128, 14
    grid_w = tile * len(STATES)
    big_states = [(2, 1, 1), (0, 3, 1)]
    height = label_h + len(VIEWS) * (tile + label_h) + label_h + 256
    canvas = Image.new("RGB", (max(grid_w, 256 * 6), height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    y = 0
    for c, s in enumerate(STATES):
        draw.text((c * tile + 40, y + 1), str(s), fill=(0, 0, 0))
    y += label_h
    for view in VIEWS:
        draw.text((4, y + 1), f"{view} (64x64, shown 2x)", fill=(0, 0, 0))
        y += label_h
        for c, s in enumerate(STATES):
            img = small.render(s, view, rng).repeat(scale, 0).repeat(scale, 1)
            canvas.paste(Image.fromarray(img), (c * tile, y))
        y += tile
    small.close()
    big = BoxStackingRenderer(256)
    draw.text(
        (4, y + 1),
        "256x256: " + ", ".join(f"{s} {v}" for s in big_states for v in VIEWS),
        fill=(0, 0, 0),
    )
    y += label_h
    x = 0
    for s in big_states:
        for view in VIEWS:
            canvas.paste(Image.fromarray(big.render(s, view, rng)), (x, y))
            x += 256
    big.close()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    canvas.save(path)
    print(f"montage written to {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument("--seconds", type=float, default=2.0, help="time per size and view")
    parser.add_argument("--shadows", action="store_true")
    parser.add_argument("--dataset-pairs", type=int, default=500, help="0 skips it")
    parser.add_argument("--montage", default=None, help="also write the montage PNG here")
    parser.add_argument("--json", default=None, help="write the figures as JSON here")
    args = parser.parse_args()

    print(_pin_one_core())
    rows = bench(args.sizes, args.seconds, args.shadows)
    at64 = [r["images_per_s"] for r in rows if r["image_size"] == 64]
    if at64:
        worst = min(at64)
        print(f"64x64 slowest view: {worst:.1f} images/s (target >= 200: {worst / 200:.1f}x)")
    pairs = bench_dataset(args.dataset_pairs) if args.dataset_pairs > 0 else None
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"render": rows, "dataset_pairs_per_s_64": pairs}, f, indent=2)
    if args.montage:
        montage(args.montage)


if __name__ == "__main__":
    main()
