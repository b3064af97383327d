"""Issue 16's speed levers keep results as they were: the collector's CollectionPolicy and
the multi-tensor Adam give the same numbers, bit for bit, as the paths they replace."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_staterep.envs import make_env
from trl_staterep.rl.collection import (
    CollectionPolicy,
    EpisodeStatsEnvFactory,
    collection_policy,
    make_collector,
)
from trl_staterep.rl.config import PPOConfig
from trl_staterep.rl.models import make_ppo_models
from trl_staterep.rl.update import PPOUpdate
from trl_staterep.training.encoder import make_optimizer


def _state_env():
    return make_env("PointMassPush", pixels=False)


def _actor(arch="latent", env=None):
    torch.manual_seed(0)
    env = env or _state_env()
    key = {"latent_key": "observation"} if arch == "latent" else {}
    return make_ppo_models(env, arch, **key).actor


def _outputs(policy, td, steps=5):
    """``steps`` random-mode calls from one seed: every output of every call."""
    torch.manual_seed(123)
    outs = []
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(steps):
            out = policy(td.clone())
            outs.append({k: out.get(k).clone() for k in policy.out_keys})
    return outs


@pytest.mark.parametrize("arch", ["latent", "mlp_pixels"])
def test_collection_policy_draws_what_the_actor_draws(arch):
    env = _state_env() if arch == "latent" else make_env("PointMassPush", image_size=16)
    actor = _actor(arch, env)
    policy = collection_policy(actor)
    assert isinstance(policy, CollectionPolicy)
    td = env.reset()
    mine, theirs = _outputs(policy, td), _outputs(actor, td)
    assert policy.checked and not policy.fallback
    assert sorted(mine[0]) == sorted(actor.out_keys)
    for a, b in zip(mine, theirs, strict=True):
        for k in b:
            assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
    # the draws are random draws, not a constant
    assert not torch.equal(mine[0]["action"], mine[1]["action"])


def test_collection_policy_follows_the_actor_weights():
    actor = _actor()
    policy = collection_policy(actor)
    td = _state_env().reset()
    _outputs(policy, td, 1)  # the checked first call
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.1)  # an optimiser step, in place
    for a, b in zip(_outputs(policy, td), _outputs(actor, td), strict=True):
        assert torch.equal(a["action"], b["action"])
        assert torch.equal(a["action_log_prob"], b["action_log_prob"])


def test_collection_policy_deterministic_mode_is_the_actor():
    actor = _actor()
    policy = collection_policy(actor)
    td = _state_env().reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = policy(td.clone()), actor(td.clone())
    assert torch.equal(a["action"], b["action"])
    assert not policy.checked  # the fast path never ran


def test_collection_policy_falls_back_to_the_actor_on_any_difference(monkeypatch):
    actor = _actor()
    policy = collection_policy(actor)
    fast = policy._fast

    def off_by_a_bit(td):
        out = fast(td)
        out.set("action_log_prob", out.get("action_log_prob") + 1e-6)
        return out

    monkeypatch.setattr(policy, "_fast", off_by_a_bit)
    td = _state_env().reset()
    with pytest.warns(RuntimeWarning, match="differ"):
        mine = _outputs(policy, td)
    assert policy.fallback
    for a, b in zip(mine, _outputs(actor, td), strict=True):
        assert torch.equal(a["action_log_prob"], b["action_log_prob"])


def test_collection_policy_leaves_other_actors_alone():
    env = make_env("PointMassPush", image_size=36)
    finetune = make_ppo_models(
        env,
        "finetune",
        encoder=nn.Sequential(nn.Flatten(), nn.Linear(3 * 36 * 36, 4)),
    ).actor
    assert collection_policy(finetune) is finetune  # a trunk before the head: not the form
    plain = TensorDictModule(nn.Linear(8, 2), ["observation"], ["action"])
    assert collection_policy(plain) is plain


def test_collector_batches_are_bit_identical_with_and_without_the_fast_policy():
    env_fn = EpisodeStatsEnvFactory(_state_env)
    cfg = PPOConfig(total_frames=64, frames_per_batch=64, minibatch_size=64)
    batches = []
    for fast in (True, False):
        actor = _actor(env=env_fn())
        collector = make_collector(env_fn, actor, cfg, torch.device("cpu"), 64, fast_policy=fast)
        assert isinstance(collector.policy, CollectionPolicy) == fast
        collector.set_seed(0)
        collector.reset()
        batches.append(next(iter(collector)))
        collector.shutdown()
    a, b = batches
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for k in a.keys(True, True):
        assert torch.equal(a.get(k), b.get(k)), k


def _adam_run(foreach: bool, make) -> list[torch.Tensor]:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(8, 32), nn.Tanh(), nn.Linear(32, 8))
    opt = make(net, foreach)
    g = torch.Generator().manual_seed(1)
    for _ in range(50):
        x = torch.randn(16, 8, generator=g)
        opt.zero_grad()
        ((net(x) - x) ** 2).mean().backward()
        opt.step()
    return [p.detach().clone() for p in net.parameters()]


def test_make_optimizer_uses_foreach_adam_with_the_same_numbers():
    opt = make_optimizer({"name": "adam", "lr": 1e-3}, nn.Linear(2, 2).parameters())
    assert opt.defaults["foreach"] is True
    given = make_optimizer(
        {"name": "adam", "lr": 1e-3, "foreach": False}, nn.Linear(2, 2).parameters()
    )
    assert given.defaults["foreach"] is False  # an explicit choice is kept

    def make(net, foreach):
        return make_optimizer({"name": "adam", "lr": 1e-2, "foreach": foreach}, net.parameters())

    for a, b in zip(_adam_run(True, make), _adam_run(False, make), strict=True):
        assert torch.equal(a, b)


def test_ppo_update_optimizer_is_foreach_adam():
    m = make_ppo_models(_state_env(), "latent", latent_key="observation")
    update = PPOUpdate(m.actor, m.critic, PPOConfig())
    assert type(update.optimizer) is torch.optim.Adam and update.optimizer.defaults["foreach"]
