"""Issue 16's speed levers keep results as they were: the multi-tensor (foreach) Adam gives
the same numbers, bit for bit, as torch's per-tensor loop."""

from __future__ import annotations

import torch
from torch import nn

from trl_staterep.envs import make_env
from trl_staterep.rl.config import PPOConfig
from trl_staterep.rl.models import make_ppo_models
from trl_staterep.rl.update import PPOUpdate
from trl_staterep.training.encoder import make_optimizer


def _state_env():
    return make_env("PointMassPush", pixels=False)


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
    # Session 12: one small group runs the flat Adam (tests/test_ppo_update_speed.py), whose
    # state_dict and plain take-over keep foreach; a large model keeps torch's foreach Adam.
    from trl_staterep.training.flat import FlatOptimizer

    m = make_ppo_models(_state_env(), "frozen", latent_key="observation")
    update = PPOUpdate(m.actor, m.critic, PPOConfig())
    opt = update.optimizer
    assert type(opt) is FlatOptimizer and opt.optimizer_class is torch.optim.Adam
    assert opt.defaults["foreach"]
    from trl_staterep.modules import build_encoder

    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 36, "width": 8})
    ft = make_ppo_models(make_env("PointMassPush", image_size=36), "finetune", encoder=enc)
    update = PPOUpdate(ft.actor, ft.critic, PPOConfig(), operator=ft.operator, encoder=enc)
    assert len(update.optimizer.param_groups) == 2  # policy + encoder: torch's Adam
    assert type(update.optimizer) is torch.optim.Adam and update.optimizer.defaults["foreach"]
