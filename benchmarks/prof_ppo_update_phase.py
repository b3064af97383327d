"""cProfile of the PPO update phase (PointMassPush state, one 2048-step batch, 10 epochs,
minibatch 1024), 3 phases; ours (the library on PYTHONPATH) or SB3's train().

    PYTHONPATH=$PWD python benchmarks/prof_ppo_update_phase.py ours /tmp/prof_ours.txt
    PYTHONPATH=$PWD:/path/to/sb3 python benchmarks/prof_ppo_update_phase.py sb3 /tmp/prof_sb3.txt

With an older checkout on PYTHONPATH (no ``EpochMinibatches``), ours runs its replay buffer.
"""

import copy
import cProfile
import io
import logging
import os
import pstats
import sys
import time

import torch

logging.getLogger("torchrl").setLevel(logging.WARNING)
torch.set_num_threads(1)
which = sys.argv[1]
out = sys.argv[2]
if which == "sb3":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bench_ppo_sb3 as b

    model = b.sb3_model("pointmass", "env", 1, 2048, 1024, 10)
    model.learn(total_timesteps=2048)
    model.train()
    t0 = time.process_time()
    model.train()
    print("cpu s per phase", time.process_time() - t0)
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(3):
        model.train()
    pr.disable()
else:
    import trl_staterep.rl.loop as loop
    from trl_staterep.envs import make_env
    from trl_staterep.rl.advantage import StepValues, make_gae
    from trl_staterep.rl.collection import add_episode_stats
    from trl_staterep.rl.config import PPOConfig
    from trl_staterep.rl.models import make_ppo_models
    from trl_staterep.rl.update import PPOUpdate, add_metrics

    torch.manual_seed(0)
    env = add_episode_stats(make_env("PointMassPush", pixels=False))
    m0 = make_ppo_models(env, "frozen", latent_key="observation")
    with torch.no_grad():
        data0 = env.rollout(2048, m0.actor, break_when_any_done=False)
    data0.refine_names("time")
    c = PPOConfig(frames_per_batch=2048, minibatch_size=1024, epochs=10, lr=1e-4)

    def phase(n):
        m = copy.deepcopy(m0)
        update = PPOUpdate(m.actor, m.critic, c)
        sv, gae = StepValues(m.critic), make_gae(c, None)
        if hasattr(loop, "EpochMinibatches"):
            mb = loop.EpochMinibatches(2048, c.minibatch_size, "cpu")
            epoch = mb.epoch
        else:
            from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
            from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

            buf = TensorDictReplayBuffer(
                storage=LazyTensorStorage(2048),
                sampler=SamplerWithoutReplacement(),
                batch_size=c.minibatch_size,
            )

            def epoch(d):
                buf.extend(d.reshape(-1))
                yield from buf

        data = data0.clone()
        reuse = sv.plan(data)
        data = data.select(*update.update_keys(), strict=False)
        torch.manual_seed(0)
        sums = {}
        t0 = time.process_time()
        for _ in range(n):
            for _ in range(c.epochs):
                with torch.no_grad():
                    data = gae(sv(data)) if reuse else update.advantage(data)
                for bt in epoch(data):
                    add_metrics(sums, update.step(bt))
        return time.process_time() - t0, update

    phase(1)
    print(
        "cpu s per phase", min(phase(1)[0] for _ in range(3)), type(phase(1)[1].optimizer).__name__
    )
    pr = cProfile.Profile()
    pr.enable()
    phase(3)
    pr.disable()
s = io.StringIO()
st = pstats.Stats(pr, stream=s)
st.sort_stats("cumulative").print_stats(80)
st.sort_stats("tottime").print_stats(30)
open(out, "w").write(s.getvalue())
print(s.getvalue().splitlines()[0:3])
