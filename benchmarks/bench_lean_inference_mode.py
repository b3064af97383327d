"""Lean collection in ``torch.inference_mode()`` against ``no_grad`` alone (session 13).

In one process, two ``LeanCollector`` s on the same env and seeds, one with
``inference_mode=False`` (the env steps under ``no_grad`` only, as in session 12) and one with
the default ``inference_mode=True``. Each round both collect one batch from the same RNG seed,
in alternating order, timed in process CPU time, and the two batches are compared with
``torch.equal`` on every key (the run stops at the first difference). Envs: PointMassPush on
its 8-D state (``pointmass``) or rendered at 64 px through a frozen conv ``EncoderTransform``
(``pointmass_pixels``), with 1 or more copies.

    PYTHONPATH=$PWD python benchmarks/bench_lean_inference_mode.py --env pointmass --envs 1 --rounds 7
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch


def make(env_name: str, n: int, inference: bool):
    from torchrl.envs import TransformedEnv

    from trl_staterep.envs import make_env
    from trl_staterep.modules import build_encoder
    from trl_staterep.rl.collection import add_episode_stats
    from trl_staterep.rl.lean import LeanCollector
    from trl_staterep.rl.models import make_ppo_models
    from trl_staterep.transforms import EncoderTransform

    kw = {"num_workers": n, "parallel": False} if n > 1 else {}
    if env_name == "pointmass":
        env = make_env("PointMassPush", pixels=False, **kw)
        key = "observation"
    else:
        torch.manual_seed(1)
        enc = build_encoder({"family": "conv", "latent_dim": 10, "image_size": 64})
        env = TransformedEnv(
            make_env("PointMassPush", image_size=64, **kw),
            EncoderTransform(enc.eval().requires_grad_(False), in_keys=["pixels"]),
        )
        key = "latent"
    env = add_episode_stats(env)
    torch.manual_seed(0)
    actor = make_ppo_models(env, "frozen", latent_key=key).actor
    col = LeanCollector(env, actor, frames_per_batch=2048, total_frames=10**9)
    col.inference_mode = inference
    col.set_seed(0)
    col.reset()
    return col


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", choices=["pointmass", "pointmass_pixels"], default="pointmass")
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cols = {m: make(args.env, args.envs, m) for m in (False, True)}
    times: dict[bool, list[float]] = {False: [], True: []}
    for r in range(args.rounds):
        out = {}
        for m in (False, True) if r % 2 == 0 else (True, False):
            torch.manual_seed(r)
            t0 = time.process_time()
            out[m] = cols[m].rollout()
            times[m].append(time.process_time() - t0)
        a, b = out[False], out[True]
        for k in a.keys(True, True):
            if not torch.equal(a.get(k), b.get(k)):
                raise SystemExit(f"round {r + 1}: the batches differ at {k!r}")
        if any(v.is_inference() for v in b.values(True, True)):
            raise SystemExit(f"round {r + 1}: the batch holds an inference tensor")
        print(
            f"round {r + 1}: no_grad {times[False][-1]:.3f} s, inference_mode "
            f"{times[True][-1]:.3f} s per 2048 frames; the same batch",
            flush=True,
        )
    ratios = [a / b for a, b in zip(times[False], times[True], strict=True)]
    summary = {
        "env": args.env,
        "envs": args.envs,
        "rounds_s": {"no_grad": times[False], "inference_mode": times[True]},
        "median_s": {
            "no_grad": statistics.median(times[False]),
            "inference_mode": statistics.median(times[True]),
        },
        "speedup_median_round": statistics.median(ratios),
        "load": os.getloadavg(),
    }
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    main()
