"""Frame datasets for the encoder screen (issue 15): scripted + random KukaGrasp frames."""

import sys
import time

import torch

from trl_staterep.data import collect_frames

torch.set_num_threads(1)

kw = {"max_steps": 20, "remove_height_hack": True, "num_objects": 5}
jobs = {
    "A": (("scripted", 2000, 0), ("scripted", 600, 50000)),
    "B": (("random", 10000, 0), ("random", 2000, 50000), ("scripted", 1000, 20000)),
}[sys.argv[1]]
for policy, n, seed in jobs:
    t = time.time()
    ds = collect_frames(
        f"datasets/enc/KukaGrasp_{policy}_48px_{n}_seed{seed}",
        "KukaGrasp",
        n,
        policy=policy,
        image_size=48,
        seed=seed,
        episode_steps=20,
        env_kwargs=kw,
        progress=False,
    )
    print(policy, n, seed, len(ds), round(time.time() - t, 1), "s", flush=True)
