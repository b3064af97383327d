"""4-env lean collection: stepping the SyncVectorEnv's copies directly against its own step.

In one process, two ``LeanCollector`` s on PointMassPush state with ``--envs`` copies
(``SyncVectorGymEnv``), same seeds; each round both collect one 2048-frame batch from the same
RNG seed, one through ``rl/lean.py:_vector_stepper`` (session 12) and one through
``SyncVectorEnv.step`` (``_vector_stepper`` patched to None), timed in process CPU time; the
two batches are compared with ``torch.equal`` every round.

    PYTHONPATH=$PWD python benchmarks/bench_lean_vector_step.py 4 7
"""

import statistics
import sys
import time

import torch

import trl_staterep.rl.lean as lean
from trl_staterep.envs import make_env
from trl_staterep.rl.collection import add_episode_stats
from trl_staterep.rl.models import make_ppo_models

torch.set_num_threads(1)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 4
rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 7
orig = lean._vector_stepper


def make(direct):
    env = add_episode_stats(make_env("PointMassPush", pixels=False, num_workers=n, parallel=False))
    torch.manual_seed(0)
    actor = make_ppo_models(env, "frozen", latent_key="observation").actor
    col = lean.LeanCollector(env, actor, frames_per_batch=2048, total_frames=10**9)
    col.set_seed(0)
    col.reset()
    return col


cols = {d: make(d) for d in (False, True)}
res = {False: [], True: []}
outs = {}
for r in range(rounds):
    for d in (False, True):
        lean._vector_stepper = orig if d else (lambda vec: None)
        torch.manual_seed(r)
        t0 = time.process_time()
        b = cols[d].rollout()
        res[d].append(time.process_time() - t0)
        outs[d] = b
    same = all(
        torch.equal(outs[False].get(k), outs[True].get(k)) for k in outs[False].keys(True, True)
    )
    print(r, {d: round(res[d][-1], 3) for d in res}, "same batch" if same else "DIFFERENT")
m = {d: statistics.median(v) for d, v in res.items()}
print(
    "median s/2048 frames: via SyncVectorEnv.step",
    round(m[False], 4),
    "direct",
    round(m[True], 4),
    "speed-up",
    round(m[False] / m[True], 3),
)
