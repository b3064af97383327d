"""Collection levers of issue 16, one at a time: frames/s of ``train_ppo``'s collector and
whether each lever leaves the collected batch bit-identical.

The loop is the one ``train_ppo`` builds (``make_collector`` on an ``EpisodeStatsEnvFactory``
env, the frozen-encoder ``latent`` actor of ``make_ppo_models``, seeded and reset the same
way), on the zero-cost synthetic env of ``bench_ppo_sb3.py`` or PointMassPush. Each variant
changes one thing; every round runs every variant once (interleaved, so load from other
processes hits them alike), and the ratio to ``base`` is taken per round, median reported.
``identical`` compares every tensor of the first collected batch with ``base``'s.

Run: ``python benchmarks/bench_collect_levers.py --env synthetic --num-envs 1 --frames 2048``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_ppo_sb3 as sb3b  # noqa: E402

from trl_staterep.rl.collection import EpisodeStatsEnvFactory, make_collector  # noqa: E402
from trl_staterep.rl.config import PPOConfig  # noqa: E402
from trl_staterep.rl.models import make_ppo_models  # noqa: E402


def collect(env: str, num_envs: int, frames: int, fpb: int, collector_kwargs: dict):
    """(frames/s, first batch) of one seeded collection run."""
    env_fn = EpisodeStatsEnvFactory(
        sb3b.TorchRLEnvFn(env, sb3b.frozen_encoder(size=sb3b.image_size(env)), num_envs)
    )
    key = "latent" if sb3b.has_encoder(env) else "observation"
    torch.manual_seed(0)
    models = make_ppo_models(env_fn(), "latent", latent_key=key)
    cfg = PPOConfig(total_frames=frames, frames_per_batch=fpb, minibatch_size=fpb)
    collector = make_collector(
        env_fn, models.actor, cfg, torch.device("cpu"), frames, **collector_kwargs
    )
    collector.set_seed(0)
    collector.reset()
    first = None
    n = 0
    t0 = time.perf_counter()
    for data in collector:
        n += data.numel()
        if first is None:
            first = data.clone()
    fps = n / (time.perf_counter() - t0)
    collector.shutdown()
    return fps, first


def same(a, b) -> tuple[bool, list[str], list[str]]:
    """(every common tensor equal, keys on one side only, common keys whose values differ)."""
    ka = set(a.keys(True, True))
    kb = set(b.keys(True, True))
    differ = sorted(str(k) for k in ka & kb if not torch.equal(a.get(k), b.get(k)))
    return not differ, sorted(map(str, ka ^ kb)), differ


# ``base`` is the default collector (the ProbabilisticActor itself); each other variant
# adds one lever to it.
VARIANTS = {
    "base": {},
    "trust_policy": {"trust_policy": True},
    "no_traj_ids": {"track_traj_ids": False},
    "compile_policy": {"compile_policy": True},
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="synthetic", choices=sb3b.ENVS)
    p.add_argument("--num-envs", type=int, default=1)
    p.add_argument("--frames", type=int, default=2048)
    p.add_argument("--frames-per-batch", type=int, default=1024)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS))
    p.add_argument("--json", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    fps: dict[str, list[float]] = {v: [] for v in args.variants}
    firsts = {}
    for r in range(args.rounds):
        for v in args.variants:
            f, first = collect(
                args.env, args.num_envs, args.frames, args.frames_per_batch, VARIANTS[v]
            )
            fps[v].append(f)
            firsts.setdefault(v, first)
            print(f"round {r + 1} {v:16s} {f:8.1f} frames/s", flush=True)
    out = {}
    for v in args.variants:
        ratios = [a / b for a, b in zip(fps[v], fps["base"], strict=True)]
        ident, diff_keys, differ = same(firsts[v], firsts["base"])
        out[v] = {
            "fps": fps[v],
            "ratio_per_round": ratios,
            "ratio_median": statistics.median(ratios),
            "identical": ident,
            "keys_differing": diff_keys,
            "values_differing": differ,
        }
        print(
            f"{v:16s} median ratio {out[v]['ratio_median']:.3f}x  identical={ident} "
            f"keys only on one side: {diff_keys}; values differ: {differ}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "variants": out}, indent=2))


if __name__ == "__main__":
    main()
