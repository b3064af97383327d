"""Session 10 frames for the encoder screen (issue 15): one KukaGrasp collection per call.

``python collect_s10.py POLICY N SEED`` collects up to N frames (48x48, 5 objects, 20 steps
an episode, as ``collect.py``) into ``datasets/enc10/``. Each episode is flushed as it ends,
so the run may be stopped at any time (``timeout``): the partial dataset is what the screen
uses, and the same command resumes it.
"""

import sys
import time

import torch

from trl_staterep.data import collect_frames

torch.set_num_threads(1)

policy, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
kw = {"max_steps": 20, "remove_height_hack": True, "num_objects": 5}
t = time.time()
ds = collect_frames(
    f"datasets/enc10/KukaGrasp_{policy}_48px_{n}_seed{seed}",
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
