"""The PPO update's speed levers give TorchRL's numbers bit for bit (torch.equal): ClipPPOLoss
without its functional parameter copy, the flat Adam for one small parameter group, and the
epoch minibatches drawn like the replay buffer's."""

from __future__ import annotations

import copy

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives import ClipPPOLoss

from trl_staterep.envs import make_env
from trl_staterep.rl.collection import add_episode_stats
from trl_staterep.rl.config import PPOConfig
from trl_staterep.rl.loop import EpochMinibatches
from trl_staterep.rl.models import make_ppo_models
from trl_staterep.rl.update import PPOUpdate, make_adam, param_groups
from trl_staterep.training.flat import FlatOptimizer


def _batch(n: int = 64):
    torch.manual_seed(0)
    env = add_episode_stats(make_env("PointMassPush", pixels=False))
    models = make_ppo_models(env, "frozen", latent_key="observation")
    update = PPOUpdate(models.actor, models.critic, PPOConfig())
    with torch.no_grad():
        data = update.advantage(env.rollout(n, models.actor, break_when_any_done=False))
    return models, data


def _plain_loss(models, cfg: PPOConfig, functional: bool) -> ClipPPOLoss:
    """TorchRL's own ``ClipPPOLoss`` with ``cfg``'s settings: the reference the library's
    loss must match bit for bit."""
    return ClipPPOLoss(
        actor_network=models.actor,
        critic_network=models.critic,
        clip_epsilon=cfg.clip_epsilon,
        entropy_bonus=True,
        entropy_coeff=cfg.entropy_coeff,
        critic_coeff=cfg.critic_coeff,
        loss_critic_type=cfg.loss_critic_type,
        normalize_advantage=cfg.normalize_advantage,
        clip_value=cfg.clip_value,
        functional=functional,
    )


@pytest.mark.parametrize(("n", "mb"), [(12, 4), (10, 4), (8, 8)])
def test_epoch_minibatches_are_the_replay_buffers(n, mb):
    from tensordict import TensorDict

    td = TensorDict({"x": torch.arange(n), "y": torch.randn(n, 3)}, [n])
    ref = TensorDictReplayBuffer(
        storage=LazyTensorStorage(n), sampler=SamplerWithoutReplacement(), batch_size=mb
    )
    got = EpochMinibatches(n, mb, "cpu")

    def run(epoch):
        torch.manual_seed(7)
        out = []
        for _ in range(3):
            for b in epoch(td):
                out.append((b["x"].clone(), b["y"].clone(), torch.rand(2)))  # draws in between
            out.append(torch.rand(1))  # e.g. the next batch's collection
        return out, torch.get_rng_state()

    def buffer_epoch(data):
        ref.extend(data)
        yield from ref

    (a, sa), (b, sb) = run(buffer_epoch), run(got.epoch)
    assert len(a) == len(b) and torch.equal(sa, sb)
    for u, v in zip(a, b, strict=True):
        u, v = (u, v) if isinstance(u, tuple) else ((u,), (v,))
        assert all(torch.equal(x, y) for x, y in zip(u, v, strict=True))


def test_epoch_minibatches_of_another_size_go_through_the_buffer():
    from tensordict import TensorDict

    mb = EpochMinibatches(8, 4, "cpu")
    td = TensorDict({"x": torch.arange(6)}, [6])
    rows = torch.cat([b["x"] for b in mb.epoch(td)])
    assert mb._buffer is not None and sorted(rows.tolist()) == list(range(6))
    # Every row once in every epoch, at any size: a larger batch (TorchRL rounds a batch up to
    # a multiple of the envs: 66 frames for 64 over 3 envs) used to wrap the 8-row storage
    # round, and a smaller one to sit beside the previous epoch's copy.
    for n in (6, 11, 11, 8, 3):
        td = TensorDict({"x": torch.arange(n)}, [n])
        for _ in range(2):
            rows = torch.cat([b["x"] for b in mb.epoch(td)])
            assert sorted(rows.tolist()) == list(range(n)), n


def test_loss_without_the_functional_copy_gives_the_same_values_and_gradients():
    models, data = _batch()
    cfg = PPOConfig(entropy_coeff=0.01)
    outs = []
    for functional in (True, False):
        m = copy.deepcopy(models)
        loss = _plain_loss(m, cfg, functional)
        groups = param_groups(loss, None, None, cfg)
        torch.manual_seed(1)
        td = loss(data.clone())
        total = td["loss_objective"] + td["loss_critic"] + td["loss_entropy"]
        total.backward()
        outs.append((td, [p.grad.clone() for p in groups[0]["params"]], groups))
    (a, ga, groups_a), (b, gb, groups_b) = outs
    assert set(a.keys()) == set(b.keys())
    for k in a.keys():
        assert torch.equal(a[k], b[k]), k
    assert len(ga) == len(gb) and all(torch.equal(x, y) for x, y in zip(ga, gb, strict=True))
    # the same parameter order (checkpoints' optimiser state), here by shape
    shapes = [[tuple(p.shape) for p in g["params"]] for g in (groups_a[0], groups_b[0])]
    assert shapes[0] == shapes[1]
    # and PPOUpdate builds it that way
    assert PPOUpdate(models.actor, models.critic, cfg).loss.functional is False


