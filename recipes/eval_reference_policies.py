"""Reference rows for write-up 001's table: a uniform random policy and the scripted grasp.

Neither learns, so there is no training budget: each (policy, seed) is 100 episodes on the
training objects and 100 on the test split, scored like the PPO runs' evaluation stage
(mean episode reward = grasp success rate, Wilson interval). The env is KukaGrasp as in
``recipes/configs/ppo_vae/env/kuka.yaml`` (write-up 001: no height hack, 20 steps, 48 px).

Usage::

    python recipes/eval_reference_policies.py --policies random scripted --seeds 0 1 2 \\
        --episodes 100 --out results/ppo_vae_reference.json

Seed ``s`` seeds the env once before its first episode with ``1_000_000 + 1000 * s`` (the
recipe's ``eval.seed`` is 1_000_000) and the random policy's action stream with ``s``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from omegaconf import OmegaConf

import trl_staterep.envs  # noqa: F401  (registers the env ids)
from trl_staterep.envs.factory import resolve_env_id
from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy
from trl_staterep.rl.evaluation import evaluate_gym_policy

ENV_CONFIG = Path(__file__).parent / "configs" / "ppo_vae" / "env" / "kuka.yaml"
EVAL_SEED = 1_000_000


class RandomPolicy:
    """Uniform actions from the env's action space, from its own seeded stream."""

    def __init__(self, space: gym.spaces.Box, seed: int) -> None:
        self.space, self.rng = space, np.random.default_rng(seed)

    def __call__(self, obs, info) -> np.ndarray:
        return self.rng.uniform(self.space.low, self.space.high).astype(self.space.dtype)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--policies", nargs="+", default=["random", "scripted"], choices=["random", "scripted"]
    )
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    for flag, values in (("--seeds", args.seeds), ("--policies", args.policies)):
        if len(set(values)) != len(values):  # the rows of a repeat appeared twice
            ap.error(f"{flag} repeats a value: {values}")
    if args.out.is_dir():  # found only after the first evaluation otherwise
        ap.error(f"--out {str(args.out)!r} is a folder; give a JSON file path")
    cfg = OmegaConf.load(ENV_CONFIG)
    out: dict = {"env": OmegaConf.to_container(cfg), "episodes": args.episodes, "runs": []}
    for name in args.policies:
        for seed in args.seeds:
            for split, extra in (("train", {}), ("test", dict(cfg.test_kwargs))):
                env = gym.make(
                    resolve_env_id(cfg.name), image_size=cfg.image_size, **cfg.kwargs, **extra
                )
                policy = (
                    RandomPolicy(env.action_space, seed)
                    if name == "random"
                    else ScriptedGraspPolicy()
                )
                t0 = time.perf_counter()
                res = evaluate_gym_policy(
                    env,
                    policy,
                    args.episodes,
                    seed=EVAL_SEED + 1000 * seed,
                    success_threshold=cfg.success_threshold,
                    progress=True,
                )
                env.close()
                row = {
                    "policy": name,
                    "seed": seed,
                    "split": split,
                    "wall_s": round(time.perf_counter() - t0, 1),
                    **res.to_dict(),
                }
                out["runs"].append(row)
                print(
                    f"{name} seed {seed} {split}: success {res.success_rate:.3f} "
                    f"(95% CI {res.success_ci[0]:.3f}-{res.success_ci[1]:.3f}), "
                    f"mean length {res.mean_length:.1f}, {row['wall_s']} s"
                )
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
