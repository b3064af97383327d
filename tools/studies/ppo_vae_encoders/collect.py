"""Frame datasets for the encoder screen (issue 15): scripted + random KukaGrasp frames.

``python collect.py A`` / ``B``: the two collections of the first round (``datasets/enc/``);
``collect_s10.py`` reuses :func:`collect_one` for the session-10 frames.
"""

import sys
import time

import torch

from trl_staterep.data import collect_frames

#: KukaGrasp as in write-up 001: 48x48, 5 objects, 20 steps an episode, no height hack.
ENV_KWARGS = {"max_steps": 20, "remove_height_hack": True, "num_objects": 5}


def collect_one(
    policy: str, n: int, seed: int, root: str = "datasets/enc", env_kwargs: dict | None = None
):
    """Collects (or resumes) up to ``n`` frames of ``policy`` into ``root``; prints the time.

    ``env_kwargs`` adds to (or overrides) :data:`ENV_KWARGS`.
    """
    torch.set_num_threads(1)
    t = time.time()
    ds = collect_frames(
        f"{root}/KukaGrasp_{policy}_48px_{n}_seed{seed}",
        "KukaGrasp",
        n,
        policy=policy,
        image_size=48,
        seed=seed,
        episode_steps=20,
        env_kwargs={**ENV_KWARGS, **(env_kwargs or {})},
        progress=False,
    )
    print(policy, n, seed, len(ds), round(time.time() - t, 1), "s", flush=True)
    return ds


if __name__ == "__main__":
    jobs = {
        "A": (("scripted", 2000, 0), ("scripted", 600, 50000)),
        "B": (("random", 10000, 0), ("random", 2000, 50000), ("scripted", 1000, 20000)),
    }[sys.argv[1]]
    for job in jobs:
        collect_one(*job)
