"""LinearisedVAELoss(recon_weighting=...): VAELoss's extra term on the moving pixels."""

import pytest
import torch
from tensordict import TensorDict

from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives import LinearisedVAELoss
from trl_staterep.training import make_loss

CFG = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}


def _nets():
    torch.manual_seed(0)
    return build_encoder(CFG), build_decoder(CFG)


def _windows(b=3, n=4, size=16, *, background=0.3, colour=(0.9, 0.9, 0.9), side=3):
    """Windows of frames with one small square (``colour``, ``side`` px) moving at random."""
    g = torch.Generator().manual_seed(1)
    frames = torch.full((b, n + 2, 3, size, size), background)
    square = torch.tensor(colour, dtype=torch.float32).view(3, 1, 1)
    for i in range(b):
        for j in range(n + 2):
            r, c = torch.randint(0, size - 3, (2,), generator=g).tolist()
            frames[i, j, :, r : r + side, c : c + side] = square
    return TensorDict(
        {
            "start": frames[:, 0],
            "goal": frames[:, -1],
            "intermediate": frames[:, 1:-1],
            "progress": torch.linspace(0.2, 0.8, n).expand(b, n),
        },
        [b],
    )


def test_none_adds_no_term_and_keeps_the_loss():
    td = _windows()
    base = LinearisedVAELoss(*_nets(), deterministic=True)(td)
    off = LinearisedVAELoss(*_nets(), deterministic=True, recon_weighting="none", recon_weight=5.0)
    out = off(td)
    assert "loss_weighted_reconstruction" not in out.keys()
    assert off.recon_weight == 0.0
    assert torch.equal(out["loss_reconstruction"], base["loss_reconstruction"])


@pytest.mark.parametrize("include_endpoints", [False, True])
def test_foreground_term_is_positive_and_trains_the_decoder(include_endpoints):
    enc, dec = _nets()
    loss = LinearisedVAELoss(
        enc,
        dec,
        deterministic=True,
        include_endpoints=include_endpoints,
        recon_weighting="foreground",
        recon_weight=2.0,
    )
    out = loss(_windows())
    term = out["loss_weighted_reconstruction"]
    assert term.ndim == 0 and float(term.detach()) > 0
    term.backward()
    grads = [p.grad for p in dec.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)
    # The main term is the same as without the option.
    plain = LinearisedVAELoss(*_nets(), deterministic=True, include_endpoints=include_endpoints)
    assert torch.allclose(out["loss_reconstruction"], plain(_windows())["loss_reconstruction"])


def test_masked_windows_give_a_finite_term():
    td = _windows()
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[:, -1] = False
    td["mask"] = mask
    loss = LinearisedVAELoss(
        *_nets(), deterministic=True, recon_weighting="foreground", recon_weight=1.0
    )
    masked = loss(td)["loss_weighted_reconstruction"].detach()
    assert torch.isfinite(masked) and float(masked) > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"recon_weighting": "mass"}, "recon_weighting must be one of"),
        ({"recon_weighting": "foreground", "recon_weight": -1.0}, "recon_weight must be"),
        ({"recon_weighting": "foreground", "recon_weight": float("nan")}, "recon_weight must be"),
        ({"recon_weighting": "foreground", "recon_weight": True}, "recon_weight must be"),
        ({"recon_weighting": "foreground", "recon_weight": "1"}, "recon_weight must be"),
    ],
)
def test_bad_values_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LinearisedVAELoss(*_nets(), **kwargs)


def test_state_vectors_are_refused_at_forward():
    cfg = {"family": "mlp", "latent_dim": 3, "input_dim": 5}
    loss = LinearisedVAELoss(
        build_encoder(cfg), build_decoder(cfg), recon_weighting="foreground", recon_weight=1.0
    )
    td = TensorDict(
        {
            "start": torch.randn(2, 5),
            "goal": torch.randn(2, 5),
            "intermediate": torch.randn(2, 3, 5),
            "progress": torch.full((2, 3), 0.5),
        },
        [2],
    )
    with pytest.raises(ValueError, match="needs images"):
        loss(td)


def test_make_loss_passes_the_options():
    loss = make_loss(
        {"loss": "linearised", "recon_weighting": "foreground", "recon_weight": 3.0}, *_nets()
    )
    assert loss.recon_weighting == "foreground" and loss.recon_weight == 3.0


@pytest.mark.parametrize("include_endpoints", [False, True])
def test_padding_frames_do_not_move_the_foreground_of_the_real_ones(include_endpoints):
    """An audit: the foreground's per-pixel median was taken over every frame, padding
    (mask False, "ignored") included, so the padding's content changed the loss."""
    torch.manual_seed(0)
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16}
    enc, dec = build_encoder({**cfg, "stochastic": False}).eval(), build_decoder(cfg).eval()
    loss = LinearisedVAELoss(
        enc,
        dec,
        recon_weighting="foreground",
        recon_weight=1.0,
        include_endpoints=include_endpoints,
    )
    inter = torch.full((1, 4, 3, 16, 16), 0.5)
    inter[0, 0, :, 2:6, 2:6] = 1.0
    base = {
        "start": torch.full((1, 3, 16, 16), 0.5),
        "goal": torch.full((1, 3, 16, 16), 0.5),
        "progress": torch.tensor([[0.2, 0.4, 0.6, 0.8]]),
        "mask": torch.tensor([[True, True, False, False]]),
    }
    values = []
    for pad in (0.5, 1.0):
        x = inter.clone()
        x[0, 2:, :, 2:6, 2:6] = pad
        with torch.no_grad():
            values.append(
                loss(TensorDict({**base, "intermediate": x}, [1]))["loss_weighted_reconstruction"]
            )
    assert torch.equal(values[0], values[1])
