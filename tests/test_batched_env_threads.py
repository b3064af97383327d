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
from trl_staterep.envs.batched import (
    KeepThreadsParallelEnv,
    KeepThreadsSerialEnv,
    SyncVectorGymEnv,
)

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
    env = make_env("PointMassPush", pixels=False, num_workers=2, parallel=False, vector=False)
    assert isinstance(env, KeepThreadsSerialEnv)
    env.rollout(2)
    env.close()
    assert torch.get_num_threads() == 1
    # A collector closes its env after the last batch: the next batch's updates run after.
    env = make_env("PointMassPush", pixels=False, num_workers=2, parallel=False, vector=False)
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


# --------------------------------------------------------------- SyncVectorGymEnv = SerialEnv
def _assert_same_env(a, b):
    for name in ("observation_spec", "full_done_spec", "full_reward_spec", "action_spec"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.batch_size == b.batch_size


def _assert_same_rollout(a, b, steps, seed=7):
    outs = []
    for env in (a, b):
        env.set_seed(seed)
        torch.manual_seed(0)
        outs.append(env.rollout(steps, RandomPolicy(env.action_spec), break_when_any_done=False))
    x, y = outs
    assert set(x.keys(True, True)) == set(y.keys(True, True))
    for key in x.keys(True, True):
        assert torch.equal(x[key], y[key]), key
    return x


def _vector_and_serial(**kw):
    return (
        make_env(num_workers=3, parallel=False, vector=True, **kw),
        make_env(num_workers=3, parallel=False, vector=False, **kw),
    )


@pytest.mark.parametrize(
    "kw",
    [
        {"name": "PointMassPush", "pixels": False},
        {"name": "PointMassPush", "image_size": 16},
        {"name": "BoxStacking", "image_size": 16},
    ],
    ids=["pointmass-state", "pointmass-pixels", "boxstacking"],
)
def test_make_env_vector_equals_serial(kw):
    vec, ser = _vector_and_serial(**kw)
    try:
        assert isinstance(vec, SyncVectorGymEnv) and isinstance(ser, KeepThreadsSerialEnv)
        _assert_same_env(vec, ser)
        assert vec.set_seed(5) == ser.set_seed(5)
        steps = 210 if kw["name"] == "PointMassPush" else 60  # past the 200 / 50-step limits
        out = _assert_same_rollout(vec, ser, steps)
        assert bool(out["next", "done"].any())
    finally:
        vec.close()
        ser.close(raise_if_closed=False)


def test_make_env_vector_equals_serial_kuka():
    pytest.importorskip("pybullet")
    vec, ser = _vector_and_serial(name="KukaGrasp", image_size=16, num_objects=1, max_steps=4)
    try:
        _assert_same_env(vec, ser)
        out = _assert_same_rollout(vec, ser, 9)
        assert bool(out["next", "done"].any())
    finally:
        vec.close()
        ser.close(raise_if_closed=False)


def test_sync_vector_gym_env_partial_resets_equal_serial_env():
    # Copies with different episode lengths: done copies reset alone, mid-episode for others.
    import gymnasium as gym

    lengths = (3, 5, 8)

    def gym_copy(n):
        return lambda: gym.make(ID, max_episode_steps=n)

    def torchrl_copy(n):
        return lambda: GymEnv(ID, max_episode_steps=n, device="cpu")

    vec = SyncVectorGymEnv([gym_copy(n) for n in lengths])
    ser = SerialEnv(3, [torchrl_copy(n) for n in lengths], device="cpu")
    try:
        _assert_same_env(vec, ser)
        out = _assert_same_rollout(vec, ser, 30)
        assert out["next", "done"].squeeze(-1).sum(-1).tolist() == [30 // n for n in lengths]
        # a collector (its own reset, traj ids, split of the rollout) on each
        batches = []
        for env in (vec, ser):
            torch.manual_seed(0)
            collector = Collector(
                env, RandomPolicy(env.action_spec), frames_per_batch=24, total_frames=48
            )
            collector.set_seed(11)
            batches.append([b.clone() for b in collector])
            collector.shutdown()
        for x, y in zip(*batches, strict=True):
            for key in x.keys(True, True):
                assert torch.equal(x[key], y[key]), key
    finally:
        vec.close()
        ser.close(raise_if_closed=False)


def test_sync_vector_gym_env_bad_input():
    with pytest.raises(ValueError, match="env_fns must be a non-empty list"):
        SyncVectorGymEnv([])
    with pytest.raises(ValueError, match="vector must be a bool"):
        make_env("PointMassPush", num_workers=2, vector="yes")


def test_train_ppo_vector_env_equals_serial_env():
    # The recipes' path: PPOEnvFactory -> make_env; losses, batches and weights all equal.
    from trl_staterep.rl.envs import PPOEnvFactory
    from trl_staterep.rl.loop import train_ppo
    from trl_staterep.rl.models import make_ppo_models

    runs = []
    for vector in (True, False):
        env_fn = PPOEnvFactory(
            "PointMassPush",
            image_size=16,
            num_workers=3,
            vector=vector,
            env_kwargs={"max_episode_steps": 7},
        )
        torch.manual_seed(0)
        models = make_ppo_models(env_fn(), "frozen", latent_key="observation")
        data, logged = [], []

        class Log:
            def __init__(self, rows):
                self.rows = rows

            def log_scalars(self, metrics, step):
                self.rows.append({k: v for k, v in metrics.items() if not k.startswith("time/")})

        cfg = {"total_frames": 48, "frames_per_batch": 24, "minibatch_size": 12, "epochs": 2}
        train_ppo(
            env_fn,
            models.actor,
            models.critic,
            cfg,
            progress=False,
            logger=Log(logged),
            on_batch=lambda d, out=data: out.append(d.clone()),
        )
        runs.append((data, logged, models.actor.state_dict(), models.critic.state_dict()))
    (d1, l1, a1, c1), (d2, l2, a2, c2) = runs
    assert l1 == l2
    for x, y in zip(d1, d2, strict=True):
        assert set(x.keys(True, True)) == set(y.keys(True, True))
        for key in x.keys(True, True):
            assert torch.equal(x[key], y[key]), key
    for s1, s2 in ((a1, a2), (c1, c2)):
        assert s1.keys() == s2.keys()
        for key in s1:
            assert torch.equal(s1[key], s2[key]), key
    assert any(bool(x["next", "done"].any()) for x in d1)
