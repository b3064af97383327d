"""Benchmark PointMassPush-v0: steps/s (state only, with 64x64 pixels) and the scripted expert.

Run:
    .venv/bin/python benchmarks/bench_point_mass.py [--steps 20000] [--episodes 100]
        [--montage docs/point_mass_montage.png] [--json results/bench_point_mass.json]

Targets (issue 2): >= 5,000 steps/s state-only and >= 2,000 steps/s with 64x64 pixels on one
core; scripted expert >= 95 % success within the 200-step limit over 100 seeded episodes.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

# One core: keep numpy's and torch's thread pools to a single thread.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

import trl_staterep.envs  # noqa: E402, F401  (registers the ids)
from trl_staterep.data.expert import ScriptedPusher  # noqa: E402
from trl_staterep.envs.point_mass import PointMassPushEnv  # noqa: E402

ENV_ID = "trl_staterep/PointMassPush-v0"


def steps_per_second(env: gym.Env, n_steps: int, render: bool, seed: int = 0) -> float:
    """Random-action steps/s, resetting at episode ends (and rendering every step if asked)."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, size=(n_steps, 2)).astype(np.float32)
    env.reset(seed=seed)
    for a in actions[:500]:  # warm-up
        env.step(a)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for i in range(n_steps):
        _, _, terminated, truncated, _ = env.step(actions[i])
        if render:
            env.render()
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - t0)


def torchrl_steps_per_second(n_steps: int) -> float:
    """Frames/s of a TorchRL ``GymEnv(from_pixels=True)`` random rollout (for scale)."""
    import torch
    from torchrl.envs import GymEnv

    torch.set_num_threads(1)
    env = GymEnv(ENV_ID, from_pixels=True, pixels_only=False, image_size=64)
    env.set_seed(0)
    env.rollout(10)  # warm-up
    t0 = time.perf_counter()
    env.rollout(n_steps, break_when_any_done=False)
    rate = n_steps / (time.perf_counter() - t0)
    env.close()
    return rate


def expert_success(n_episodes: int, seed: int = 0, max_steps: int = 200) -> dict:
    """Scripted-expert success rate; an episode ends at its first success."""
    env = PointMassPushEnv()
    policy = ScriptedPusher()
    lengths, successes = [], []
    for k in tqdm(range(n_episodes), desc="expert episodes"):
        obs, info = env.reset(seed=seed + k)
        policy.reset()
        steps, success = 0, bool(info["is_success"])
        while not success and steps < max_steps:
            obs, _, _, _, info = env.step(policy(obs))
            steps += 1
            success = bool(info["is_success"])
        successes.append(success)
        if success:
            lengths.append(steps)
    return {
        "episodes": n_episodes,
        "success_rate": float(np.mean(successes)),
        "mean_length": float(np.mean(lengths)) if lengths else float("nan"),
        "min_length": int(min(lengths)) if lengths else None,
        "max_length": int(max(lengths)) if lengths else None,
    }


def save_montage(path: Path, seeds=(0, 1, 2, 3)) -> None:
    """Observations of a few episodes: start, mid-push and goal image at 64 and 128 px."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = ["start 64", "mid-push 64", "goal 64", "start 128", "mid-push 128", "goal 128"]
    fig, axes = plt.subplots(
        len(seeds), len(columns), figsize=(2.0 * len(columns), 2.1 * len(seeds))
    )
    for row, seed in enumerate(seeds):
        images = {}
        for size in (64, 128):
            env = PointMassPushEnv(render_mode="rgb_array", image_size=size)
            policy = ScriptedPusher()
            obs, info = env.reset(seed=seed)
            frames = [env.render()]
            while not info["is_success"] and len(frames) < 201:
                obs, _, _, _, info = env.step(policy(obs))
                frames.append(env.render())
            images[f"start {size}"] = frames[0]
            images[f"mid-push {size}"] = frames[(2 * len(frames)) // 3]
            images[f"goal {size}"] = env.render_goal()
        for col, name in enumerate(columns):
            ax = axes[row, col]
            ax.imshow(images[name], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(name, fontsize=9)
            if col == 0:
                ax.set_ylabel(f"seed {seed}", fontsize=9)
    fig.suptitle("PointMassPush-v0: gold mass, red block, green goal region (L1 < 0.5)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per throughput test")
    parser.add_argument("--episodes", type=int, default=100, help="expert episodes")
    parser.add_argument("--torchrl-steps", type=int, default=2_000, help="0 skips TorchRL")
    parser.add_argument("--montage", type=Path, default=None, help="write a PNG montage here")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = parser.parse_args()

    results: dict = {}
    raw = PointMassPushEnv()
    results["state_steps_per_s_unwrapped"] = steps_per_second(raw, args.steps, render=False)
    made = gym.make(ENV_ID)
    results["state_steps_per_s_gym_make"] = steps_per_second(made, args.steps, render=False)
    pix = gym.make(ENV_ID, render_mode="rgb_array", image_size=64)
    results["pixels64_steps_per_s_gym_make"] = steps_per_second(pix, args.steps, render=True)
    if args.torchrl_steps > 0:
        results["torchrl_gymenv_pixels64_frames_per_s"] = torchrl_steps_per_second(
            args.torchrl_steps
        )
    results["expert"] = expert_success(args.episodes)

    print(
        f"state-only steps/s (unwrapped env)      : {results['state_steps_per_s_unwrapped']:9.0f}"
    )
    print(f"state-only steps/s (gym.make, TimeLimit): {results['state_steps_per_s_gym_make']:9.0f}")
    print(
        f"64x64 pixels steps/s (gym.make + render): {results['pixels64_steps_per_s_gym_make']:9.0f}"
    )
    if "torchrl_gymenv_pixels64_frames_per_s" in results:
        print(
            "TorchRL GymEnv(from_pixels) frames/s    : "
            f"{results['torchrl_gymenv_pixels64_frames_per_s']:9.0f}"
        )
    e = results["expert"]
    print(
        f"scripted expert: success {100 * e['success_rate']:.1f} % over {e['episodes']} seeded "
        f"episodes, mean length {e['mean_length']:.1f} steps (min {e['min_length']}, "
        f"max {e['max_length']})"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    if args.montage is not None:
        save_montage(args.montage)
        print(f"montage written to {args.montage}")


if __name__ == "__main__":
    main()
