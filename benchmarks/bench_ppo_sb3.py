"""Frames/s of our whole PPO loop (collect + update) with a frozen encoder vs Stable-Baselines3.

Same env, same frozen encoder (the project's conv VAE encoder, latent 10), same step budget
and PPO settings (n_steps 2048, minibatch 1024, 10 epochs, lr 1e-4, [64, 64] tanh heads),
run one after the other in this process. Three loops:

- ``ours``: ``train_ppo`` with an ``EncoderTransform`` on the env (the latent mean is
  computed once per env step and stored in the batch), collected by its default collector
  (``trl_staterep.rl.lean.LeanCollector``: TorchRL's ``Collector``'s batches bit for bit);
- ``ours-torchrl``: the same with ``collector="torchrl"`` (TorchRL's ``Collector``);
- ``sb3-policy``: SB3 PPO with the frozen encoder as its features extractor (the issue's
  reference setup): the encoder re-runs on every minibatch of every epoch;
- ``sb3-env``: SB3 PPO with the encoder in a gymnasium observation wrapper (write-up 001's
  own code: ``get_observation`` returns the latent), MlpPolicy on latents.

Each loop runs ``--repeats`` times, interleaved, and the best frames/s is kept (other
processes share the cores); the ratios are also given per round (loops of one round ran
under the same load) with their median. Envs:

- ``synthetic``: zero cost, a bank of random 48x48 images, 20-step episodes (framework
  overhead alone);
- ``kuka``: KukaGrasp-v0 with write-up 001's settings (48 px, 20-step episodes);
- ``pointmass``: PointMassPush-v0 on its 8-D state vector (``observation``), no encoder,
  so ``sb3-policy`` and ``sb3-env`` are one loop (``sb3-env``: MlpPolicy on the vector);
- ``pointmass_pixels``: PointMassPush-v0 rendered at 64 px with the frozen conv encoder.

Ratios printed: ours / sb3-policy and ours / sb3-env (> 1: ours is faster).

Run: ``python benchmarks/bench_ppo_sb3.py --envs synthetic kuka pointmass pointmass_pixels
--frames 4096 --num-envs 1 4 --repeats 3``
(needs ``pip install stable-baselines3 torch==2.13.0``, the project's ``bench`` extra).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from trl_staterep.modules import build_encoder

IMAGE = 48
POINTMASS_IMAGE = 64
LATENT = 10
ENVS = ("synthetic", "kuka", "pointmass", "pointmass_pixels")
POINTMASS_ID = "trl_staterep/PointMassPush-v0"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def image_size(env: str) -> int:
    return POINTMASS_IMAGE if env == "pointmass_pixels" else IMAGE


def has_encoder(env: str) -> bool:
    return env != "pointmass"


class SyntheticPixelEnv(gym.Env):
    """Zero-cost pixel env: cycles through precomputed uint8 images; 20-step episodes.

    Args:
        dict_obs: observation ``{"pixels": image}`` (TorchRL's key) instead of the bare image
            (what SB3's image pipeline expects).
        image_size: image side.
        episode_steps: steps before truncation.
    """

    metadata = {"render_modes": []}

    def __init__(self, dict_obs: bool = False, image_size: int = IMAGE, episode_steps: int = 20):
        box = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict({"pixels": box}) if dict_obs else box
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.dict_obs = dict_obs
        self.episode_steps = episode_steps
        self._bank = np.random.default_rng(0).integers(
            0, 256, (64, image_size, image_size, 3), np.uint8
        )
        self._i = 0
        self._t = 0

    def _obs(self):
        self._i = (self._i + 1) % len(self._bank)
        # A copy: a view into the bank lets TorchRL's Collector write into the bank itself
        # (with 1 env its partial-reset update overwrote row 1 of the bank in place, so later
        # "observations" were other images); a gymnasium env hands out arrays it owns no more.
        img = self._bank[self._i].copy()
        return {"pixels": img} if self.dict_obs else img

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        truncated = self._t >= self.episode_steps
        reward = float(truncated and self._i % 3 == 0)
        return self._obs(), reward, False, truncated, {}


def _synthetic_gym():
    return SyntheticPixelEnv(dict_obs=True)


def _synthetic_torchrl():
    from torchrl.envs import GymWrapper

    return GymWrapper(_synthetic_gym())


class TorchRLEnvFn:
    """Picklable env factory for our loop (``env``: one of :data:`ENVS`).

    With ``num_envs > 1`` the copies form ``make_env``'s default batched env (a gymnasium
    ``SyncVectorEnv`` behind one ``GymWrapper``, equal to a ``SerialEnv`` of the copies:
    ``trl_staterep.envs.batched.SyncVectorGymEnv``) and the ``EncoderTransform`` sits
    outside it, so one encoder call serves every copy (TorchRL's advice for batched
    transforms).
    """

    def __init__(self, env: str, encoder: nn.Module, num_envs: int = 1):
        self.env, self.encoder, self.num_envs = env, encoder, num_envs

    def __call__(self):
        from torchrl.envs import TransformedEnv

        from trl_staterep.envs.batched import SyncVectorGymEnv
        from trl_staterep.rl.envs import PPOEnvFactory
        from trl_staterep.transforms.encoder import EncoderTransform

        if self.env == "kuka":
            return PPOEnvFactory(
                "KukaGrasp",
                image_size=IMAGE,
                encoder=self.encoder,
                num_workers=self.num_envs,
                env_kwargs={"max_steps": 20},
            )()
        if self.env == "pointmass":
            from trl_staterep.envs import make_env

            return make_env(
                "PointMassPush", pixels=False, num_workers=self.num_envs, parallel=False
            )
        if self.env == "pointmass_pixels":
            return PPOEnvFactory(
                "PointMassPush",
                image_size=POINTMASS_IMAGE,
                encoder=self.encoder,
                num_workers=self.num_envs,
            )()
        base = (
            _synthetic_torchrl()
            if self.num_envs == 1
            else SyncVectorGymEnv([_synthetic_gym] * self.num_envs)
        )
        return TransformedEnv(base, EncoderTransform(self.encoder))


class StateObservation(gym.ObservationWrapper):
    """PointMassPush's 8-D ``observation`` entry as the whole observation (SB3's MlpPolicy)."""

    def __init__(self, base: gym.Env):
        super().__init__(base)
        self.observation_space = base.observation_space["observation"]

    def observation(self, obs):
        return obs["observation"]


class RenderObservation(gym.ObservationWrapper):
    """The env's rendered uint8 HWC image as the observation (what TorchRL's ``from_pixels``
    reads: one ``render()`` per reset and step)."""

    def __init__(self, base: gym.Env, size: int):
        super().__init__(base)
        self.observation_space = gym.spaces.Box(0, 255, (size, size, 3), np.uint8)

    def observation(self, obs):
        return self.env.render()


def make_gym_env(env: str) -> gym.Env:
    if env == "synthetic":
        return SyntheticPixelEnv()
    import trl_staterep  # noqa: F401

    if env == "kuka":
        return gym.make("trl_staterep/KukaGrasp-v0", image_size=IMAGE, max_steps=20)
    if env == "pointmass":
        return StateObservation(gym.make(POINTMASS_ID))
    return RenderObservation(
        gym.make(POINTMASS_ID, image_size=POINTMASS_IMAGE, render_mode="rgb_array"), POINTMASS_IMAGE
    )


def frozen_encoder(seed: int = 0, size: int = IMAGE) -> nn.Module:
    torch.manual_seed(seed)
    enc = build_encoder({"family": "conv", "latent_dim": LATENT, "image_size": size})
    return enc.eval().requires_grad_(False)


def run_ours(env: str, frames: int, args, num_envs: int, collector: str | None = None) -> float:
    """Frames/s of ``train_ppo`` (``collector``: ``PPOConfig.collector``, None: its default)."""
    from trl_staterep.rl.loop import train_ppo
    from trl_staterep.rl.models import make_ppo_models

    env_fn = TorchRLEnvFn(env, frozen_encoder(size=image_size(env)), num_envs)
    key = "latent" if has_encoder(env) else "observation"
    models = make_ppo_models(env_fn(), "frozen", latent_key=key)
    cfg = {
        "total_frames": frames,
        "frames_per_batch": args.n_steps,
        "minibatch_size": args.batch_size,
        "epochs": args.epochs,
        "lr": 1e-4,
        "seed": 0,
        "success_threshold": None,
    }
    if collector is not None:
        cfg["collector"] = collector
    t0 = time.perf_counter()
    res = train_ppo(env_fn, models.actor, models.critic, cfg, progress=False)
    print(f"  (train_ppo collected with: {res.collector})", file=sys.stderr, flush=True)
    if collector is not None and not res.collector.startswith(collector):
        raise RuntimeError(
            f"bench_ppo_sb3: asked for collector {collector!r}, ran {res.collector!r}"
        )
    return frames / (time.perf_counter() - t0)


def run_ours_in(tree: str, env: str, frames: int, args, num_envs: int) -> float:
    """``run_ours`` in a fresh Python process on the code in ``tree`` (a checkout of this
    repository): the same loop before and after a change, timed in one benchmark's rounds."""
    root = os.path.abspath(tree)
    code = (
        "import json, sys, types, torch\n"
        f"torch.set_num_threads({args.threads})\n"
        f"sys.path.insert(0, {os.path.join(root, 'benchmarks')!r})\n"
        "import bench_ppo_sb3 as b\n"
        f"a = types.SimpleNamespace(n_steps={args.n_steps}, batch_size={args.batch_size}, "
        f"epochs={args.epochs})\n"
        f"print('FPS', json.dumps(b.run_ours({env!r}, {frames}, a, {num_envs})))\n"
    )
    # The tree's package first, no other checkout of it (the rest, e.g. SB3, kept); run in
    # the tree, since ``python -c`` puts the working directory first on sys.path.
    rest = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    rest = [p for p in rest if not os.path.isdir(os.path.join(p, "trl_staterep"))]
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=root,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([root, *rest])},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return float(next(line for line in out.splitlines() if line.startswith("FPS ")).split()[1])


