"""How fast any PPO loop over an env can be, against ours and SB3's wrapper form (issue 16).

``bench_ppo_sb3.py`` gives ``ours / sb3-env``. This script asks what that ratio can be at
most. It runs three things per env and env count, interleaved, in one process:

- ``sb3-env``: ``bench_ppo_sb3``'s SB3 loop (write-up 001's form: the encoder in a
  gymnasium observation wrapper), with the time inside SB3's own ``train()`` (the update
  phase) taken apart from the rest;
- ``ours``: ``bench_ppo_sb3.run_ours`` (``train_ppo``, its default collector);
- ``floor``: the work no PPO loop over this env can skip. The same gymnasium env copies
  step with uniform random actions in ``[-1, 1]`` and reset when an episode ends. After
  each step the frozen encoder (``EncoderTransform``'s channels-last copy) encodes the
  copies' frames in one batch. There is no policy,
  no storage and no update.

From these it prints the **ceiling** ``sb3 / (floor + sb3's train())``. That is the
``ours / sb3-env`` ratio of a loop that collects for free and updates as fast as SB3 does
(SB3's ``train()`` is the faster update of the two, ``results/ppo_speed_session13.md``). A
target ratio above the ceiling cannot be reached by any change to the loop. It can only
be reached by making the env, its renderer or the encoder itself faster, and that speeds
up SB3's loop too. The script also prints ``ours - floor``: the seconds a frame that our
loop spends outside the env and the encoder.

Random actions are not a trained policy's, and on KukaGrasp or PointMassPush the physics
cost depends on the actions (contacts, the grasp at an episode's end). So the floor is an
estimate. Its error shows in the rounds' spread.

Run: ``python benchmarks/bench_ppo_floor.py --envs pointmass synthetic pointmass_pixels
--num-envs 1 4 --repeats 3`` (SB3 must be importable, as for ``bench_ppo_sb3.py``;
``--envs kuka --frames 2048 --num-envs 1`` for KukaGrasp).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import types

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_ppo_sb3 as b  # noqa: E402


def run_floor(env: str, frames: int, num_envs: int) -> dict:
    """Seconds for ``frames`` env steps of ``num_envs`` copies plus one batched encode each."""
    import trl_staterep  # noqa: F401  (registers the env ids)
    from trl_staterep.transforms.encoder import EncoderTransform
    from trl_staterep.transforms.image import to_float_chw

    envs = [b.make_gym_env(env) for _ in range(num_envs)]
    encoder = None
    if b.has_encoder(env):
        # the transform's frozen copy (channels-last weights): the fastest form of the
        # encoder we have, so the floor is not raised by a slower encode than ours
        encoder = EncoderTransform(b.frozen_encoder(size=b.image_size(env))).encoder
    rng = np.random.default_rng(0)
    obs = [e.reset(seed=i)[0] for i, e in enumerate(envs)]
    low, high = envs[0].action_space.low, envs[0].action_space.high
    steps = frames // num_envs
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        for i, e in enumerate(envs):
            action = rng.uniform(low, high).astype(np.float32)
            o, _, terminated, truncated, _ = e.step(action)
            if terminated or truncated:
                o, _ = e.reset()
            obs[i] = o
        if encoder is not None:
            # make_gym_env's pixel envs return the bare uint8 HWC frame
            with torch.inference_mode():
                encoder(to_float_chw(torch.as_tensor(np.stack(obs))))
    out = {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    for e in envs:
        e.close()
    return out


def run_sb3_split(env: str, frames: int, args, num_envs: int) -> dict:
    """``bench_ppo_sb3.run_sb3(where="env")`` with SB3's ``train()`` timed apart."""
    model = b.sb3_model(env, "env", num_envs, args.n_steps, args.batch_size, args.epochs)
    train, spent = model.train, [0.0]

    def timed_train() -> None:
        t = time.perf_counter()
        train()
        spent[0] += time.perf_counter() - t

    model.train = timed_train
    t0 = time.perf_counter()
    model.learn(total_timesteps=frames)
    total = time.perf_counter() - t0
    model.get_env().close()
    return {"s": total, "train_s": spent[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=["pointmass"], choices=b.ENVS)
    parser.add_argument("--frames", type=int, default=4096)
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds")
    parser.add_argument("--n-steps", type=int, default=2048)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write every round here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ppo = types.SimpleNamespace(
        n_steps=args.n_steps, batch_size=args.batch_size, epochs=args.epochs
    )
    results = []
    for env in args.envs:
        for n in args.num_envs:
            rounds = []
            for r in range(args.repeats):
                # a new order each round, so no loop always runs first (warm caches, imports)
                order = [
                    ("sb3", "ours", "floor"),
                    ("ours", "floor", "sb3"),
                    ("floor", "sb3", "ours"),
                ][r % 3]
                rnd: dict = {"order": order}
                for what in order:
                    if what == "sb3":
                        rnd["sb3"] = run_sb3_split(env, args.frames, args, n)
                    elif what == "ours":
                        rnd["ours"] = {"s": args.frames / b.run_ours(env, args.frames, ppo, n)}
                    else:
                        rnd["floor"] = run_floor(env, args.frames, n)
                sb3, ours, floor = rnd["sb3"]["s"], rnd["ours"]["s"], rnd["floor"]["s"]
                rnd["ours_over_sb3"] = sb3 / ours
                rnd["ceiling"] = sb3 / (floor + rnd["sb3"]["train_s"])
                rnd["ours_outside_floor_ms_per_frame"] = 1e3 * (ours - floor) / args.frames
                rnd["loadavg"] = os.getloadavg()
                rounds.append(rnd)
                print(
                    f"{env}/{n}env round {r + 1}: sb3 {sb3:.2f} s (train {rnd['sb3']['train_s']:.2f}),"
                    f" ours {ours:.2f} s, floor {floor:.2f} s -> ours/sb3 "
                    f"{rnd['ours_over_sb3']:.2f}x, ceiling {rnd['ceiling']:.2f}x",
                    flush=True,
                )
            med = {
                k: statistics.median(x[k] for x in rounds)
                for k in ("ours_over_sb3", "ceiling", "ours_outside_floor_ms_per_frame")
            }
            print(
                f"{env}/{n}env median round: ours/sb3 {med['ours_over_sb3']:.2f}x, ceiling "
                f"{med['ceiling']:.2f}x, ours outside the floor "
                f"{med['ours_outside_floor_ms_per_frame']:.3f} ms/frame",
                flush=True,
            )
            results.append(
                {"env": env, "num_envs": n, "frames": args.frames, "rounds": rounds, "median": med}
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"meta": b._meta(args), "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
