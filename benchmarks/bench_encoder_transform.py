"""EncoderTransform inside a Collector vs encoding the same frames in one batch outside it.

The env is a zero-cost pixel env (it cycles through a bank of random uint8 images), so the
figures isolate TorchRL's per-step cost and the encoder's; the encoder is the project's conv
encoder (``build_encoder(family="conv")``). Four numbers per env count:

- ``collect``: Collector frames/s without the transform (pixels only);
- ``collect+encode``: Collector frames/s with ``EncoderTransform`` in the env;
- ``batch encode``: frames/s of encoding the frames from the first run in batches of
  ``--batch-size`` outside any pipeline;
- ``overhead ratio`` (each figure is the best of ``--repeats`` interleaved runs): extra seconds per frame the transform adds to the collector, divided
  by seconds per frame of batched encoding (1.0 = encoding in the loop is as cheap as in
  one batch);
- ``bare b=N``: frames/s of a bare ``encoder(x)`` call at batch N = the env count (what
  encoding one batched step costs at the least, outside any pipeline);
- ``cold b=N``: the same with 16 MB of other memory written between the calls, as a
  collector's work between two steps does: the encoder's weights (3.8 MB for the 64 px conv
  encoder) come back from memory at every call. The floor of encoding inside a loop that
  does anything else between its steps.

Several envs form ``--batched``: ``vector`` (default, what ``make_env`` builds:
``trl_staterep.envs.batched.SyncVectorGymEnv``), ``serial`` (``KeepThreadsSerialEnv``,
``make_env(vector=False)``) or ``torchrl-serial`` (TorchRL's own ``SerialEnv``, whose
``close`` raises torch's thread count, see that module: run it without
``OMP_NUM_THREADS=1`` to see the defect; ``threads after`` then reads 2 on a 2-core machine).

Run: ``python benchmarks/bench_encoder_transform.py --frames 2000 --num-envs 1 4``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import GymWrapper, SerialEnv, TransformedEnv
from torchrl.envs.utils import RandomPolicy
from tqdm import tqdm

from trl_staterep.envs.batched import KeepThreadsSerialEnv, SyncVectorGymEnv
from trl_staterep.loggers import code_version
from trl_staterep.modules.builder import build_encoder
from trl_staterep.transforms.encoder import EncoderTransform
from trl_staterep.transforms.image import to_float_chw


class NoisePixelEnv(gym.Env):
    """Zero-cost pixel env: returns precomputed uint8 images; episodes of 100 steps."""

    metadata = {"render_modes": []}

    def __init__(self, image_size: int = 64, bank: int = 32):
        rng = np.random.default_rng(0)
        self.images = rng.integers(0, 256, (bank, image_size, image_size, 3), dtype=np.uint8)
        self.observation_space = gym.spaces.Dict(
            {"pixels": gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return {"pixels": self.images[0]}, {}

    def step(self, action):
        self.t += 1
        obs = {"pixels": self.images[self.t % len(self.images)]}
        return obs, 0.0, False, self.t >= 100, {}


def make_env(num_envs: int, image_size: int, batched: str = "vector"):
    def single():
        return GymWrapper(NoisePixelEnv(image_size))

    if num_envs == 1:
        return single()
    if batched == "vector":
        return SyncVectorGymEnv([lambda: NoisePixelEnv(image_size)] * num_envs)
    return {"serial": KeepThreadsSerialEnv, "torchrl-serial": SerialEnv}[batched](num_envs, single)


def run_collector(env, frames: int, frames_per_batch: int) -> tuple[float, torch.Tensor]:
    policy = RandomPolicy(env.action_spec)
    # warm-up batch (allocations, first resets) is not timed
    warm = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=frames_per_batch)
    for _ in warm:
        pass
    warm.shutdown()
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=frames)
    pixels = []
    n = 0
    start = time.perf_counter()
    for data in collector:
        n += data.numel()
        pixels.append(data["pixels"].reshape(-1, *data["pixels"].shape[-3:]))
    elapsed = time.perf_counter() - start
    collector.shutdown()
    return n / elapsed, torch.cat(pixels)


def batch_encode(encoder: torch.nn.Module, pixels: torch.Tensor, batch_size: int) -> float:
    with torch.no_grad():
        encoder(to_float_chw(pixels[:batch_size]))  # warm-up
        start = time.perf_counter()
        for i in range(0, len(pixels), batch_size):
            encoder(to_float_chw(pixels[i : i + batch_size]))
        elapsed = time.perf_counter() - start
    return len(pixels) / elapsed


def bare_encode(encoder: torch.nn.Module, pixels: torch.Tensor, batch: int) -> float:
    """frames/s of ``encoder(to_float_chw(x))`` at batch ``batch``, 200 calls after warm-up."""
    x = pixels[:batch]
    with torch.no_grad():
        for _ in range(5):
            encoder(to_float_chw(x))
        start = time.perf_counter()
        for _ in range(200):
            encoder(to_float_chw(x))
        elapsed = time.perf_counter() - start
    return 200 * batch / elapsed


def cold_encode(encoder: torch.nn.Module, pixels: torch.Tensor, batch: int) -> float:
    """:func:`bare_encode` with 16 MB written between calls (untimed): caches start cold."""
    x = pixels[:batch]
    junk = torch.empty(4_000_000)
    spent = 0.0
    with torch.no_grad():
        for _ in range(5):
            encoder(to_float_chw(x))
        start = time.perf_counter()
        for i in range(200):
            t = time.perf_counter()
            junk.fill_(float(i))
            spent += time.perf_counter() - t
            encoder(to_float_chw(x))
        elapsed = time.perf_counter() - start - spent
    return 200 * batch / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--latent-dim", type=int, default=32)
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--batch-size", type=int, default=1000, help="batched-encoding chunk")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument(
        "--batched",
        choices=["vector", "serial", "torchrl-serial"],
        default="vector",
        help="form of the batched env (torchrl-serial: its close raises torch's thread count)",
    )
    parser.add_argument("--json", type=str, default=None, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    encoder = build_encoder(
        {"family": "conv", "latent_dim": args.latent_dim, "image_size": args.image_size}
    ).eval()
    results = []
    for num_envs in tqdm(args.num_envs, desc="env counts"):
        fpb = 50 * num_envs
        frames = max(fpb, args.frames // fpb * fpb)
        base_env = make_env(num_envs, args.image_size, args.batched)
        env = TransformedEnv(
            make_env(num_envs, args.image_size, args.batched),
            EncoderTransform(encoder),
        )
        # The transform's own frozen copy (channels-last weights), for the batch figures.
        frozen = env.transform.encoder
        rounds = []
        # best of --repeats, interleaved: the machine is shared, so the fastest run is the
        # least disturbed one
        for _ in range(args.repeats):
            fps, pixels = run_collector(base_env, frames, fpb)
            rnd = {"collect_fps": fps, "collect_encode_fps": run_collector(env, frames, fpb)[0]}
            rnd["batch_encode_fps"] = batch_encode(frozen, pixels, args.batch_size)
            rnd["bare_encode_fps"] = bare_encode(frozen, pixels, num_envs)
            rnd["cold_encode_fps"] = cold_encode(frozen, pixels, num_envs)
            rnd["torch_threads_after"] = torch.get_num_threads()
            rounds.append(rnd)
            print(num_envs, {k: round(v, 1) for k, v in rnd.items()}, flush=True)
        base_fps = max(r["collect_fps"] for r in rounds)
        enc_fps = max(r["collect_encode_fps"] for r in rounds)
        batch_fps = max(r["batch_encode_fps"] for r in rounds)
        bare_fps = max(r["bare_encode_fps"] for r in rounds)
        cold_fps = max(r["cold_encode_fps"] for r in rounds)
        for r in rounds:  # per round: the runs of a round are seconds apart, under one load
            r["overhead_ratio"] = (1 / r["collect_encode_fps"] - 1 / r["collect_fps"]) * r[
                "batch_encode_fps"
            ]
            r["cold_ratio"] = r["batch_encode_fps"] / r["cold_encode_fps"]
        extra = 1.0 / enc_fps - 1.0 / base_fps
        results.append(
            {
                "num_envs": num_envs,
                "frames": frames,
                "collect_fps": base_fps,
                "collect_encode_fps": enc_fps,
                "batch_encode_fps": batch_fps,
                "transform_ms_per_frame": 1e3 * extra,
                "batch_encode_ms_per_frame": 1e3 / batch_fps,
                "overhead_ratio": extra * batch_fps,
                "throughput_ratio": enc_fps / base_fps,
                "bare_encode_fps": bare_fps,
                "bare_encode_ms_per_frame": 1e3 / bare_fps,
                "cold_encode_ms_per_frame": 1e3 / cold_fps,
                "overhead_ratio_median_round": statistics.median(
                    r["overhead_ratio"] for r in rounds
                ),
                "cold_ratio_median_round": statistics.median(r["cold_ratio"] for r in rounds),
                "torch_threads_after": torch.get_num_threads(),
                "rounds": rounds,
            }
        )
    print(
        f"\nconv encoder, latent {args.latent_dim}, {args.image_size}x{args.image_size} uint8 "
        f"frames, torch threads {args.threads}"
    )
    header = (
        f"{'envs':>4} {'frames':>6} {'collect':>9} {'coll+enc':>9} {'batch enc':>10} "
        f"{'enc ms/f in':>11} {'enc ms/f batch':>14} {'overhead':>9} {'coll+enc/coll':>13} "
        f"{'bare ms/f b=envs':>16} {'cold ms/f':>9} {'median round':>12} {'cold/batch':>10} "
        f"{'threads after':>13}"
    )
    print(header)
    for r in results:
        print(
            f"{r['num_envs']:>4} {r['frames']:>6} {r['collect_fps']:>9.0f} "
            f"{r['collect_encode_fps']:>9.0f} {r['batch_encode_fps']:>10.0f} "
            f"{r['transform_ms_per_frame']:>11.3f} {r['batch_encode_ms_per_frame']:>14.3f} "
            f"{r['overhead_ratio']:>8.2f}x {r['throughput_ratio']:>13.2f} "
            f"{r['bare_encode_ms_per_frame']:>16.3f} {r['cold_encode_ms_per_frame']:>9.3f} "
            f"{r['overhead_ratio_median_round']:>11.2f}x {r['cold_ratio_median_round']:>9.2f}x "
            f"{r['torch_threads_after']:>13}"
        )
    if args.json:
        with open(args.json, "w") as f:
            meta = {**code_version(), "loadavg_at_end": os.getloadavg()}
            json.dump({"args": vars(args), "results": results, "meta": meta}, f, indent=2)


if __name__ == "__main__":
    main()
