"""In-process A/B of the whole train_ppo loop: session 12's code against main's forms
(functional ClipPPOLoss, torch's foreach Adam, the replay buffer, SyncVectorEnv.step),
alternated, process CPU time and wall time.

``bench_ppo_sb3.run_ours`` (the benchmark's ``ours`` loop: ``train_ppo``, 4,096 frames,
n_steps 2048, minibatch 1024, 10 epochs) runs ``rounds`` + 1 times per form in one process
(round 0 is a warm-up), alternating: ``session12`` is the library as it is, ``main-forms``
patches back main's forms of the four levers. Run from the repository root:

    PYTHONPATH=$PWD:/path/to/sb3 python benchmarks/bench_ppo_loop_levers.py pointmass 1 5
"""

import json
import os
import statistics
import sys
import time
import types

import torch

torch.set_num_threads(1)
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
import bench_ppo_sb3 as b  # noqa: E402  (after the sys.path line)
from torchrl.objectives import ClipPPOLoss  # noqa: E402  (after the sys.path line)

import trl_staterep.rl.lean as LN  # noqa: E402  (after the sys.path line)
import trl_staterep.rl.loop as L  # noqa: E402  (after the sys.path line)
import trl_staterep.rl.update as U  # noqa: E402  (after the sys.path line)

env, n, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
orig = {
    "init": ClipPPOLoss.__init__,
    "adam": U.make_adam,
    "epoch": L.EpochMinibatches.epoch,
    "vec": LN._vector_stepper,
}


def set_main(on):
    if on:

        def init(self, *a, **k):
            k["functional"] = True
            orig["init"](self, *a, **k)

        ClipPPOLoss.__init__ = init
        U.make_adam = lambda groups, cfg: torch.optim.Adam(
            groups, eps=cfg.adam_eps, weight_decay=cfg.weight_decay, foreach=True
        )

        def epoch(self, data):
            buffer = self._replay_buffer()
            buffer.extend(data.reshape(-1))
            yield from buffer

        L.EpochMinibatches.epoch = epoch
        LN._vector_stepper = lambda vec: None
    else:
        ClipPPOLoss.__init__ = orig["init"]
        U.make_adam = orig["adam"]
        L.EpochMinibatches.epoch = orig["epoch"]
        LN._vector_stepper = orig["vec"]


a = types.SimpleNamespace(n_steps=2048, batch_size=1024, epochs=10)
res = {"main-forms": [], "session12": []}
cpu = {"main-forms": [], "session12": []}
for r in range(rounds + 1):
    for name in res:
        set_main(name == "main-forms")
        t0 = time.process_time()
        fps = b.run_ours(env, 4096, a, n)
        if r:  # round 0: warm-up
            res[name].append(fps)
            cpu[name].append(time.process_time() - t0)
    if r:
        print(
            f"round {r}: "
            + ", ".join(f"{k} {res[k][-1]:.0f} frames/s ({cpu[k][-1]:.2f} cpu s)" for k in res),
            flush=True,
        )
ratio_wall = statistics.median(
    [s / m for s, m in zip(res["session12"], res["main-forms"], strict=True)]
)
ratio_cpu = statistics.median(
    [m / s for s, m in zip(cpu["session12"], cpu["main-forms"], strict=True)]
)
print(
    json.dumps(
        {
            "env": env,
            "num_envs": n,
            "fps": res,
            "cpu_s": cpu,
            "speedup_wall_median_round": ratio_wall,
            "speedup_cpu_median_round": ratio_cpu,
            "load": os.getloadavg(),
        }
    )
)
