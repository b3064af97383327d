"""VAELoss's lean forward (issue 16): the same values and gradients, bit for bit, as the
textbook computation, and the same clear errors on bad input."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives import VAELoss
from trl_staterep.objectives.common import _TARGET_NET_PREHOOK


def _reference(enc, dec, x, beta, likelihood, variance=0.05):
    """What VAELoss computed before the lean path: every reshape, the weight product, the
    mse with its graph."""
    batch = x.shape[: x.ndim - len(enc.input_spec["shape"])]
    flat = x.reshape(-1, *x.shape[len(batch) :])
    loc, scale = enc.head(enc.trunk(flat))
    loc, scale = loc.reshape(*batch, -1), scale.reshape(*batch, -1)
    z = loc + scale * torch.randn_like(loc)
    out = dec(z.reshape(-1, z.shape[-1]))
    out = out.reshape(*batch, *out.shape[1:])
    dims = tuple(range(len(batch), x.ndim))
    if likelihood == "bernoulli":
        nll = F.binary_cross_entropy_with_logits(out, x, reduction="none").sum(dims)
        mean = torch.sigmoid(out)
    else:
        nll = 0.5 * (((x - out) ** 2) / variance + math.log(2 * math.pi * variance)).sum(dims)
        mean = out
    var = scale**2
    kl = 0.5 * (loc**2 + var - 1.0 - torch.log(var)).sum(-1)
    return {
        "loss_reconstruction": nll.mean(),
        "loss_kl": beta * kl.mean(),
        "kl": kl.detach().mean(),
        "mse": ((mean - x) ** 2).detach().mean(dims).mean(),
        "latent_scale": scale.detach().mean(),
    }


@pytest.mark.parametrize("beta", [1.0, 0.5, 0.0])
@pytest.mark.parametrize(
    "family,batch",
    [("mlp", (6,)), ("mlp", (2, 3)), ("conv", (4,)), ("conv", (2, 2))],
)
def test_vae_loss_equals_the_reference_bit_for_bit(family, batch, beta):
    torch.manual_seed(0)
    if family == "mlp":
        cfg = {"family": "mlp", "latent_dim": 4, "input_dim": 5}
        x = torch.randn(*batch, 5)
    else:
        cfg = {"family": "conv", "latent_dim": 4, "image_size": 32}
        x = torch.rand(*batch, 3, 32, 32)
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    loss = VAELoss(enc, dec, beta=beta)
    if family == "mlp":
        loss.set_keys(pixels="obs")
    params = [*enc.parameters(), *dec.parameters()]
    torch.manual_seed(1)
    out = loss(TensorDict({"obs" if family == "mlp" else "pixels": x}, list(batch)))
    got = torch.autograd.grad(out["loss_reconstruction"] + out["loss_kl"], params)
    torch.manual_seed(1)
    ref = _reference(enc, dec, x, beta, loss.likelihood)
    want = torch.autograd.grad(ref["loss_reconstruction"] + ref["loss_kl"], params)
    for key, value in ref.items():
        assert torch.equal(out[key], value), key
    assert all(torch.equal(g, w) for g, w in zip(got, want, strict=True))


def _mlp_loss(**kwargs):
    cfg = {"family": "mlp", "latent_dim": 2, "input_dim": 3}
    return VAELoss(build_encoder(cfg), build_decoder(cfg), **kwargs)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("where", [0, 5, -1])
def test_non_finite_inputs_are_named_wherever_they_sit(bad, where):
    x = torch.randn(4, 3)
    x.view(-1)[where] = bad
    with pytest.raises(ValueError, match=r"VAELoss: 'pixels' contains NaN or inf values"):
        _mlp_loss()(TensorDict({"pixels": x}, [4]))


def test_images_out_of_range_keep_their_message_and_hint():
    cfg = {"family": "conv", "latent_dim": 2, "image_size": 32}
    loss = VAELoss(build_encoder(cfg), build_decoder(cfg))
    x = torch.rand(2, 3, 32, 32)
    x[1, 0, 0, 0] = 2.0
    with pytest.raises(ValueError, match=r"must lie in \[0.0, 1.0\].*divide by 255"):
        loss(TensorDict({"pixels": x}, [2]))
    x[1, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="contains NaN or inf"):
        loss(TensorDict({"pixels": x}, [2]))


def test_validate_inputs_false_skips_the_check_and_an_empty_batch_is_its_own_error():
    x = torch.randn(4, 3)
    x[0, 0] = float("nan")
    out = _mlp_loss(validate_inputs=False)(TensorDict({"pixels": x}, [4]))
    assert torch.isnan(out["loss_reconstruction"])
    # an empty batch is not a NaN error (aminmax never sees it), but it has no loss either:
    # its terms were NaN means, so it is refused by name (probe14)
    for validate in (True, False):
        with pytest.raises(ValueError, match="'pixels' holds an empty batch"):
            _mlp_loss(validate_inputs=validate)(TensorDict({"pixels": torch.randn(0, 3)}, [0]))


def test_torchrl_target_network_hook_is_dropped_and_nothing_warns():
    assert _TARGET_NET_PREHOOK is not None  # the hook this package removes still exists
    loss = _mlp_loss()
    assert not any(h is _TARGET_NET_PREHOOK for h in loss._forward_pre_hooks.values())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loss(TensorDict({"pixels": torch.randn(4, 3)}, [4]))
    # a user's own hook still runs
    seen = []
    loss.register_forward_pre_hook(lambda mod, args: seen.append(1))
    loss(TensorDict({"pixels": torch.randn(4, 3)}, [4]))
    assert seen == [1]


# ---------------------------------------------------------------- EncoderTransform's frozen encode
@pytest.mark.parametrize("batch", [(1,), (4,), (2, 3)])
def test_mean_only_posterior_equals_the_full_one(batch):
    from trl_staterep.modules.encoder import EncoderModule

    torch.manual_seed(0)
    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 16})
    view = EncoderModule(enc)
    frames = torch.randint(0, 256, (*batch, 16, 16, 3), dtype=torch.uint8)
    with torch.no_grad():
        loc, scale = view.posterior(frames)
        mean, none = view.posterior(frames, with_scale=False)
    assert scale is not None and none is None
    assert torch.equal(loc, mean)
    # the shape check is cached per input form, and a new form is checked again
    with pytest.raises(ValueError, match=r"expects image input .* \(3, 16, 16\)"):
        view.posterior(torch.zeros(2, 8, 8, 3, dtype=torch.uint8), with_scale=False)


def test_encoder_transform_latent_unchanged_by_the_mean_only_path():
    from trl_staterep.transforms.encoder import EncoderTransform

    torch.manual_seed(0)
    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 16}).eval()
    t = EncoderTransform(enc)
    frames = torch.randint(0, 256, (3, 16, 16, 3), dtype=torch.uint8)
    with torch.no_grad():
        want = enc.encode(frames)[0]
    assert torch.equal(t.encode(frames), want)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (the one-sync path)")
def test_the_device_path_of_the_fused_check_keeps_its_errors():
    cfg = {"family": "conv", "latent_dim": 2, "image_size": 32}
    loss = VAELoss(build_encoder(cfg), build_decoder(cfg)).cuda()
    x = torch.rand(2, 3, 32, 32, device="cuda")
    assert "loss_kl" in loss(TensorDict({"pixels": x}, [2], device="cuda")).keys()
    x[0, 0, 0, 0] = 2.0
    with pytest.raises(ValueError, match="divide by 255"):
        loss(TensorDict({"pixels": x}, [2], device="cuda"))
    x[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="contains NaN or inf"):
        loss(TensorDict({"pixels": x}, [2], device="cuda"))