def sb3_model(env: str, where: str, num_envs: int, n_steps: int, batch_size: int, epochs: int):
    """SB3 PPO with write-up 001's settings; the encoder in the policy or in a wrapper."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import DummyVecEnv

    class FrozenEncoderExtractor(BaseFeaturesExtractor):
        """SB3 features extractor around a frozen encoder (obs: float CHW in [0, 1])."""

        def __init__(self, observation_space, encoder: nn.Module):
            super().__init__(observation_space, features_dim=encoder.latent_dim)
            self.encoder = encoder

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return self.encoder(obs)

    class EncodeObservation(gym.ObservationWrapper):
        """Write-up 001's setup: the env returns the latent mean of its camera image."""

        def __init__(self, base: gym.Env, encoder: nn.Module):
            super().__init__(base)
            self.encoder = encoder
            self.observation_space = gym.spaces.Box(
                -np.inf, np.inf, (encoder.latent_dim,), np.float32
            )

        def observation(self, obs):
            x = torch.as_tensor(obs).permute(2, 0, 1).float().div_(255)[None]
            with torch.no_grad():
                return self.encoder(x)[0].numpy()

    encoder = frozen_encoder(size=image_size(env))
    arch = {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": nn.Tanh}
    if where == "policy" and has_encoder(env):
        kwargs = {
            "features_extractor_class": FrozenEncoderExtractor,
            "features_extractor_kwargs": {"encoder": encoder},
            **arch,
        }

        def make():
            return make_gym_env(env)
    elif not has_encoder(env):
        kwargs = arch

        def make():
            return make_gym_env(env)
    else:
        kwargs = arch

        def make():
            return EncodeObservation(make_gym_env(env), encoder)

    gym_env = DummyVecEnv([make] * num_envs)
    # SB3's n_steps is per env: the same 2048-frame batch whatever the env count.
    return PPO(
        "MlpPolicy",
        gym_env,
        n_steps=n_steps // num_envs,
        batch_size=batch_size,
        n_epochs=epochs,
        learning_rate=1e-4,
        seed=0,
        device="cpu",
        verbose=0,
        policy_kwargs=kwargs,
    )


def run_sb3(env: str, frames: int, args, where: str, num_envs: int) -> float:
    model = sb3_model(env, where, num_envs, args.n_steps, args.batch_size, args.epochs)
    t0 = time.perf_counter()
    model.learn(total_timesteps=frames)
    fps = frames / (time.perf_counter() - t0)
    model.get_env().close()
    return fps


def _meta(args) -> dict:
    """What produced the figures: commit, package versions, CPU affinity and load."""
    from trl_staterep.loggers import code_version

    return {
        "argv": sys.argv[1:],
        **code_version(packages=("stable-baselines3",)),
        "cpus": sorted(os.sched_getaffinity(0)),
        "torch_threads": torch.get_num_threads(),
        "loadavg_at_end": os.getloadavg(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=["synthetic", "kuka"], choices=ENVS)
    parser.add_argument("--frames", type=int, default=4096, help="env steps per loop")
    parser.add_argument("--kuka-frames", type=int, default=None, help="override --frames on kuka")
    parser.add_argument("--n-steps", type=int, default=2048)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument(
        "--num-envs",
        type=int,
        nargs="+",
        default=[1],
        help="env copies per loop (SerialEnv / DummyVecEnv); one run per value",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads for every loop")
    parser.add_argument(
        "--repeats",
        type=int,
        default=2,
        help="runs per loop, best kept (the machine is shared: best-of is the least noisy)",
    )
    parser.add_argument(
        "--loops",
        nargs="+",
        default=["ours", "sb3-policy", "sb3-env"],
        choices=["ours", "ours-torchrl", "ours-base", "sb3-policy", "sb3-env"],
        help="loops to run each round (ours: train_ppo's default collector, the lean one; "
        "ours-torchrl: train_ppo with collector=torchrl, TorchRL's Collector; ours-base needs "
        "--baseline-tree)",
    )
    parser.add_argument(
        "--baseline-tree",
        default=None,
        help="a checkout of this repository at the baseline commit: 'ours-base' runs our loop "
        "on that code; then 'ours' and 'ours-base' each run in a fresh process (both cold)",
    )
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = {}
    for env in args.envs:
        frames = args.kuka_frames if (env == "kuka" and args.kuka_frames) else args.frames
        for n in args.num_envs:
            tag = f"{env}/{n}env"
            row = {"frames": frames, "num_envs": n}
            loops = {
                "ours": (
                    (lambda e=env, f=frames, k=n: run_ours_in(ROOT, e, f, args, k))
                    if args.baseline_tree
                    else (lambda e=env, f=frames, k=n: run_ours(e, f, args, k))
                ),
                "ours-torchrl": lambda e=env, f=frames, k=n: run_ours(e, f, args, k, "torchrl"),
                "ours-base": lambda e=env, f=frames, k=n: run_ours_in(
                    args.baseline_tree, e, f, args, k
                ),
                "sb3-policy": lambda e=env, f=frames, k=n: run_sb3(e, f, args, "policy", k),
                "sb3-env": lambda e=env, f=frames, k=n: run_sb3(e, f, args, "env", k),
            }
            if not has_encoder(env):
                del loops["sb3-policy"]  # no encoder: both SB3 forms are the same MlpPolicy loop
            loops = {k: v for k, v in loops.items() if k in args.loops}
            runs: dict[str, list[float]] = {name: [] for name in loops}
            # Interleaved repeats, so a load spike from other processes hits every loop alike.
            for _ in range(args.repeats):
                for name, loop in loops.items():
                    runs[name].append(loop())
                    print(f"{tag:14s} {name:10s} {runs[name][-1]:8.1f} frames/s", flush=True)
            for name, values in runs.items():
                row[name] = max(values)
                row[f"{name}_all"] = values
            refs = ("ours-torchrl", "ours-base", "sb3-policy", "sb3-env")
            for ref in [r for r in refs if r in runs]:
                name = ref.replace("-", "_")
                row[f"ratio_vs_{name}"] = row["ours"] / row[ref]
                # Per-round ratios pair loops that ran minutes apart under the same load.
                per_round = [o / r for o, r in zip(runs["ours"], runs[ref], strict=True)]
                row[f"ratio_vs_{name}_per_round"] = per_round
                row[f"ratio_vs_{name}_median_round"] = statistics.median(per_round)
            summary = ", ".join(
                f"ours/{ref} {row[f'ratio_vs_{ref}']:.2f}x best-of, "
                f"{row[f'ratio_vs_{ref}_median_round']:.2f}x median round"
                for ref in ("ours_torchrl", "ours_base", "sb3_policy", "sb3_env")
                if f"ratio_vs_{ref}" in row
            )
            print(f"{tag:14s} {summary}", flush=True)
            results[tag] = row
    results["meta"] = _meta(args)
    print(json.dumps(results, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
