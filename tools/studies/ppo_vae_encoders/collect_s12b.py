"""Session 12b (issue 15): random-policy KukaGrasp frames at another resolution, for the
supervised ceiling's resolution check (``ceilings.py --supervised``).

``python collect_s12b.py SIZE N SEED [ROOT]`` collects up to N frames of the random policy at
SIZE x SIZE px (5 objects, 20 steps an episode, as ``collect.py``) into
``ROOT/KukaGrasp_random_{SIZE}px_{N}_seed{SEED}`` (ROOT: ``/work/ceil15_data``). Episode ``k``
is reset with seed ``SEED + k``, so the first episodes share their layouts with the 48 px set of
the same seed. Each episode is flushed as it ends: stop it at any time; the same command
resumes it.
"""

import sys
import time

import torch
from collect import ENV_KWARGS

from trl_staterep.data import collect_frames

if __name__ == "__main__":
    size, n, seed = (int(a) for a in sys.argv[1:4])
    root = sys.argv[4] if len(sys.argv) > 4 else "/work/ceil15_data"
    torch.set_num_threads(1)
    t = time.time()
    ds = collect_frames(
        f"{root}/KukaGrasp_random_{size}px_{n}_seed{seed}",
        "KukaGrasp",
        n,
        policy="random",
        image_size=size,
        seed=seed,
        episode_steps=20,
        env_kwargs=dict(ENV_KWARGS),
        progress=False,
    )
    dt = time.time() - t
    print(
        f"random {size}px {n} seed {seed}: {len(ds)} frames in {dt:.1f} s "
        f"({len(ds) / dt:.1f} frames/s)",
        flush=True,
    )
