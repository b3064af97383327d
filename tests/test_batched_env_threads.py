"""make_env's batched envs keep torch's thread count across close (session 9's 4-env defect).

TorchRL's ``SerialEnv.close`` raises the count to ``min(T0, n + workers)`` (``T0``: the count
when torchrl was imported); under load that made 4-env collection ~17x slower. These tests
set ``torchrl._THREAD_POOL_INIT`` above the current count to reproduce a process that
imported torchrl before lowering its threads, and check that our envs give the same
rollouts as TorchRL's own.
"""

import pytest
import torch
import torchrl
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, SerialEnv
from torchrl.envs.utils import RandomPolicy

import trl_staterep  # noqa: F401
from trl_staterep.envs import make_env
from trl_staterep.envs.batched import KeepThreadsParallelEnv, KeepThreadsSerialEnv

ID = "trl_staterep/PointMassPush-v0"


def _single():
    return GymEnv(ID)


@pytest.fixture
def high_thread_pool(monkeypatch):
    """torch at 1 thread, torchrl imported (it believes) when torch had 4."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    monkeypatch.setattr(torchrl, "_THREAD_POOL_INIT", 4)
    yield
    torch.set_num_threads(before)


def test_torchrl_serial_env_close_raises_threads(high_thread_pool):
    # The defect the classes work around; if torchrl stops doing this, they can go.
    env = SerialEnv(2, _single)
    env.rollout(2)
    env.close()
    if torch.get_num_threads() == 1:
        pytest.skip("this torchrl no longer raises the thread count on close")
    assert torch.get_num_threads() == 3


def test_make_env_serial_keeps_threads_after_rollout_and_collector(high_thread_pool):
    env = make_env("PointMassPush", pixels=False, num_workers=2, parallel=False)
    assert isinstance(env, KeepThreadsSerialEnv)
    env.rollout(2)
    env.close()
    assert torch.get_num_threads() == 1
    # A collector closes its env after the last batch: the next batch's updates run after.
    env = make_env("PointMassPush", pixels=False, num_workers=2, parallel=False)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=8, total_frames=16)
    for _ in collector:
        assert torch.get_num_threads() == 1
    collector.shutdown()
    assert torch.get_num_threads() == 1


def test_close_keeps_a_count_the_caller_changed(high_thread_pool):
    env = KeepThreadsSerialEnv(2, _single)
    env.rollout(2)
    torch.set_num_threads(2)
    env.close()
    assert torch.get_num_threads() == 2


def test_keep_threads_serial_env_rollouts_equal_torchrl_serial_env():
    ours, theirs = KeepThreadsSerialEnv(3, _single), SerialEnv(3, _single)
    try:
        rollouts = []
        for env in (ours, theirs):
            env.set_seed(7)
            torch.manual_seed(0)
            rollouts.append(env.rollout(250, break_when_any_done=False))  # crosses resets
        a, b = rollouts
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), key
        assert bool(a["next", "done"].any())
    finally:
        ours.close()
        theirs.close()


@pytest.mark.slow
def test_make_env_parallel_restores_threads(high_thread_pool):
    torch.set_num_threads(3)
    env = make_env("PointMassPush", pixels=False, num_workers=2, parallel=True)
    assert isinstance(env, KeepThreadsParallelEnv)
    env.rollout(2)
    assert torch.get_num_threads() == 1  # TorchRL leaves cores to the workers meanwhile
    env.close()
    assert torch.get_num_threads() == 3


def test_train_ppo_keeps_threads_with_torchrl_serial_env(high_thread_pool):
    # An env_fn of the user's own with TorchRL's SerialEnv: the direct collector closes it
    # after collecting the last batch, before that batch's update.
    from trl_staterep.rl.loop import train_ppo
    from trl_staterep.rl.models import make_ppo_models

    def env_fn():
        return SerialEnv(2, _single)

    models = make_ppo_models(env_fn(), "frozen", latent_key="observation")
    seen = []
    cfg = {"total_frames": 32, "frames_per_batch": 16, "minibatch_size": 8, "epochs": 1}
    train_ppo(
        env_fn,
        models.actor,
        models.critic,
        cfg,
        progress=False,
        on_batch=lambda data: seen.append(torch.get_num_threads()),
    )
    assert seen == [1, 1]
    assert torch.get_num_threads() == 1
