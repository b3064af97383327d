"""Frozen-encoder inference with contiguous vs channels-last weights, on CPU.

Why ``EncoderTransform`` re-lays a frozen encoder's weights in the layout the encoder
declares (``inference_memory_format``): the conv family runs faster channels-last at every
batch size, ResNet-18 (batch norm, 3x3 convs) only at batch 1. The two layouts of one
encoder run interleaved in one process (``--rounds`` rounds, best of each kept); the
printed ratio is contiguous time / channels-last time (> 1: channels-last is faster).

Run: ``python benchmarks/bench_memory_format.py --families conv resnet18 --batch 1 4 64 1024``
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import torch

from trl_staterep.modules.builder import build_encoder


def _ms_per_call(module: torch.nn.Module, x: torch.Tensor, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        module(x)
    return (time.perf_counter() - t0) / calls * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--families", nargs="+", default=["conv", "resnet18"])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 2, 4, 16, 64, 256, 1024])
    parser.add_argument("--image-size", type=int, default=48)
    parser.add_argument("--latent-dim", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for family in args.families:
        torch.manual_seed(0)
        cfg = {"family": family, "latent_dim": args.latent_dim, "image_size": args.image_size}
        contiguous = build_encoder(cfg).eval().requires_grad_(False)
        channels_last = copy.deepcopy(contiguous).to(memory_format=torch.channels_last)
        for batch in args.batch:
            x = torch.rand(batch, 3, args.image_size, args.image_size)
            calls = max(1, 256 // batch)
            times: dict[str, list[float]] = {"contiguous": [], "channels_last": []}
            with torch.no_grad():
                diff = (contiguous(x) - channels_last(x)).abs().max().item()
                for _ in range(args.rounds):
                    times["contiguous"].append(_ms_per_call(contiguous, x, calls))
                    times["channels_last"].append(_ms_per_call(channels_last, x, calls))
            row = {
                "family": family,
                "batch": batch,
                "max_abs_diff": diff,
                **{f"{k}_ms": min(v) for k, v in times.items()},
            }
            row["ratio"] = row["contiguous_ms"] / row["channels_last_ms"]
            rows.append(row)
            print(
                f"{family:9s} batch {batch:5d}  contiguous {row['contiguous_ms']:9.3f} ms  "
                f"channels-last {row['channels_last_ms']:9.3f} ms  ratio {row['ratio']:.2f}x  "
                f"(max |diff| {diff:.1e})",
                flush=True,
            )
    if args.json:
        from trl_staterep.loggers import code_version

        with open(args.json, "w") as f:
            json.dump({"rows": rows, "threads": args.threads, **code_version()}, f, indent=2)


if __name__ == "__main__":
    main()