@pytest.mark.parametrize("coeff", [0.0, 0.01])
def test_entropy_without_a_graph_at_coefficient_zero_gives_the_same_numbers(coeff):
    from trl_staterep.rl.update import make_ppo_loss

    models, data = _batch()
    cfg = PPOConfig(entropy_coeff=coeff)
    outs = []
    for ours in (True, False):
        m = copy.deepcopy(models)
        if ours:
            loss = make_ppo_loss(m.actor, m.critic, cfg)[0]
            assert isinstance(loss, ClipPPOLoss) and type(loss) is not ClipPPOLoss
        else:
            loss = _plain_loss(m, cfg, functional=False)
        torch.manual_seed(3)
        td = loss(data.clone())
        # the speed lever: at coefficient 0 the entropy term has no graph to go back through
        assert td["loss_entropy"].requires_grad is (not ours or coeff != 0.0)
        total = td["loss_objective"] + td["loss_critic"] + td["loss_entropy"]
        total.backward()
        params = [*m.actor.parameters(), *m.critic.parameters()]
        outs.append((td, [p.grad.clone() for p in params], torch.get_rng_state()))
    (a, ga, ra), (b, gb, rb) = outs
    assert set(a.keys()) == set(b.keys())
    for k in a.keys():
        assert torch.equal(a[k], b[k]), k
    assert len(ga) == len(gb) and all(torch.equal(x, y) for x, y in zip(ga, gb, strict=True))
    assert torch.equal(ra, rb)  # the same Monte-Carlo draw, so the same RNG stream after


def test_entropy_keeps_its_graph_for_a_learned_or_per_head_coefficient():
    from trl_staterep.rl.update import make_ppo_loss

    models, data = _batch()
    loss = make_ppo_loss(models.actor, models.critic, PPOConfig(entropy_coeff=0.0))[0]
    with torch.no_grad():
        loss.entropy_coeff.fill_(0.05)  # a coefficient changed after construction
    assert loss(data.clone())["loss_entropy"].requires_grad


def test_flat_adam_steps_like_torch_adam_with_annealing_and_checkpoints():
    models, data = _batch()
    cfg = PPOConfig(anneal_lr=True)
    runs = []
    for flat in (True, False):
        m = copy.deepcopy(models)
        update = PPOUpdate(m.actor, m.critic, cfg)
        assert isinstance(update.optimizer, FlatOptimizer) is True
        if not flat:
            groups = param_groups(update.loss, None, None, cfg)
            update.optimizer = torch.optim.Adam(
                groups, eps=cfg.adam_eps, weight_decay=cfg.weight_decay, foreach=True
            )
        torch.manual_seed(2)
        norms = []
        for i in range(4):
            update.anneal(1.0 - i / 8)
            norms.append(update.step(data[i * 16 : (i + 1) * 16]).grad_norm)
        params = [p.detach().clone() for p in [*m.actor.parameters(), *m.critic.parameters()]]
        runs.append((params, norms, update.optimizer.state_dict()))
    (pa, na, sa), (pb, nb, sb) = runs
    assert na == nb and all(torch.equal(x, y) for x, y in zip(pa, pb, strict=True))
    assert sa["param_groups"] == sb["param_groups"]  # name, base_lr, the annealed lr
    for i, state in sb["state"].items():
        assert all(torch.equal(state[k], sa["state"][i][k]) for k in state)
    # a torch Adam checkpoint loads into the flat one and back
    m = copy.deepcopy(models)
    flat = make_adam(param_groups(PPOUpdate(m.actor, m.critic, cfg).loss, None, None, cfg), cfg)
    flat.load_state_dict(sb)
    assert flat.state_dict()["param_groups"] == sb["param_groups"]


def test_flat_adam_only_for_one_small_group():
    big = torch.nn.Linear(1024, 512)
    small = torch.nn.Linear(3, 2)
    cfg = PPOConfig()

    def groups(*mods):
        return [
            {"params": list(m.parameters()), "lr": 1e-3, "name": f"g{i}", "base_lr": 1e-3}
            for i, m in enumerate(mods)
        ]

    assert type(make_adam(groups(small), cfg)) is FlatOptimizer
    assert type(make_adam(groups(big), cfg)) is torch.optim.Adam
    assert type(make_adam(groups(small, torch.nn.Linear(3, 2)), cfg)) is torch.optim.Adam
    # a flat optimiser that falls back to the plain one keeps the group's own keys
    opt = make_adam(groups(small), cfg)
    small(torch.ones(1, 3))[0, 0].backward()
    small.bias.grad = None  # a parameter without a gradient: the plain optimiser takes over
    opt.step()
    assert not opt.flat and opt.param_groups[0]["name"] == "g0"


def test_ppo_on_a_state_env_does_not_import_the_encoder_training_stack():
    # train_ppo's Adam comes from training.flat. Importing it through the training package
    # used to load the datasets, the losses and the planners (networkx, scipy): 0.6 s of a
    # first train_ppo call. A fresh process, so that no other test has imported them.
    from tests.helpers import fresh_python

    code = (
        "import sys, torch\n"
        "from trl_staterep.envs import make_env\n"
        "from trl_staterep.rl.loop import train_ppo\n"
        "from trl_staterep.rl.models import make_ppo_models\n"
        "env_fn = lambda: make_env('PointMassPush', pixels=False)\n"
        "m = make_ppo_models(env_fn(), 'frozen', latent_key='observation')\n"
        "cfg = dict(total_frames=64, frames_per_batch=32, minibatch_size=16, epochs=1,\n"
        "           seed=0, success_threshold=None)\n"
        "res = train_ppo(env_fn, m.actor, m.critic, cfg, progress=False)\n"
        "heavy = ('networkx', 'trl_staterep.objectives', 'trl_staterep.training.encoder',\n"
        "         'trl_staterep.planning')\n"
        "print(res.frames, sorted(k for k in heavy if k in sys.modules))\n"
        "import trl_staterep.training as t\n"
        "print(t.FlatOptimizer.__module__, t.train_step.__module__)\n"
    )
    out = fresh_python(code).split("\n")
    assert out[0] == "64 []", out
    # the package's names still load on first use
    assert out[1] == "trl_staterep.training.flat trl_staterep.training.encoder"
