"""Issue 16: ``FlatOptimizer`` (the default Adam/AdamW of ``make_optimizer`` on CPU) gives the
plain torch optimiser's numbers bit for bit, and its checkpoints are the plain format."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from trl_staterep.training.encoder import FLAT_MAX_NUMEL, make_optimizer, optimizer_name
from trl_staterep.training.flat import FlatOptimizer


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(5, 7), nn.Tanh(), nn.Linear(7, 3), nn.Linear(3, 3, bias=False))


def _bits(params) -> list[torch.Tensor]:
    return [p.detach().clone().view(torch.int32) for p in params]


def _grads(params, g: torch.Generator) -> list[torch.Tensor]:
    # gradients over eight orders of magnitude, so every branch of Adam's arithmetic is hit
    return [
        torch.randn(p.shape, generator=g) * 10.0 ** float(torch.randint(-6, 3, (1,), generator=g))
        for p in params
    ]


@pytest.mark.parametrize(
    "cls,kw",
    [
        (torch.optim.Adam, {"lr": 1e-2}),
        (torch.optim.Adam, {"lr": 1e-3, "amsgrad": True, "weight_decay": 1e-2}),
        (torch.optim.AdamW, {"lr": 3e-3, "weight_decay": 0.1, "foreach": False}),
    ],
)
def test_flat_gives_the_plain_optimisers_numbers_and_state(cls, kw):
    a, b = _net(), _net()
    plain = cls(a.parameters(), **{"foreach": True, **kw})
    flat = FlatOptimizer(b.parameters(), cls, **{"foreach": True, **kw})
    g = torch.Generator().manual_seed(1)
    for step in range(25):
        gs = _grads(list(a.parameters()), g)
        for net in (a, b):
            for p, gg in zip(net.parameters(), gs, strict=True):
                p.grad = gg.clone()
        plain.step()
        flat.step()
        if step == 10:  # lr schedule: edits param_groups, the flat copy follows
            for opt in (plain, flat):
                opt.param_groups[0]["lr"] *= 0.5
    assert flat.flat
    for x, y in zip(_bits(a.parameters()), _bits(b.parameters()), strict=True):
        assert torch.equal(x, y)
    sa, sb = plain.state_dict(), flat.state_dict()
    assert sa["param_groups"] == sb["param_groups"]
    assert sa["state"].keys() == sb["state"].keys()
    for i, s in sa["state"].items():
        assert list(s) == list(sb["state"][i])
        for k, v in s.items():
            assert torch.equal(v, sb["state"][i][k]), (i, k)


def test_checkpoints_load_either_way_and_continue_identically():
    a, b, c = _net(), _net(), _net()
    plain = torch.optim.Adam(a.parameters(), lr=1e-2, foreach=True)
    flat = FlatOptimizer(b.parameters(), torch.optim.Adam, lr=1e-2, foreach=True)
    g = torch.Generator().manual_seed(2)
    steps = [_grads(list(a.parameters()), g) for _ in range(12)]

    def run(net, opt, grads):
        for gs in grads:
            for p, gg in zip(net.parameters(), gs, strict=True):
                p.grad = gg.clone()
            opt.step()

    run(a, plain, steps[:6])
    run(b, flat, steps[:6])
    # a plain checkpoint into a fresh flat optimiser (and model), and a flat one into plain
    c.load_state_dict(a.state_dict())
    flat_c = FlatOptimizer(c.parameters(), torch.optim.Adam, lr=1e-2, foreach=True)
    flat_c.load_state_dict(copy.deepcopy(plain.state_dict()))
    plain.load_state_dict(copy.deepcopy(flat.state_dict()))
    run(a, plain, steps[6:])
    run(b, flat, steps[6:])
    run(c, flat_c, steps[6:])
    for x, y, z in zip(
        _bits(a.parameters()), _bits(b.parameters()), _bits(c.parameters()), strict=True
    ):
        assert torch.equal(x, y) and torch.equal(x, z)


def test_missing_gradient_and_outside_edits_keep_the_plain_numbers():
    a, b = _net(), _net()
    plain = torch.optim.Adam(a.parameters(), lr=1e-2, foreach=True)
    flat = FlatOptimizer(b.parameters(), torch.optim.Adam, lr=1e-2, foreach=True)
    g = torch.Generator().manual_seed(3)
    for step in range(8):
        gs = _grads(list(a.parameters()), g)
        for net in (a, b):
            for i, (p, gg) in enumerate(zip(net.parameters(), gs, strict=True)):
                p.grad = None if (step >= 5 and i == 0) else gg.clone()
        if step == 3:  # the model edited between steps (a resume loads weights like this)
            for net in (a, b):
                with torch.no_grad():
                    net[0].weight.mul_(0.5)
        plain.step()
        flat.step()
    assert not flat.flat  # torch skips a parameter without a gradient: plain from then on
    assert flat.param_groups is flat._plain.param_groups
    for x, y in zip(_bits(a.parameters()), _bits(b.parameters()), strict=True):
        assert torch.equal(x, y)


def test_make_optimizer_flat_by_default_with_clear_options():
    params = list(nn.Linear(2, 2).parameters())
    opt = make_optimizer({"name": "adam", "lr": 1e-3}, params)
    assert isinstance(opt, FlatOptimizer) and opt.defaults["foreach"] is True
    assert optimizer_name(opt) == "Adam"
    assert type(make_optimizer({"name": "adam", "flat": False}, params)) is torch.optim.Adam
    fused = make_optimizer({"name": "adam", "fused": True}, params)  # not with foreach
    assert type(fused) is torch.optim.Adam and fused.defaults["fused"] is True
    assert type(make_optimizer({"name": "sgd", "lr": 0.1}, params)) is torch.optim.SGD
    # by size: a large model keeps torch's own optimiser (flat temporaries cost more there)
    big = [nn.Parameter(torch.zeros(FLAT_MAX_NUMEL + 1))]
    assert type(make_optimizer({"name": "adam"}, big)) is torch.optim.Adam
    assert isinstance(make_optimizer({"name": "adam", "flat": True}, big), FlatOptimizer)
    with pytest.raises(ValueError, match="optimizer flat must be true, false or null"):
        make_optimizer({"name": "adam", "flat": "yes"}, params)
    with pytest.raises(ValueError, match="Adam or torch.optim.AdamW"):
        FlatOptimizer(params, torch.optim.SGD, lr=0.1)
