"""Representation losses (trl_staterep.objectives): known answers, sampling, keys, bad input."""

from __future__ import annotations

import math
import re

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule

from trl_staterep.modules.builder import build_decoder, build_encoder
from trl_staterep.objectives.action import ActionContrastiveLoss, estimate_margin, latent_distance
from trl_staterep.objectives.common import ReconstructionTerm, check_finite, gaussian_kl
from trl_staterep.objectives.contrastive import ContrastiveLoss
from trl_staterep.objectives.linearised import LinearisedVAELoss
from trl_staterep.objectives.schedules import (
    ConstantSchedule,
    CyclicSchedule,
    LinearSchedule,
    make_schedule,
)
from trl_staterep.objectives.ssim import ssim
from trl_staterep.objectives.vae import VAELoss

IMG = {"family": "conv", "latent_dim": 4, "image_size": 32, "width": 4}
VEC = {"family": "mlp", "latent_dim": 3, "input_dim": 5, "width": 16}


def _losses(out: TensorDict) -> torch.Tensor:
    return sum(v for k, v in out.items() if k.startswith("loss_"))


class Recording(nn.Module):
    """Wraps a decoder and keeps the codes it was given."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner
        self.output_type = getattr(inner, "output_type", None)
        self.seen: list[torch.Tensor] = []

    def forward(self, z):
        self.seen.append(z.detach().clone())
        return self.inner(z)


def _assert_every_parameter_learns(module: nn.Module, name: str = "") -> None:
    """Each parameter got a gradient that is not all zeros (``is not None`` is not enough)."""
    for pname, p in module.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"{name}.{pname}"


class FixedPosterior(nn.Module):
    """A Gaussian encoder with a known posterior: ``loc = x[..., :d] * w``, ``scale`` fixed.

    ``w`` is a parameter so gradients can be checked; the scale does not depend on the input,
    so any scale (e.g. 2, where the variance and the standard deviation differ) can be set.
    """

    def __init__(self, scale: torch.Tensor) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.ones(()))
        self.fixed_scale = scale
        self.output_type = None

    def encode(self, x):
        loc = x[..., : len(self.fixed_scale)] * self.w
        return loc, self.fixed_scale.expand_as(loc)

    def forward(self, x):
        return self.encode(x)[0]


def _pairs(x1, x2, a):
    return TensorDict({"image1": x1, "image2": x2, "action": torch.as_tensor(a)}, [len(x1)])


# ----------------------------------------------------------------------------- KL
def test_kl_of_standard_normal_is_zero():
    assert torch.equal(gaussian_kl(torch.zeros(3, 7), torch.ones(3, 7)), torch.zeros(3))


def test_kl_matches_torch_distributions():
    loc, scale = torch.randn(6, 4), torch.rand(6, 4) + 0.1
    q = torch.distributions.Normal(loc, scale)
    p = torch.distributions.Normal(torch.zeros(4), torch.ones(4))
    expected = torch.distributions.kl_divergence(q, p).sum(-1)
    assert torch.allclose(gaussian_kl(loc, scale), expected, atol=1e-5)


# ----------------------------------------------------------------------------- likelihoods, SSIM
def test_gaussian_nll_matches_log_prob_and_bernoulli_matches_bce():
    mu, x = torch.randn(3, 5), torch.randn(3, 5)
    term = ReconstructionTerm("gaussian", variance=0.05)
    expected = -torch.distributions.Normal(mu, math.sqrt(0.05)).log_prob(x).sum(-1)
    assert torch.allclose(term(mu, x)["nll"], expected, atol=1e-4)
    logits, target = torch.zeros(2, 3, 4, 4), torch.rand(2, 3, 4, 4)
    nll = ReconstructionTerm("bernoulli")(logits, target, event_ndim=3)["nll"]
    assert torch.allclose(nll, torch.full((2,), 48 * math.log(2.0)), atol=1e-4)


def test_ssim_known_answers():
    x = torch.rand(2, 3, 32, 32)
    assert torch.allclose(ssim(x, x), torch.ones(2), atol=1e-5)
    # Constant images: SSIM reduces to the luminance term (2ab + C1) / (a^2 + b^2 + C1).
    a, b, c1 = 0.2, 0.6, 0.01**2
    got = ssim(torch.full((1, 1, 16, 16), a), torch.full((1, 1, 16, 16), b))
    # (float32 round-off in E[x^2] - mu^2 perturbs the contrast term by ~1e-4)
    assert torch.allclose(got, torch.tensor([(2 * a * b + c1) / (a * a + b * b + c1)]), atol=5e-4)
    noisy = (x + 0.2 * torch.randn_like(x)).clamp(0, 1)
    very_noisy = (x + 0.5 * torch.randn_like(x)).clamp(0, 1)
    assert (ssim(x, very_noisy) < ssim(x, noisy)).all() and (ssim(x, noisy) < 1).all()


@pytest.mark.parametrize("content", ["ssim", "features"])
def test_content_term_is_zero_for_a_perfect_reconstruction(content):
    target = torch.rand(2, 3, 32, 32).clamp(0.01, 0.99)
    term = ReconstructionTerm("bernoulli", content_weight=1.0, content=content)
    perfect = term(torch.logit(target), target, event_ndim=3)["content"]
    assert torch.allclose(perfect, torch.zeros(2), atol=1e-2 * 3 * 32 * 32 * 1e-3)
    worse = term(torch.zeros_like(target), target, event_ndim=3)["content"]
    assert (worse > perfect + 1).all()


# ----------------------------------------------------------------------------- VAELoss
def test_vae_loss_decodes_a_sample_not_the_mean_even_under_deterministic_mode():
    enc = build_encoder(IMG)
    dec = Recording(build_decoder(IMG))
    loss = VAELoss(enc, dec, beta=1.0)
    assert isinstance(loss, LossModule)
    x = torch.rand(8, 3, 32, 32)
    td = TensorDict({"pixels": x}, [8])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        loss(td)
    loss(td)
    mean = enc(x).detach()
    assert not torch.allclose(dec.seen[0], mean, atol=1e-3)
    assert not torch.allclose(dec.seen[0], dec.seen[1])
    # The sample's spread matches the encoder's scale.
    _, scale = enc.encode(x)
    z_std = ((dec.seen[0] - mean) / scale.detach()).std()
    assert 0.6 < z_std < 1.4


def test_vae_sample_is_loc_plus_scale_times_noise_for_scale_two():
    # Kills "variance where the standard deviation belongs": with scale 2, loc + 4 eps != loc + 2 eps.
    scale = torch.full((3,), 2.0)
    enc, dec = FixedPosterior(scale), Recording(nn.Identity())
    loss = VAELoss(enc, dec, beta=1.0, likelihood="gaussian")
    x = torch.randn(4, 5)
    torch.manual_seed(7)
    loss(TensorDict({"pixels": x[:, :3]}, [4]))
    torch.manual_seed(7)
    eps = torch.randn(4, 3)
    assert torch.allclose(dec.seen[0], x[:, :3] + 2.0 * eps, atol=1e-6)
    # The same through the sample statistics: 4000 draws of a zero-mean, scale-2 posterior.
    loss(TensorDict({"pixels": torch.zeros(4000, 3)}, [4000]))
    std = dec.seen[1].std(0)
    assert torch.allclose(std, torch.full((3,), 2.0), rtol=0.06), std


def test_vae_loss_known_answer_against_torch_distributions():
    # Gaussian likelihood with an identity decoder and a fixed posterior: both terms in closed form.
    scale = torch.tensor([0.5, 2.0, 3.0])
    enc, dec = FixedPosterior(scale), Recording(nn.Identity())
    loss = VAELoss(enc, dec, beta=0.3, likelihood="gaussian", variance=0.05)
    x = torch.randn(6, 3)
    out = loss(TensorDict({"pixels": x}, [6]))
    q = torch.distributions.Normal(x, scale)
    kl = torch.distributions.kl_divergence(q, torch.distributions.Normal(0.0, 1.0)).sum(-1)
    assert torch.allclose(out["loss_kl"], 0.3 * kl.mean(), atol=1e-5)
    assert torch.allclose(out["kl"], kl.mean(), atol=1e-5)
    nll = -torch.distributions.Normal(dec.seen[0], math.sqrt(0.05)).log_prob(x).sum(-1)
    assert torch.allclose(out["loss_reconstruction"], nll.mean(), rtol=1e-5)
    assert torch.allclose(out["latent_scale"], scale.mean())
    assert torch.allclose(out["mse"], (dec.seen[0] - x).pow(2).mean(-1).mean(), rtol=1e-5)
    assert out["beta"] == pytest.approx(0.3)
    summed = VAELoss(
        enc, Recording(nn.Identity()), beta=0.3, likelihood="gaussian", reduction="sum"
    )
    assert torch.allclose(
        summed(TensorDict({"pixels": x}, [6]))["loss_kl"], 0.3 * kl.sum(), atol=1e-4
    )


def test_autoencoder_mode_is_deterministic():
    enc, dec = build_encoder(IMG), Recording(build_decoder(IMG))
    loss = VAELoss(enc, dec, beta=0.0, deterministic=True)
    td = TensorDict({"pixels": torch.rand(4, 3, 32, 32)}, [4])
    a, b = loss(td), loss(td)
    assert torch.equal(a["loss_reconstruction"], b["loss_reconstruction"])
    assert torch.equal(dec.seen[0], enc(td["pixels"]).detach())
    assert a["loss_kl"] == 0
    # A deterministic encoder is an autoencoder too, and refuses a KL term.
    det = build_encoder({**IMG, "stochastic": False})
    assert VAELoss(det, build_decoder(IMG), beta=0.0)(td)["loss_kl"] == 0
    with pytest.raises(ValueError, match="stochastic encoder"):
        VAELoss(det, build_decoder(IMG), beta=1.0)(td)


def test_vae_gradients_reach_encoder_and_decoder():
    enc, dec = build_encoder(IMG), build_decoder(IMG)
    loss = VAELoss(enc, dec, beta=0.5, content_weight=0.1)
    out = loss(TensorDict({"pixels": torch.rand(4, 3, 32, 32)}, [4]))
    assert {"loss_reconstruction", "loss_kl", "loss_content", "kl", "beta", "mse", "ssim"} <= set(
        out.keys()
    )
    _losses(out).backward()
    _assert_every_parameter_learns(enc, "encoder")
    _assert_every_parameter_learns(dec, "decoder")
    assert {n for n, _ in loss.named_parameters()} >= {
        f"encoder.{n}" for n, _ in enc.named_parameters()
    }


def test_vae_beta_schedule_and_global_step():
    enc, dec = build_encoder(VEC), build_decoder(VEC)
    loss = VAELoss(enc, dec, beta=LinearSchedule(0.0, 1.0, steps=10))
    loss.set_keys(pixels="observation")
    td = TensorDict({"observation": torch.randn(16, 5)}, [16])
    assert loss(td)["loss_kl"] == 0 and loss(td)["beta"] == 0
    loss.step(5)
    out = loss(td)
    assert out["beta"] == 0.5
    assert torch.allclose(out["loss_kl"], 0.5 * out["kl"])
    state = loss.state_dict()
    fresh = VAELoss(build_encoder(VEC), build_decoder(VEC), beta=LinearSchedule(0.0, 1.0, steps=10))
    fresh.load_state_dict(state)
    assert fresh.global_step == 5 and fresh.beta == 0.5


def test_vae_state_vector_gaussian_likelihood():
    enc, dec = build_encoder(VEC), build_decoder(VEC)
    loss = VAELoss(enc, dec)
    assert loss.likelihood == "gaussian"  # from the decoder's output type
    loss.set_keys(pixels=("next", "observation"))
    td = TensorDict(
        {"next": {"observation": torch.randn(4, 5) * 3}}, [4]
    )  # no [0, 1] range for states
    assert torch.isfinite(loss(td)["loss_reconstruction"])
    with pytest.raises(ValueError, match="needs a decoder that outputs logits"):
        VAELoss(enc, dec, likelihood="bernoulli")


def test_vae_bad_input_errors_name_the_key():
    loss = VAELoss(build_encoder(IMG), build_decoder(IMG))
    with pytest.raises(ValueError, match="VAELoss: image 'pixels'.*uint8 images must be HWC"):
        loss(TensorDict({"pixels": torch.zeros(2, 3, 32, 32, dtype=torch.uint8)}, [2]))
    with pytest.raises(TypeError, match="'pixels' must be uint8 HWC .* or float CHW"):
        loss(TensorDict({"pixels": torch.zeros(2, 3, 32, 32, dtype=torch.int32)}, [2]))
    with pytest.raises(ValueError, match=r"'pixels' must lie in \[0.0, 1.0\].*divide by 255"):
        loss(TensorDict({"pixels": torch.rand(2, 3, 32, 32) * 255}, [2]))
    with pytest.raises(ValueError, match="'pixels' must have shape"):
        loss(TensorDict({"pixels": torch.rand(2, 32, 32, 3)}, [2]))
    bad = torch.rand(2, 3, 32, 32)
    bad[0, 0, 0, 0] = math.nan
    with pytest.raises(ValueError, match="'pixels' contains NaN"):
        loss(TensorDict({"pixels": bad}, [2]))
    with pytest.raises(KeyError, match="'pixels' not found"):
        loss(TensorDict({"image": torch.rand(2, 3, 32, 32)}, [2]))
    with pytest.raises(ValueError, match="likelihood"):
        VAELoss(build_encoder(IMG), build_decoder(IMG), likelihood="poisson")
    with pytest.raises(ValueError, match="beta"):
        VAELoss(build_encoder(IMG), build_decoder(IMG), beta="high")


def test_set_keys_validation():
    loss = VAELoss(build_encoder(IMG), build_decoder(IMG))
    loss.set_keys(pixels="frames")
    assert loss.tensor_keys.pixels == "frames" and loss.in_keys == ["frames"]
    assert loss(TensorDict({"frames": torch.rand(2, 3, 32, 32)}, [2]))["loss_reconstruction"] > 0
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(image1="x")
    # probe14: the names alone, not the reprs of the dataclass' Field objects
    with pytest.raises(
        ValueError,
        match=r"VAELoss.set_keys: pixel is not .*Accepted keys are: pixels, loc, scale\.$",
    ):
        loss.set_keys(pixel="x")
    with pytest.raises(ValueError, match="NestedKey"):
        loss.set_keys(pixels=3)
    loss.set_keys(pixels=None)  # back to the default
    assert loss.tensor_keys.pixels == "pixels"
    assert VAELoss.default_keys().pixels == "pixels"


# ----------------------------------------------------------------------------- LinearisedVAELoss
def _window(start, goal, progress):
    c = progress.reshape(*progress.shape, *([1] * (start.ndim - 1)))
    inter = start[:, None] + c * (goal - start)[:, None]
    return TensorDict(
        {"start": start, "goal": goal, "intermediate": inter, "progress": progress}, [len(start)]
    )


def test_linearised_known_answer_with_identity_networks():
    # Identity encoder/decoder on frames that lie exactly on the line: zero error, so the
    # Gaussian NLL is its constant 0.5 * D * log(2 pi var).
    ident = nn.Identity()
    loss = LinearisedVAELoss(
        ident, nn.Identity(), likelihood="gaussian", variance=0.05, include_endpoints=True
    )
    start, goal = torch.randn(3, 5), torch.randn(3, 5)
    td = _window(start, goal, torch.tensor([[0.2, 0.5, 0.9]]).expand(3, 3))
    out = loss(td)
    assert torch.allclose(
        out["loss_reconstruction"], torch.tensor(0.5 * 5 * math.log(2 * math.pi * 0.05)), atol=1e-5
    )
    assert out["mse_intermediate"] < 1e-10 and out["mse_endpoints"] < 1e-10
    td["intermediate"] = td["intermediate"] + 0.1
    assert loss(td)["mse_intermediate"] > 1e-3


def test_linearised_interpolates_codes_at_the_progress_coefficients():
    enc = build_encoder({**VEC, "stochastic": False})
    dec = Recording(build_decoder(VEC))
    loss = LinearisedVAELoss(enc, dec)
    start, goal = torch.randn(2, 5), torch.randn(2, 5)
    progress = torch.tensor([[0.0, 0.25, 1.0]]).expand(2, 3)
    loss(_window(start, goal, progress))
    codes = dec.seen[0].reshape(2, 3, 3)
    z_i, z_g = enc(start).detach(), enc(goal).detach()
    assert torch.allclose(codes[:, 0], z_i, atol=1e-6) and torch.allclose(
        codes[:, 2], z_g, atol=1e-6
    )
    assert torch.allclose(codes[:, 1], z_i + 0.25 * (z_g - z_i), atol=1e-6)


def test_linearised_samples_endpoints_and_trains_both_networks_on_images():
    enc, dec = build_encoder(IMG), build_decoder(IMG)
    rec = Recording(dec)
    loss = LinearisedVAELoss(enc, rec, method="slerp", beta=0.1, content_weight=0.5)
    s, g = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    td = _window(s, g, torch.tensor([[0.0, 0.5]]).expand(2, 2))
    out = loss(td)
    assert {"loss_reconstruction", "loss_kl", "loss_content", "kl", "latent_scale"} <= set(
        out.keys()
    )
    assert not torch.allclose(
        rec.seen[0].reshape(2, 2, 4)[:, 0], enc(s).detach(), atol=1e-3
    )  # a sample
    _losses(out).backward()
    _assert_every_parameter_learns(enc, "encoder")
    _assert_every_parameter_learns(dec, "decoder")


def test_linearised_kl_is_beta_times_the_endpoint_kl():
    # Kills a flipped (or missing) KL sign: loss_kl must equal +beta * mean KL of both ends.
    scale = torch.tensor([0.5, 2.0, 3.0])
    enc, dec = FixedPosterior(scale), Recording(nn.Identity())
    loss = LinearisedVAELoss(enc, dec, beta=0.25, likelihood="gaussian")
    start, goal = torch.randn(4, 3), torch.randn(4, 3)
    torch.manual_seed(3)
    out = loss(_window(start, goal, torch.tensor([[0.25, 0.5]]).expand(4, 2)))
    p = torch.distributions.Normal(0.0, 1.0)
    kl = torch.stack(
        [
            torch.distributions.kl_divergence(torch.distributions.Normal(end, scale), p).sum(-1)
            for end in (start, goal)
        ]
    )
    assert out["loss_kl"] > 0
    assert torch.allclose(out["loss_kl"], 0.25 * kl.mean(), atol=1e-5)
    assert torch.allclose(out["kl"], kl.mean(), atol=1e-5)
    assert torch.allclose(out["latent_scale"], scale.mean())
    # The endpoint codes are samples loc + scale * eps (one draw for start and goal together).
    torch.manual_seed(3)
    eps = torch.randn(2, 4, 3)
    z_i, z_g = start + scale * eps[0], goal + scale * eps[1]
    expected = z_i[:, None] + torch.tensor([0.25, 0.5])[None, :, None] * (z_g - z_i)[:, None]
    assert torch.allclose(dec.seen[0].reshape(4, 2, 3), expected, atol=1e-5)


def test_linearised_mask_ignores_padding_frames():
    loss = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian")
    start, goal = torch.randn(2, 5), torch.randn(2, 5)
    td = _window(start, goal, torch.tensor([[0.3, 0.6]]).expand(2, 2))
    td["intermediate"][:, 1] += 1.0
    td["mask"] = torch.tensor([[True, False], [True, False]])
    masked = loss(td)
    reference = loss(_window(start, goal, torch.tensor([[0.3]]).expand(2, 1)))
    assert torch.allclose(
        masked["loss_reconstruction"], reference["loss_reconstruction"], atol=1e-5
    )
    assert masked["mse_intermediate"] < 1e-10


def test_linearised_bad_input():
    loss = LinearisedVAELoss(build_encoder(VEC), build_decoder(VEC))
    start, goal = torch.randn(2, 5), torch.randn(2, 5)
    td = _window(start, goal, torch.tensor([[0.3, 0.6]]).expand(2, 2))
    with pytest.raises(ValueError, match="'progress' must lie in"):
        loss(td.clone().set("progress", td["progress"] + 1))
    with pytest.raises(ValueError, match="'progress' must have shape"):
        loss(td.clone().set("progress", torch.rand(2, 3)))
    with pytest.raises(ValueError, match="'intermediate' must have shape"):
        loss(td.clone().set("intermediate", torch.randn(2, 2, 4)))
    with pytest.raises(ValueError, match="'mask' must be a bool"):
        loss(td.clone().set("mask", torch.ones(2, 2)))
    with pytest.raises(ValueError, match="method"):
        LinearisedVAELoss(build_encoder(VEC), build_decoder(VEC), method="cubic")
    loss.set_keys(start="s_i", goal="s_g")
    assert loss.in_keys[:2] == ["s_i", "s_g"]


# ----------------------------------------------------------------------------- VAE-A
def _identity_vae_a(**kw):
    return ActionContrastiveLoss(
        nn.Identity(), nn.Identity(), likelihood="gaussian", beta=0.0, **kw
    )


def test_action_loss_known_answers():
    loss = _identity_vae_a(margin=2.0, gamma=1.0)
    x = torch.zeros(4, 3)
    y = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.5, 0.5], [1.0, 0.0, 0.0], [0.5, 0.5, 0.0]])
    # pair 0: identical no-action -> 0; pair 1: action exactly at the margin (L1 = 2) -> 0;
    # pair 2: action at L1 = 1 -> 2 - 1 = 1; pair 3: no-action at L1 = 1 -> 1.
    out = loss(_pairs(x, y, [0, 1, 1, 0]))
    assert torch.allclose(out["loss_action"], torch.tensor((0 + 0 + 1 + 1) / 4))
    assert torch.allclose(out["distance_action"], torch.tensor(1.5))
    assert torch.allclose(out["distance_no_action"], torch.tensor(0.5))
    assert loss(_pairs(x[:1], x[:1], [0]))["loss_action"] == 0
    assert loss(_pairs(x[1:2], y[1:2], [1]))["loss_action"] == 0
    assert torch.isnan(loss(_pairs(x[1:2], y[1:2], [1]))["distance_no_action"])  # none in batch


def test_action_loss_distances_and_gamma_schedule():
    z1, z2 = torch.zeros(1, 2), torch.tensor([[3.0, 4.0]])
    assert latent_distance(z1, z2, "l1") == 7 and latent_distance(z1, z2, "l1_squared") == 49
    assert latent_distance(z1, z2, "l2") == 5 and latent_distance(z1, z2, "l2_squared") == 25
    gamma = LinearSchedule(40.0, 100.0, steps=10, delay=5, before=0.0)
    loss = _identity_vae_a(margin=1.0, gamma=gamma, distance="l2")
    td = _pairs(z1, z2, [0])
    assert loss(td)["loss_action"] == 0 and loss(td)["gamma"] == 0
    loss.step(5)
    assert torch.allclose(loss(td)["loss_action"], torch.tensor(40.0 * 5))
    loss.step(10)
    assert torch.allclose(loss(td)["loss_action"], torch.tensor(100.0 * 5))
    with pytest.raises(ValueError, match="distance"):
        _identity_vae_a(margin=1.0, distance="cosine")
    with pytest.raises(ValueError, match="margin"):
        _identity_vae_a(margin=-1.0)


def test_action_loss_on_means_by_default_and_on_samples_as_option():
    enc, dec = build_encoder(IMG), build_decoder(IMG)
    x = torch.rand(4, 3, 32, 32)
    td = _pairs(x, x.clone(), [0, 0, 0, 0])  # identical no-action pairs
    assert ActionContrastiveLoss(enc, dec, margin=1.0)(td)["loss_action"] == 0  # means coincide
    assert (
        ActionContrastiveLoss(enc, dec, margin=1.0, on="sample")(td)["loss_action"] > 0
    )  # samples differ


def test_vae_a_vae_part_averages_both_images_and_trains_everything():
    enc, dec = build_encoder(IMG), build_decoder(IMG)
    loss = ActionContrastiveLoss(enc, dec, margin=5.0, gamma=40.0, beta=1.0, deterministic=True)
    x1, x2 = torch.rand(3, 3, 32, 32), torch.rand(3, 3, 32, 32)
    out = loss(_pairs(x1, x2, [1, 0, 1]))
    with torch.no_grad():
        # Bernoulli NLL of each image given the decoded mean code, computed without VAELoss.
        r1, r2 = (
            torch.nn.functional.binary_cross_entropy_with_logits(
                dec(enc.encode(x)[0]), x, reduction="none"
            )
            .sum((1, 2, 3))
            .mean()
            for x in (x1, x2)
        )
    assert torch.allclose(out["loss_reconstruction"], 0.5 * (r1 + r2), rtol=1e-5)
    _losses(out).backward()
    _assert_every_parameter_learns(enc, "encoder")
    _assert_every_parameter_learns(dec, "decoder")
    with pytest.raises(ValueError, match="'action' must hold 0"):
        loss(_pairs(x1, x2, [2, 0, 1]))
    with pytest.raises(ValueError, match="'action' must have shape"):
        loss(TensorDict({"image1": x1, "image2": x2, "action": torch.tensor([1, 0])}, []))


def test_estimate_margin_is_the_mean_action_pair_distance():
    x = torch.zeros(4, 2)
    y = torch.tensor([[1.0, 1.0], [3.0, 0.0], [9.0, 9.0], [0.0, 0.0]])
    pairs = _pairs(x, y, [1, 1, 0, 0])
    assert estimate_margin(nn.Identity(), pairs, batch_size=3) == pytest.approx(2.5)
    assert estimate_margin(nn.Identity(), [pairs[:2], pairs[2:]], distance="l2") == pytest.approx(
        (math.sqrt(2) + 3) / 2
    )
    with pytest.raises(ValueError, match="no action pair"):
        estimate_margin(nn.Identity(), pairs[2:])


# ----------------------------------------------------------------------------- Siamese
def test_contrastive_writeup_form_known_answers():
    loss = ContrastiveLoss(nn.Identity())
    assert loss.margin == 0.5 and not loss.normalize
    x = torch.zeros(1, 2)
    at_margin = torch.tensor([[0.5, 0.5]])  # ||d||^2 = 0.5 = m
    assert loss(_pairs(x, at_margin, [1]))["loss_contrastive"] == 0
    assert loss(_pairs(x, x, [0]))["loss_contrastive"] == 0
    near = torch.tensor([[0.5, 0.0]])  # ||d||^2 = 0.25
    assert torch.allclose(
        loss(_pairs(x, near, [1]))["loss_contrastive"], torch.tensor(0.5 * (0.5 - 0.25))
    )
    assert torch.allclose(loss(_pairs(x, near, [0]))["loss_contrastive"], torch.tensor(0.5 * 0.25))


def test_contrastive_hadsell_form_normalises():
    loss = ContrastiveLoss(nn.Identity(), form="hadsell")
    assert loss.margin == 1.0 and loss.normalize
    e0 = torch.tensor([[2.0, 0.0]])
    e60 = (
        torch.tensor([[math.cos(math.pi / 3), math.sin(math.pi / 3)]]) * 5
    )  # unit distance after normalising
    assert loss(_pairs(e0, e60, [1]))["loss_contrastive"].abs() < 1e-6
    assert loss(_pairs(e0, e0 * 3, [0]))["loss_contrastive"].abs() < 1e-6
    e90 = torch.tensor([[0.0, 1.0]])  # distance sqrt(2) after normalising
    assert torch.allclose(
        loss(_pairs(e0, e90, [0]))["loss_contrastive"], torch.tensor(0.5 * 2.0), atol=1e-5
    )
    e30 = torch.tensor([[math.cos(math.pi / 6), math.sin(math.pi / 6)]])
    d = 2 * math.sin(math.pi / 12)
    assert torch.allclose(
        loss(_pairs(e0, e30, [1]))["loss_contrastive"], torch.tensor(0.5 * (1 - d) ** 2), atol=1e-5
    )


def test_contrastive_trains_siamese_encoder():
    enc = build_encoder(
        {
            "family": "siamese",
            "latent_dim": 12,
            "image_size": 32,
            "width": 4,
            "output_activation": "none",
        }
    )
    loss = ContrastiveLoss(enc)
    out = loss(_pairs(torch.rand(4, 3, 32, 32), torch.rand(4, 3, 32, 32), [1, 0, 1, 0]))
    out["loss_contrastive"].backward()
    # The loss sees only differences of codes, so the last layer's bias cancels exactly.
    bias = enc.head.fc.bias
    assert torch.equal(bias.grad, torch.zeros_like(bias))
    bias.grad = None
    for pname, p in enc.named_parameters():
        if pname != "head.fc.bias":
            assert p.grad is not None and p.grad.abs().sum() > 0, pname
    with pytest.raises(ValueError, match="form"):
        ContrastiveLoss(enc, form="triplet")


# ----------------------------------------------------------------------------- schedules
def test_schedules():
    assert ConstantSchedule(0.3)(10**6) == 0.3
    beta = LinearSchedule(0.0, 1.5, steps=500)
    assert (beta(0), beta(250), beta(500), beta(900)) == (0.0, 0.75, 1.5, 1.5)
    gamma = LinearSchedule(40.0, 100.0, steps=100, delay=50, before=0.0)
    assert (gamma(0), gamma(49), gamma(50), gamma(100), gamma(150), gamma(10**4)) == (
        0.0,
        0.0,
        40.0,
        70.0,
        100.0,
        100.0,
    )
    cyc = CyclicSchedule(0.0, 1.0, period=4, ratio=0.5, cycles=2)
    assert [cyc(i) for i in range(10)] == [0.0, 0.5, 1.0, 1.0, 0.0, 0.5, 1.0, 1.0, 1.0, 1.0]
    for s in (ConstantSchedule(2.0), beta, gamma, cyc):
        rebuilt = make_schedule(s.to_dict())
        assert [rebuilt(i) for i in range(0, 300, 7)] == [s(i) for i in range(0, 300, 7)]
    assert make_schedule(0.5)(3) == 0.5
    with pytest.raises(ValueError, match="kind"):
        make_schedule({"kind": "cosine"})
    with pytest.raises(ValueError, match="steps"):
        LinearSchedule(0.0, 1.0, steps=-1)
    with pytest.raises(ValueError, match="ratio"):
        CyclicSchedule(0.0, 1.0, period=4, ratio=0.0)


# ----------------------------------------------------------------------------- NaN handling
def test_check_finite_names_term_step_and_checkpoint():
    good = TensorDict(
        {"loss_kl": torch.tensor(1.0), "distance_action": torch.tensor(float("nan"))}, []
    )
    check_finite(good, step=3)  # diagnostics may be NaN
    bad = TensorDict(
        {"loss_kl": torch.tensor(1.0), "loss_reconstruction": torch.tensor(float("inf"))}, []
    )
    with pytest.raises(
        FloatingPointError, match=r"step 12: loss_reconstruction=inf.*ckpt/epoch_3\.pt"
    ):
        check_finite(bad, step=12, checkpoint="ckpt/epoch_3.pt")


def test_collector_frames_go_straight_into_the_losses():
    # Issue 12 item 14: uint8 HWC frames from a collector, no conversion by the caller.
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    from trl_staterep.envs import make_env

    env = make_env("PointMassPush", image_size=32)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=6, total_frames=6)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    frames = batch["pixels"]
    assert frames.dtype == torch.uint8 and frames.shape == (6, 32, 32, 3)
    floats = frames.permute(0, 3, 1, 2).float() / 255
    torch.manual_seed(0)
    enc, dec = build_encoder(IMG), build_decoder(IMG)
    loss = VAELoss(enc, dec, beta=0.5)
    torch.manual_seed(1)
    raw = loss(batch)
    torch.manual_seed(1)
    ref = loss(TensorDict({"pixels": floats}, [6]))
    for k in ("loss_reconstruction", "loss_kl"):
        assert torch.equal(raw[k], ref[k])
    (raw["loss_reconstruction"] + raw["loss_kl"]).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    pairs = TensorDict({"image1": frames[:3], "image2": frames[3:], "action": torch.ones(3)}, [3])
    siamese = build_encoder({**IMG, "family": "siamese"})
    assert torch.isfinite(ContrastiveLoss(siamese)(pairs)["loss_contrastive"])


def test_negative_loss_weights_are_refused():
    # Issue 12 item 10: vae.beta=-1 / model.beta=-1 used to train silently.
    from trl_staterep.objectives.schedules import LinearSchedule

    enc, dec = build_encoder(IMG), build_decoder(IMG)
    with pytest.raises(ValueError, match="VAELoss: beta must be a finite number >= 0.0, got -1"):
        VAELoss(enc, dec, beta=-1)
    with pytest.raises(ValueError, match="VAELoss: beta .*end=-0.5"):
        VAELoss(enc, dec, beta={"kind": "linear", "start": 0.0, "end": -0.5, "steps": 10})
    with pytest.raises(ValueError, match="LinearisedVAELoss: beta must be a finite number"):
        LinearisedVAELoss(enc, dec, beta=float("nan"))
    with pytest.raises(ValueError, match="ActionContrastiveLoss: gamma .*start=-40"):
        ActionContrastiveLoss(enc, dec, margin=1.0, gamma=LinearSchedule(-40.0, 100.0, steps=5))
    with pytest.raises(ValueError, match="margin"):
        ActionContrastiveLoss(enc, dec, margin=-1.0)
    with pytest.raises(ValueError, match="margin"):
        ContrastiveLoss(enc, margin=-0.5)
    loss = VAELoss(enc, dec, beta=lambda step: 1.0 - step)  # a callable: checked when used
    assert loss.beta == 1.0
    loss.step(2)
    with pytest.raises(ValueError, match="beta schedule gave -1.0 at step 2"):
        _ = loss.beta
    from trl_staterep.training.encoder import make_loss

    with pytest.raises(ValueError, match="beta must be a finite number >= 0.0, got -1"):
        make_loss({"loss": "vae", "beta": -1}, enc, dec)


def test_float64_and_float16_inputs_meet_the_encoder_in_its_dtype():
    # probe14: numpy's float64 images or states went into the float32 encoder as they were
    # and torch raised "Input type (double) and bias type (float) should be the same".
    torch.manual_seed(0)
    img, vec = torch.rand(3, 3, 32, 32), torch.randn(3, 5)
    cases = [
        (VAELoss(build_encoder(IMG), build_decoder(IMG), beta=0.5), "pixels", img),
        (VAELoss(build_encoder(VEC), build_decoder(VEC)), "pixels", vec),
        (ContrastiveLoss(build_encoder({**IMG, "family": "siamese"})), "image1", img),
        (ActionContrastiveLoss(build_encoder(IMG), build_decoder(IMG), margin=1.0), "image1", img),
    ]
    for loss, key, x in cases:
        td = TensorDict({key: x, "image2": img.flip(0), "action": torch.tensor([1, 0, 1])}, [3])
        torch.manual_seed(1)
        ref = loss(td.clone())
        for dtype in (torch.float64, torch.float16):
            other = td.clone()
            other[key] = x.to(dtype)
            torch.manual_seed(1)
            out = loss(other)
            name = next(k for k in ref.keys() if k.startswith("loss_"))
            assert out[name].dtype == torch.float32, (type(loss).__name__, dtype)
            # float64 -> float32 is exact for these values; float16 rounds them a little
            tol = {} if dtype == torch.float64 else {"rtol": 1e-2, "atol": 1e-2}
            torch.testing.assert_close(out[name], ref[name], **tol)
    enc = build_encoder(IMG)
    pairs = TensorDict({"image1": img, "image2": img.flip(0), "action": torch.ones(3)}, [3])
    ref = estimate_margin(enc, pairs)
    assert estimate_margin(enc, pairs.apply(lambda v: v.double())) == pytest.approx(ref)


def test_an_empty_batch_is_an_error_not_a_nan_loss():
    # probe14: a batch of 0 rows gave NaN loss terms without a word (the mean over nothing),
    # which backward() would spread into every weight.
    img = torch.rand(0, 3, 32, 32)
    pairs = TensorDict({"image1": img, "image2": img, "action": torch.zeros(0)}, [0])
    cases = [
        (VAELoss(build_encoder(IMG), build_decoder(IMG)), TensorDict({"pixels": img}, [0])),
        (
            VAELoss(build_encoder(VEC), build_decoder(VEC)),
            TensorDict({"pixels": img[:, 0, 0]}, [0]),
        ),
        (ContrastiveLoss(build_encoder({**IMG, "family": "siamese"})), pairs),
        (ActionContrastiveLoss(build_encoder(IMG), build_decoder(IMG), margin=1.0), pairs),
        (
            LinearisedVAELoss(build_encoder(IMG), build_decoder(IMG)),
            _window(img, img, torch.zeros(0, 2)),
        ),
    ]
    for loss, td in cases:
        with pytest.raises(ValueError, match=r"empty batch \(shape \[0,"):
            loss(td)
    # Session 17 audit: an empty inner axis (2 envs x 0 steps) too, not only the first.
    inner = TensorDict({"pixels": torch.zeros(2, 0, 32, 32, 3, dtype=torch.uint8)}, [2, 0])
    with pytest.raises(ValueError, match=r"'pixels' holds an empty batch \(shape \[2, 0,"):
        VAELoss(build_encoder(IMG), build_decoder(IMG))(inner)


def _out_keys_cases():
    img = torch.rand(4, 3, 32, 32)
    frames = TensorDict({"pixels": img}, [4])
    pairs = TensorDict(
        {"image1": img, "image2": img.flip(0), "action": torch.tensor([1, 0, 1, 0])}, [4]
    )
    window = _window(img[:2], img[2:], torch.tensor([[0.25, 0.75]]).expand(2, 2))
    vae, ae = build_encoder(IMG), build_encoder({**IMG, "stochastic": False})
    lin = {"include_endpoints": True, "interpolation_weight": 0.5}
    return [
        (VAELoss(vae, build_decoder(IMG)), frames),
        (VAELoss(ae, build_decoder(IMG), beta=0.0), frames),
        (
            VAELoss(nn.Linear(5, 5), nn.Identity(), likelihood="gaussian", beta=0.0),
            TensorDict({"pixels": torch.randn(4, 5)}, [4]),
        ),
        (
            VAELoss(FixedPosterior(torch.ones(2)), nn.Linear(2, 5), likelihood="gaussian"),
            TensorDict({"pixels": torch.randn(4, 5)}, [4]),
        ),
        (VAELoss(vae, build_decoder(IMG), content_weight=0.1), frames),
        (VAELoss(vae, build_decoder(IMG), content_weight=0.1, content="features"), frames),
        (VAELoss(vae, build_decoder(IMG), recon_weighting="edges", recon_weight=1.0), frames),
        (
            VAELoss(vae, build_decoder(IMG), recon_mask_key="ids", recon_mask_weight=1.0),
            frames.update({"ids": torch.ones(4, 32, 32, dtype=torch.uint8)}, inplace=False),
        ),
        (ActionContrastiveLoss(vae, build_decoder(IMG), margin=1.0), pairs),
        (ActionContrastiveLoss(vae, build_decoder(IMG), margin=1.0, content_weight=0.1), pairs),
        (ContrastiveLoss(build_encoder({**IMG, "family": "siamese"})), pairs),
        (ContrastiveLoss(build_encoder({**IMG, "family": "siamese"}), batch_negatives=1.0), pairs),
        (LinearisedVAELoss(vae, build_decoder(IMG)), window),
        (LinearisedVAELoss(ae, build_decoder(IMG), **lin, content_weight=0.1), window),
        (
            LinearisedVAELoss(
                vae,
                build_decoder(IMG),
                recon_weighting="edges",
                recon_weight=1.0,
                key_colours=[[255, 0, 0]],
                key_weight=1.0,
                self_reconstruction_weight=0.5,
                latent_interpolation_weight=0.5,
                **lin,
            ),
            window,
        ),
    ]


def test_out_keys_list_what_forward_writes_and_select_out_keys_works():
    # probe14: the losses had no out_keys (TorchRL's LossModule contract), so loss.out_keys
    # and loss.select_out_keys("loss_kl") raised AttributeError.
    for loss, td in _out_keys_cases():
        name = type(loss).__name__
        out = loss(td.clone())
        assert loss.out_keys == list(dict.fromkeys(loss.out_keys)), name  # no duplicates
        assert set(loss.out_keys) == set(out.keys()), (name, loss.out_keys, list(out.keys()))
        losses = [k for k in loss.out_keys if k.startswith("loss_")]
        assert loss.out_keys[: len(losses)] == losses, name  # the loss terms first
        loss.select_out_keys(losses[0])
        assert loss.out_keys == [losses[0]] and list(loss(td.clone()).keys()) == [losses[0]]
        loss.reset_out_keys()
        assert set(loss(td.clone()).keys()) == set(out.keys()) == set(loss.out_keys), name
    vae = VAELoss(build_encoder(IMG), build_decoder(IMG))
    with pytest.raises(NotImplementedError, match="VAELoss is a representation loss.*no value"):
        vae.make_value_estimator()  # TorchRL's default said "Unknown value type None"
    vae.set_keys(loc="latent")  # a posterior read from the batch without a scale
    assert "latent_scale" not in vae.out_keys
    with pytest.raises(ValueError, match="non existent key"):
        vae.select_out_keys("loss_action")


def test_action_contrastive_sum_is_the_number_of_pairs_times_the_mean_for_every_term():
    # Session 17 audit: with reduction="sum" the VAE terms were summed over both images of
    # each pair (2B), the action term over the B pairs, so gamma was halved in effect.
    torch.manual_seed(0)
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    td = TensorDict(
        image1=torch.rand(2, 3, 3, 16, 16),
        image2=torch.rand(2, 3, 3, 16, 16),
        action=torch.tensor([[1, 0, 1], [0, 0, 1]]),
        batch_size=[2, 3],
    )
    out = {
        red: ActionContrastiveLoss(
            enc, dec, margin=1.0, beta=0.5, reduction=red, deterministic=True
        )(td)
        for red in ("mean", "sum")
    }
    for key in ("loss_reconstruction", "loss_kl", "loss_action"):
        torch.testing.assert_close(out["sum"][key], 6 * out["mean"][key], msg=key)
    torch.testing.assert_close(out["sum"]["kl"], out["mean"]["kl"])


def test_a_posterior_read_from_the_batch_is_checked_like_the_pixels():
    # Session 17 audit: set_keys(loc=..., scale=...) entries skipped the input checks: a NaN
    # posterior gave NaN losses silently, a wrong size failed inside the decoder.
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}
    loss = VAELoss(build_encoder(cfg), build_decoder(cfg), beta=0.5)
    loss.set_keys(loc="latent", scale="latent_scale")
    x = torch.rand(3, 3, 16, 16)

    def batch(loc, scale):
        return TensorDict(pixels=x, latent=loc, latent_scale=scale, batch_size=[3])

    ok = loss(batch(torch.zeros(3, 4), torch.ones(3, 4)))
    assert torch.isfinite(ok["loss_kl"]) and torch.isfinite(ok["loss_reconstruction"])
    nan = torch.zeros(3, 4)
    nan[1, 2] = math.nan
    with pytest.raises(
        ValueError, match=r"posterior loc 'latent' holds 1 value\(s\) that are not finite"
    ):
        loss(batch(nan, torch.ones(3, 4)))
    with pytest.raises(ValueError, match=r"posterior scale 'latent_scale' holds 9 value.*> 0"):
        loss(batch(torch.zeros(3, 4), torch.ones(3, 4) * torch.tensor([1.0, 0.0, 0.0, -1.0])))
    with pytest.raises(
        ValueError, match=r"posterior loc 'latent' has shape \(3, 5\), expected \[3, 4\]"
    ):
        loss(batch(torch.zeros(3, 5), torch.ones(3, 5)))
    with pytest.raises(ValueError, match=r"posterior scale 'latent_scale' has shape \(3, 2, 4\)"):
        loss(batch(torch.zeros(3, 4), torch.ones(3, 2, 4)))
    unchecked = VAELoss(build_encoder(cfg), build_decoder(cfg), beta=0.5, validate_inputs=False)
    unchecked.set_keys(loc="latent", scale="latent_scale")
    assert unchecked(batch(nan, torch.ones(3, 4)))["loss_kl"].isnan()


def test_losses_fold_every_batch_dim_for_an_encoder_without_input_spec():
    # Audit 20: with a plain nn.Module encoder (no input_spec) the losses took the first dim
    # for the only batch dim, so [T, B, ...] frames reached the encoder as [T, B*C*H*W]
    # (VAELoss: a matmul shape error) or gave a misleading 'action' shape error
    # (ContrastiveLoss). The tensordict's batch dims say where the event starts.
    torch.manual_seed(0)
    enc = nn.Sequential(nn.Flatten(), nn.Linear(3 * 4 * 4, 2))
    dec = nn.Sequential(nn.Linear(2, 3 * 4 * 4), nn.Unflatten(-1, (3, 4, 4)))
    x1, x2 = torch.rand(2, 3, 3, 4, 4), torch.rand(2, 3, 3, 4, 4)
    frames = (x1 * 255).to(torch.uint8).movedim(-3, -1)  # env frames, uint8 HWC [T, B, H, W, C]
    pairs = TensorDict(
        image1=x1, image2=x2, action=torch.tensor([[1, 0, 1], [0, 1, 1]]), batch_size=[2, 3]
    )
    progress = torch.tensor([0.25, 0.75]).expand(2, 3, 2)
    c = progress[..., None, None, None]
    window = TensorDict(
        start=x1,
        goal=x2,
        intermediate=x1.unsqueeze(2) + c * (x2 - x1).unsqueeze(2),
        progress=progress,
        batch_size=[2, 3],
    )
    ae = {"beta": 0.0, "likelihood": "bernoulli"}
    cases = [
        (VAELoss(enc, dec, **ae), TensorDict(pixels=x1, batch_size=[2, 3])),
        (VAELoss(enc, dec, **ae), TensorDict(pixels=frames, batch_size=[2, 3])),
        (ContrastiveLoss(enc), pairs),
        (ActionContrastiveLoss(enc, dec, margin=1.0, **ae), pairs),
        (LinearisedVAELoss(enc, dec, **ae), window),
    ]
    for loss, td in cases:
        name = type(loss).__name__
        nested = loss(td.clone())
        flat = loss(td.clone().reshape(6))  # the same samples, one batch dim
        assert set(nested.keys()) == set(flat.keys()), name
        for key in flat.keys():  # every entry is a batch mean (or a setting)
            torch.testing.assert_close(nested[key], flat[key], equal_nan=True, msg=name + key)
    # vectors too: the event is what follows the tensordict's batch dims
    vae = VAELoss(nn.Linear(5, 2), nn.Linear(2, 5), beta=0.0, likelihood="gaussian")
    vec = TensorDict(pixels=torch.randn(2, 3, 5), batch_size=[2, 3])
    torch.testing.assert_close(
        vae(vec)["loss_reconstruction"], vae(vec.reshape(6))["loss_reconstruction"]
    )
    with pytest.raises(ValueError, match=r"'pixels' has shape \[2, 3\].*2 batch dim"):
        vae(TensorDict(pixels=torch.randn(2, 3), batch_size=[2, 3]))


def test_estimate_margin_checks_its_pairs_as_the_losses_do():
    # Audit 20: estimate_margin converted uint8 frames only; float frames skipped every
    # check, so 0-255 floats gave a margin ~150x too large, NaN frames a NaN margin and
    # HWC floats a PyTorch channel error from inside the trunk.
    torch.manual_seed(0)
    enc = build_encoder({**IMG, "image_size": 16})
    x1, x2 = torch.rand(4, 3, 16, 16), torch.rand(4, 3, 16, 16)

    def pairs(a, b):
        return TensorDict(image1=a, image2=b, action=torch.ones(4), batch_size=[4])

    ref = estimate_margin(enc, pairs(x1, x2))
    assert math.isfinite(ref) and ref > 0
    frames = [(x * 255).round().to(torch.uint8).movedim(-3, -1) for x in (x1, x2)]
    assert estimate_margin(enc, pairs(*frames)) == pytest.approx(ref, rel=0.05)  # uint8 HWC
    loss = ContrastiveLoss(enc)
    nan = x1.clone()
    nan[0, 0, 0, 0] = math.nan
    bad = [
        (pairs(x1 * 255, x2 * 255), r"'image1' must lie in \[0.0, 1.0\].*divide by 255"),
        (pairs(x1, nan), r"'image2' contains NaN"),
        (pairs(x1.movedim(-3, -1), x2.movedim(-3, -1)), r"'image1' must have shape \[batch"),
    ]
    for td, message in bad:
        with pytest.raises(ValueError, match=message):
            loss(td)  # the loss's own refusal ...
        with pytest.raises(ValueError, match="estimate_margin: " + message):
            estimate_margin(enc, td)  # ... is estimate_margin's
    with pytest.raises(ValueError, match=r"'image1' \[4, 2\] and 'image2' \[4, 3\] differ"):
        estimate_margin(nn.Identity(), pairs(torch.zeros(4, 2), torch.zeros(4, 3)))


def test_estimate_margin_reads_the_action_flag_as_the_loss_does():
    # Audit 22: the flag was cast with .bool(), so env action ids (0..3) or fractions counted
    # as action pairs and gave a wrong margin that the loss it calibrates then refused.
    x = torch.zeros(4, 2)
    far = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 0.0]])
    for flag in (torch.tensor([0, 1, 2, 3]), torch.full((4,), 0.3)):
        td = TensorDict(image1=x, image2=far, action=flag, batch_size=[4])
        with pytest.raises(ValueError, match="estimate_margin: 'action' must hold 0") as info:
            estimate_margin(nn.Identity(), td)
        with pytest.raises(ValueError, match=re.escape(str(info.value).split(": ", 1)[1])):
            ContrastiveLoss(nn.Identity())(td)  # the pair losses' refusal, word for word
    # flags [B, 1] are read as [B]: rows 1 and 3 are action pairs, l1 distances 1 and 3
    td = TensorDict(image1=x, image2=far, action=torch.tensor([[0], [1], [0], [1]]), batch_size=[4])
    assert estimate_margin(nn.Identity(), td) == pytest.approx(2.0)


def test_in_keys_name_every_entry_forward_reads():
    # Audit 22: VAELoss(recon_mask_key=...) read a key its in_keys left out (a batch cut to
    # in_keys failed), and LinearisedVAELoss left out its optional mask (cut to in_keys, the
    # padding frames silently counted).
    enc, dec = build_encoder(IMG), build_decoder(IMG)
    vae = VAELoss(enc, dec, recon_mask_key="object_ids", recon_mask_weight=1.0)
    assert vae.in_keys == ["pixels", "object_ids"]
    assert VAELoss(enc, dec, recon_mask_key="object_ids").in_keys == ["pixels"]  # weight 0
    batch = TensorDict(
        pixels=torch.rand(2, 3, 32, 32),
        object_ids=torch.ones(2, 32, 32, dtype=torch.uint8),
        other=torch.zeros(2),
        batch_size=[2],
    )
    assert "loss_mask_reconstruction" in vae(batch.select(*vae.in_keys)).keys()
    lin = LinearisedVAELoss(enc, dec, deterministic=True)
    assert lin.in_keys[-1] == "mask"
    torch.manual_seed(0)
    w = TensorDict(
        start=torch.rand(2, 3, 32, 32),
        goal=torch.rand(2, 3, 32, 32),
        intermediate=torch.rand(2, 3, 3, 32, 32),
        progress=torch.rand(2, 3),
        mask=torch.tensor([[True, False, False]] * 2),
        batch_size=[2],
    )
    full, cut = lin(w), lin(w.select(*lin.in_keys))
    assert torch.equal(full["loss_reconstruction"], cut["loss_reconstruction"])
    assert not torch.equal(
        full["loss_reconstruction"], lin(w.exclude("mask"))["loss_reconstruction"]
    )


def test_estimate_margin_refuses_a_non_finite_margin():
    class Overflow(nn.Module):
        def forward(self, x):
            return x.flatten(1) * torch.tensor([1.0, math.inf])  # finite inputs, inf codes

    td = TensorDict(
        image1=torch.zeros(2, 2), image2=torch.ones(2, 2), action=torch.ones(2), batch_size=[2]
    )
    with pytest.raises(ValueError, match="estimate_margin: the mean action-pair l1 distance is"):
        estimate_margin(Overflow(), td)


def test_a_float64_vae_reads_the_shared_posterior_in_its_own_dtype():
    # Audit 20: the encoder's TensorDict view writes float32 latents (its specs' dtype) and
    # VAELoss passed them to a float64 decoder as they were: a PyTorch dtype error.
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}
    torch.manual_seed(0)
    enc, dec = build_encoder(cfg).double(), build_decoder(cfg).double()
    direct = VAELoss(enc, dec, beta=0.1)
    shared = VAELoss(enc, dec, beta=0.1)
    shared.set_keys(loc="latent", scale="latent_scale")
    td = TensorDict(pixels=torch.rand(3, 3, 16, 16), batch_size=[3])
    torch.manual_seed(1)
    ref = direct(td.clone())
    viewed = enc.as_tensordict_module()(td.clone())  # the documented producer of the keys
    assert viewed["latent"].dtype == torch.float32
    torch.manual_seed(1)  # the same noise: the sample differs only by the float32 rounding
    out = shared(viewed)
    for key in ("loss_reconstruction", "loss_kl"):
        assert out[key].dtype == torch.float64, key
        torch.testing.assert_close(out[key], ref[key], rtol=1e-5, atol=1e-6)
    # a float64 posterior (the encoder's own output) gives the direct path's loss exactly
    loc, scale = enc.encode(td["pixels"])
    torch.manual_seed(1)
    exact = shared(td.clone().update({"latent": loc, "latent_scale": scale}))
    for key in ("loss_reconstruction", "loss_kl"):
        assert torch.equal(exact[key], ref[key]), key


def test_a_stochastic_encoders_posterior_needs_its_scale_key():
    # Audit 20: set_keys(loc=...) without scale= on a Gaussian encoder said "this encoder
    # is deterministic" with beta > 0 (untrue) and with beta = 0 decoded the mean unsampled.
    cfg = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}
    enc = build_encoder(cfg)
    td = enc(TensorDict(pixels=torch.rand(2, 3, 16, 16), batch_size=[2]))
    for beta in (0.1, 0.0):
        loss = VAELoss(enc, build_decoder(cfg), beta=beta)
        loss.set_keys(loc="latent")
        with pytest.raises(
            ValueError, match=r"stochastic \(Gaussian\) encoder.*set_keys\(scale='latent_scale'\)"
        ):
            loss(td)
        loss.set_keys(scale="latent_scale")
        assert torch.isfinite(loss(td)["loss_kl"])
    # a deterministic encoder's posterior is its loc alone, as before
    det = build_encoder({**cfg, "stochastic": False})
    ae = VAELoss(det, build_decoder(cfg), beta=0.0)
    ae.set_keys(loc="latent")
    out = ae(det(TensorDict(pixels=torch.rand(2, 3, 16, 16), batch_size=[2])))
    assert out["loss_kl"] == 0 and "latent_scale" not in out.keys()
    vae = VAELoss(det, build_decoder(cfg), beta=0.1)
    vae.set_keys(loc="latent")
    with pytest.raises(ValueError, match="this encoder is deterministic"):
        vae(det(TensorDict(pixels=torch.rand(2, 3, 16, 16), batch_size=[2])))
