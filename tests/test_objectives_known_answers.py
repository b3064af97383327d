"""Known answers for trl_staterep.objectives that the mutation run (tools/mutation.py) asked for.

Each test pins a number, a boundary or an error message that a one-line change in the library
would alter; results/mutation.md names the mutants each one kills. Expected values are hand
computed or come from ``torch.distributions`` / ``torch.nn.functional``, never from the loss
under test.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn

from trl_staterep.objectives.linearised import LinearisedVAELoss
from trl_staterep.objectives.schedules import (
    ConstantSchedule,
    CyclicSchedule,
    LinearSchedule,
    make_schedule,
)
from trl_staterep.objectives.ssim import RandomFeatureNet, feature_distance, ssim


# ----------------------------------------------------------------------------- schedules
@pytest.mark.parametrize(
    "build, name",
    [
        (lambda: LinearSchedule("0", 1.0, steps=1), "start"),
        (lambda: LinearSchedule(0.0, math.inf, steps=1), "end"),
        (lambda: LinearSchedule(0.0, 1.0, steps=-1), "steps"),
        (lambda: LinearSchedule(0.0, 1.0, steps=1, delay=True), "delay"),
        (lambda: LinearSchedule(0.0, 1.0, steps=1, before="x"), "before"),
        (lambda: CyclicSchedule(None, 1.0, period=2), "low"),
        (lambda: CyclicSchedule(0.0, math.nan, period=2), "high"),
        (lambda: CyclicSchedule(0.0, 1.0, period=0), "period"),
        (lambda: CyclicSchedule(0.0, 1.0, period=2, ratio="a"), "ratio"),
        (lambda: CyclicSchedule(0.0, 1.0, period=2, cycles=0), "cycles"),
        (lambda: ConstantSchedule(True), "value"),
    ],
)
def test_schedule_errors_name_the_argument(build, name):
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        build()


def test_schedule_boundaries():
    assert LinearSchedule(0.0, 1.0, steps=0)(0) == 1.0  # no ramp: straight to the end
    one = LinearSchedule(2.0, 4.0, steps=1)
    assert (one(0), one(1), one(5)) == (2.0, 4.0, 4.0)
    with pytest.raises(ValueError, match="steps must be an int >= 0, got 2.5"):
        LinearSchedule(0.0, 1.0, steps=2.5)
    with pytest.raises(ValueError, match="steps must be an int >= 0, got True"):
        LinearSchedule(0.0, 1.0, steps=True)
    # period 1 and a single cycle are the smallest legal values; ratio 1 ramps the whole cycle.
    assert CyclicSchedule(1.0, 3.0, period=1)(7) == 1.0
    single = CyclicSchedule(1.0, 3.0, period=4, ratio=1.0, cycles=1)
    assert [single(i) for i in range(6)] == [1.0, 1.5, 2.0, 2.5, 3.0, 3.0]
    for bad in (0.0, 1.5, -0.5):
        with pytest.raises(ValueError, match=r"ratio must be in \(0, 1\]"):
            CyclicSchedule(0.0, 1.0, period=2, ratio=bad)


def test_cyclic_schedule_known_values_with_nonzero_low():
    s = CyclicSchedule(2.0, 5.0, period=4, ratio=0.5)  # ramps 2 -> 5 over 2 steps, then holds
    assert [s(i) for i in range(9)] == [2.0, 3.5, 5.0, 5.0, 2.0, 3.5, 5.0, 5.0, 2.0]
    down = CyclicSchedule(4.0, 1.0, period=2, ratio=1.0)
    assert [down(i) for i in range(3)] == [4.0, 2.5, 4.0]
    assert CyclicSchedule(0.0, 1.0, period=2).ratio == 0.5  # the default ratio


def test_make_schedule_messages_name_the_coefficient():
    with pytest.raises(ValueError, match="^beta must be a number"):
        make_schedule(True, "beta")
    with pytest.raises(ValueError, match="^gamma must be a number"):
        make_schedule("x", "gamma")
    with pytest.raises(
        ValueError, match=r"^beta schedule 'kind' must be one of \['constant', 'cyclic', 'linear'\]"
    ):
        make_schedule({"kind": "exp"}, "beta")
    with pytest.raises(ValueError, match=r"^beta schedule \{'kind': 'linear', 'start': 0\}: "):
        make_schedule({"kind": "linear", "start": 0}, "beta")
    with pytest.raises(ValueError, match="^beta must be a finite number"):
        make_schedule(math.inf, "beta")
    rebuilt = make_schedule(LinearSchedule(1.0, 2.0, steps=3, delay=2, before=0.5).to_dict())
    assert [rebuilt(i) for i in (0, 2, 5)] == [0.5, 1.0, 2.0]


# ----------------------------------------------------------------------------- feature net
def test_random_feature_net_architecture_and_he_init():
    net = RandomFeatureNet(3, width=4, seed=0)
    shapes = [tuple(f.shape) for f in net(torch.rand(2, 3, 16, 16))]
    assert shapes == [(2, 4, 16, 16), (2, 8, 8, 8), (2, 16, 4, 4)]  # 3x3, pad 1, stride 1/2/2
    for conv, c_in in zip(net.stages, (3, 4, 8), strict=True):
        assert conv.kernel_size == (3, 3) and conv.padding == (1, 1) and conv.in_channels == c_in
        assert torch.equal(conv.bias, torch.zeros_like(conv.bias))
        assert not conv.weight.requires_grad
    # He init: N(0, 2 / fan_in), fan_in = c_in * 9; checked on a wide net for the statistics.
    wide = RandomFeatureNet(8, width=64, seed=1)
    for conv, c_in in zip(wide.stages, (8, 64, 128), strict=True):
        assert conv.weight.std().item() == pytest.approx(math.sqrt(2.0 / (c_in * 9)), rel=0.05)
    # The seed fixes the weights; the global RNG does not.
    torch.manual_seed(123)
    a = RandomFeatureNet(3, width=4, seed=5)
    torch.manual_seed(456)
    b = RandomFeatureNet(3, width=4, seed=5)
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))
    assert not torch.equal(
        a.stages[0].weight, RandomFeatureNet(3, width=4, seed=6).stages[0].weight
    )
    assert not net.train().training  # always frozen


def test_feature_distance_known_answer():
    net = RandomFeatureNet(3, width=4)
    x, y = torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8)
    fx, fy = net(x), net(y)
    expected = sum(((a - b) ** 2).flatten(1).mean(1) for a, b in zip(fx, fy, strict=True)) / 3
    torch.testing.assert_close(feature_distance(net, x, y), expected)
    # A net returning one tensor is one layer.
    single = nn.Conv2d(3, 2, 1)
    with torch.no_grad():
        want = ((single(x) - single(y)) ** 2).flatten(1).mean(1)
        torch.testing.assert_close(feature_distance(single, x, y), want)


# ----------------------------------------------------------------------------- linearised options
class ImageIdentity(nn.Module):
    """An identity 'encoder' on 1x2x2 images with an image input spec (flattens to 4 codes)."""

    input_spec = {"kind": "image", "shape": [1, 2, 2], "value_range": [0.0, 1.0]}

    def forward(self, x):
        return x.flatten(1)


class Unflatten(nn.Module):
    output_type = "logits"

    def forward(self, z):
        return z.reshape(-1, 1, 2, 2)


def _window(start, goal, progress):
    c = progress.reshape(*progress.shape, *([1] * (start.ndim - 1)))
    inter = start[:, None] + c * (goal - start)[:, None]
    return TensorDict(
        {"start": start, "goal": goal, "intermediate": inter, "progress": progress}, [len(start)]
    )


def _unbatched(td, **replace):
    """The same entries (some replaced) in a tensordict without a batch size, so any shape fits."""
    return TensorDict({**{k: td[k] for k in td.keys()}, **replace}, [])


def test_linearised_default_variance_and_options_reach_the_loss():
    start, goal = torch.randn(3, 4), torch.randn(3, 4)
    td = _window(start, goal, torch.tensor([[0.5]]).expand(3, 1))
    td["intermediate"] = td["intermediate"] + 0.2  # a known error of 0.2 per coordinate
    default = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian")(td)
    expected = -torch.distributions.Normal(0.0, math.sqrt(0.05)).log_prob(torch.tensor(0.2)) * 4
    torch.testing.assert_close(default["loss_reconstruction"], expected)
    wide = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", variance=0.5)(td)
    expected = -torch.distributions.Normal(0.0, math.sqrt(0.5)).log_prob(torch.tensor(0.2)) * 4
    torch.testing.assert_close(wide["loss_reconstruction"], expected)
    summed = LinearisedVAELoss(
        nn.Identity(), nn.Identity(), likelihood="gaussian", reduction="sum"
    )(td)
    torch.testing.assert_close(summed["loss_reconstruction"], 3 * default["loss_reconstruction"])
    # validate_inputs=False lets a NaN through; the default refuses it, naming the key.
    bad = td.clone()
    bad["goal"][0, 0] = math.nan
    with pytest.raises(ValueError, match="'goal'"):
        LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian")(bad)
    unchecked = LinearisedVAELoss(
        nn.Identity(), nn.Identity(), likelihood="gaussian", validate_inputs=False
    )(bad)
    assert unchecked["loss_reconstruction"].isnan()


def test_linearised_image_inputs_are_checked_against_the_encoder_spec():
    loss = LinearisedVAELoss(ImageIdentity(), Unflatten())
    assert loss.likelihood == "bernoulli"
    x = torch.rand(2, 1, 2, 2)
    td = _window(x, torch.rand(2, 1, 2, 2), torch.tensor([[0.5]]).expand(2, 1))
    out = loss(td)
    logits = x[:, None] + 0.5 * (td["goal"] - x)[:, None]
    nll = F.binary_cross_entropy_with_logits(logits, td["intermediate"], reduction="none")
    torch.testing.assert_close(out["loss_reconstruction"], nll.sum((1, 2, 3, 4)).mean())
    for key in ("start", "goal", "intermediate"):
        out_of_range = td.clone()
        out_of_range[key] = out_of_range[key] + 2.0
        with pytest.raises(ValueError, match=f"'{key}'"):
            loss(out_of_range)
    wrong = td.clone()
    wrong["goal"] = torch.rand(2, 1, 2, 3)
    with pytest.raises(ValueError, match=r"'goal' must have shape \[batch, \.\.\., 1, 2, 2\]"):
        loss(wrong)
    wrong = _unbatched(td, intermediate=torch.rand(2, 1, 1, 3, 2))
    with pytest.raises(
        ValueError, match=r"'intermediate' must have shape \[batch, \.\.\., 1, 2, 2\]"
    ):
        loss(wrong)


def test_linearised_shape_errors_spell_out_the_expected_shapes():
    loss = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian")
    start, goal = torch.randn(2, 5), torch.randn(2, 5)
    td = _window(start, goal, torch.tensor([[0.3, 0.6]]).expand(2, 2))
    with pytest.raises(ValueError, match=r"'goal' shape \[2, 4\] must equal 'start''s \[2, 5\]"):
        loss(td.clone().set("goal", torch.randn(2, 4)))
    with pytest.raises(ValueError, match=r"must have shape \[2, N, 5\], got \[2, 2, 4\]"):
        loss(td.clone().set("intermediate", torch.randn(2, 2, 4)))
    with pytest.raises(ValueError, match=r"must have shape \[2, N, 5\], got \[3, 2, 5\]"):
        loss(_unbatched(td, intermediate=torch.randn(3, 2, 5)))
    with pytest.raises(ValueError, match=r"must have shape \[2, N, 5\], got \[2, 5\]"):
        loss(_unbatched(td, intermediate=torch.randn(2, 5)))
    with pytest.raises(ValueError, match=r"'progress' must have shape \[2, 2\]"):
        loss(td.clone().set("progress", torch.rand(2, 3)))
    with pytest.raises(
        ValueError,
        match=r"'mask' must be a bool tensor of shape \[2, 2\], got torch.float32 \[2, 2\]",
    ):
        loss(td.clone().set("mask", torch.ones(2, 2)))
    with pytest.raises(ValueError, match=r"got torch.bool \[2, 1\]"):
        loss(_unbatched(td, mask=torch.ones(2, 1, dtype=torch.bool)))


def test_linearised_slerp_codes_and_float64_mask():
    # Unit codes a quarter turn apart: the slerp midpoint is at 45 degrees, the lerp one is not.
    start = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    goal = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    progress = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    inter = torch.full((1, 2, 2), math.sqrt(0.5), dtype=torch.float64)
    td = TensorDict(
        {
            "start": start,
            "goal": goal,
            "intermediate": inter,
            "progress": progress,
            "mask": torch.tensor([[True, False]]),
        },
        [1],
    )
    slerp = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", method="slerp")
    out = slerp(td)
    assert out["mse_intermediate"] < 1e-20 and out["loss_reconstruction"].dtype == torch.float64
    lerp = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian")(td)
    assert lerp["mse_intermediate"] == pytest.approx((math.sqrt(0.5) - 0.5) ** 2)


def test_linearised_endpoint_mse_and_masked_endpoints():
    loss = LinearisedVAELoss(
        nn.Identity(), nn.Identity(), likelihood="gaussian", include_endpoints=True
    )
    start, goal = torch.zeros(2, 3), torch.ones(2, 3)
    td = _window(start, goal, torch.tensor([[0.5, 0.5]]).expand(2, 2))
    td["intermediate"] = td["intermediate"] + 1.0  # error 1 on the intermediate frames only
    td["mask"] = torch.tensor([[True, False], [True, True]])
    out = loss(td)
    assert out["mse_intermediate"] == pytest.approx(1.0) and out["mse_endpoints"] == pytest.approx(
        0.0
    )
    # Reconstruction averages the 3 valid intermediates and the 4 always-valid endpoints.
    nll0 = -torch.distributions.Normal(0.0, math.sqrt(0.05)).log_prob(torch.tensor(0.0)) * 3
    nll1 = -torch.distributions.Normal(0.0, math.sqrt(0.05)).log_prob(torch.tensor(1.0)) * 3
    torch.testing.assert_close(out["loss_reconstruction"], (3 * nll1 + 4 * nll0) / 7)


# ----------------------------------------------------------------------------- SSIM
def ssim_reference(x: torch.Tensor, y: torch.Tensor, size: int, sigma=1.5, data_range=1.0):
    """Wang et al.'s SSIM per image, with scipy's Gaussian window and valid correlation."""
    import numpy as np
    from scipy.signal import correlate2d
    from scipy.signal.windows import gaussian

    g = gaussian(size, std=sigma)
    win = np.outer(g, g) / np.outer(g, g).sum()
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    out = []
    for a, b in zip(x.double().numpy(), y.double().numpy(), strict=True):
        maps = []
        for ca, cb in zip(a, b, strict=True):

            def blur(t):
                return correlate2d(t, win, mode="valid")

            mx, my = blur(ca), blur(cb)
            vx, vy, cov = blur(ca * ca) - mx**2, blur(cb * cb) - my**2, blur(ca * cb) - mx * my
            maps.append(
                (2 * mx * my + c1) * (2 * cov + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
            )
        out.append(np.mean(maps))
    return torch.tensor(out)


@pytest.mark.parametrize("hw, size", [(16, 11), (8, 7), (6, 5)])
def test_ssim_matches_an_independent_reference(hw, size):
    # Window 11 by default, shrunk to the largest odd size that fits a small image.
    gen = torch.Generator().manual_seed(hw)
    x = torch.rand(2, 3, hw, hw, generator=gen, dtype=torch.float64)
    y = (x + 0.3 * torch.randn(x.shape, generator=gen, dtype=torch.float64)).clamp(0, 1)
    got = ssim(x, y)
    assert got.dtype == torch.float64
    torch.testing.assert_close(got, ssim_reference(x, y, size), rtol=1e-9, atol=1e-12)
    # data_range scales the constants: images in [0, 255] with data_range=255 give the same.
    torch.testing.assert_close(ssim(255 * x, 255 * y, data_range=255.0), got, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(
        ssim(x, y, sigma=3.0), ssim_reference(x, y, size, sigma=3.0), rtol=1e-9, atol=1e-12
    )


def test_ssim_batch_shapes_and_errors():
    x = torch.rand(2, 4, 3, 8, 8)
    assert ssim(x, x.flip(-1)).shape == (2, 4)
    with pytest.raises(ValueError, match=r"got \[3, 8, 8\] and \[3, 8, 7\]"):
        ssim(torch.rand(3, 8, 8), torch.rand(3, 8, 7))
    with pytest.raises(ValueError, match=r"got \[8, 8\] and \[8, 8\]"):
        ssim(torch.rand(8, 8), torch.rand(8, 8))


# ----------------------------------------------------------------------------- contrastive
def test_contrastive_options_and_messages():
    from trl_staterep.objectives.contrastive import ContrastiveLoss

    x, y = torch.zeros(2, 2), torch.tensor([[3.0, 4.0], [0.3, 0.4]])
    td = TensorDict({"image1": x, "image2": y, "action": torch.tensor([0, 1])}, [2])
    # writeup form: a = 0 -> 0.5 * 25, a = 1 -> 0.5 * relu(0.5 - 0.25)
    out = ContrastiveLoss(nn.Identity())(td)
    torch.testing.assert_close(out["loss_contrastive"], torch.tensor((12.5 + 0.125) / 2))
    torch.testing.assert_close(
        ContrastiveLoss(nn.Identity(), reduction="sum")(td)["loss_contrastive"],
        torch.tensor(12.5 + 0.125),
    )
    assert out["margin"] == 0.5 and out.batch_size == torch.Size([])
    # normalize=False in the hadsell form keeps the raw codes: a = 0 -> 0.5 * 25.
    raw = ContrastiveLoss(nn.Identity(), form="hadsell", normalize=False)(td[:1])
    torch.testing.assert_close(raw["loss_contrastive"], torch.tensor(12.5))
    assert ContrastiveLoss(nn.Identity(), normalize=True).normalize
    # Inputs are validated by default (NaN named), not with validate_inputs=False.
    nan = td.clone()
    nan["image1"][0, 0] = math.nan
    with pytest.raises(ValueError, match="'image1'"):
        ContrastiveLoss(nn.Identity())(nan)
    assert ContrastiveLoss(nn.Identity(), validate_inputs=False)(nan)["loss_contrastive"].isnan()
    for bad in (0, -1.0, True, "1"):
        with pytest.raises(ValueError, match=f"margin must be a number > 0, got {bad!r}"):
            ContrastiveLoss(nn.Identity(), margin=bad)
    with pytest.raises(
        ValueError, match=r"'image1' \[2, 2\] and 'image2' \[2, 3\] differ in shape"
    ):
        ContrastiveLoss(nn.Identity())(
            TensorDict(
                {"image1": x, "image2": torch.zeros(2, 3), "action": torch.tensor([0, 1])}, [2]
            )
        )


def test_contrastive_checks_images_against_the_encoder_spec():
    from trl_staterep.objectives.contrastive import ContrastiveLoss

    loss = ContrastiveLoss(ImageIdentity())
    ok = torch.rand(2, 1, 2, 2)
    td = TensorDict({"image1": ok, "image2": ok.clone(), "action": torch.tensor([0, 0])}, [2])
    assert loss(td)["loss_contrastive"] == 0
    for key in ("image1", "image2"):
        wrong = _unbatched(td, **{key: torch.rand(2, 1, 3, 3)})
        with pytest.raises(
            ValueError, match=rf"'{key}' must have shape \[batch, \.\.\., 1, 2, 2\]"
        ):
            loss(wrong)
        outside = td.clone()
        outside[key] = outside[key] + 1.5  # the spec's value range is [0, 1]
        with pytest.raises(ValueError, match=f"'{key}'"):
            loss(outside)


# ----------------------------------------------------------------------------- common
def test_check_finite_messages():
    from trl_staterep.objectives.common import check_finite

    nan = torch.tensor(math.nan)
    with pytest.raises(FloatingPointError, match=r"^Non-finite loss: loss_a=nan\.") as info:
        check_finite({"loss_a": nan, "kl": nan, "loss_b": torch.tensor(1.0)})
    assert "No checkpoint was written" in str(info.value) and "step" not in str(info.value)
    with pytest.raises(FloatingPointError, match=r"loss_v=\[1\.0, inf\]"):
        check_finite({"loss_v": torch.tensor([1.0, math.inf])})
    with pytest.raises(
        FloatingPointError, match=r"at step 4: .*loss_z=nan.* Last good checkpoint: c\.pt\."
    ):
        check_finite({"diag": nan, "loss_z": nan}, step=4, checkpoint="c.pt")
    # Tuple keys are joined with dots; entries after a non-loss one are still checked.
    with pytest.raises(FloatingPointError, match=r"loss_x\.y=nan"):
        check_finite({"kl": nan, ("loss_x", "y"): nan})
    with pytest.raises(FloatingPointError, match="loss_t=nan"):
        check_finite(TensorDict({"kl": nan, "loss_t": nan}, []))
    check_finite({"kl": nan, "loss_ok": torch.tensor(0.0)})  # diagnostics may be NaN


def test_set_keys_and_global_step_state():
    from trl_staterep.objectives.vae import VAELoss

    loss = VAELoss(nn.Identity(), nn.Identity(), beta=0.0, likelihood="gaussian")
    loss.set_keys(pixels=("obs", "x"))  # a nested key
    assert loss.tensor_keys.pixels == ("obs", "x")
    for bad in ((), ("a", 1), 3):
        with pytest.raises(
            ValueError, match=r"set_keys\(pixels=\.\.\.\) needs a str or a tuple of str"
        ):
            loss.set_keys(pixels=bad)
    assert loss.step() == 1 and loss.step(3) == 4
    state = loss.state_dict()
    fresh = VAELoss(nn.Identity(), nn.Identity(), beta=0.0, likelihood="gaussian")
    fresh.load_state_dict(state)
    assert fresh.global_step == 4
    fresh.set_extra_state({"other": 1})  # a mapping without the step changes nothing
    assert fresh.global_step == 4
    fresh.set_extra_state(None)
    assert fresh.global_step == 4


# ----------------------------------------------------------------------------- VAE-A
def test_action_contrastive_defaults_and_options_reach_the_loss():
    from trl_staterep.objectives.action import ActionContrastiveLoss

    x, y = torch.zeros(2, 3), torch.tensor([[0.2, 0.0, 0.0], [1.0, 1.0, 0.0]])
    td = TensorDict({"image1": x, "image2": y, "action": torch.tensor([0, 1])}, [2])
    defaults = ActionContrastiveLoss(
        nn.Identity(), nn.Identity(), margin=3.0, likelihood="gaussian"
    )
    assert defaults.gamma == 1.0 and defaults.beta == 1.0
    loss = ActionContrastiveLoss(
        nn.Identity(), nn.Identity(), margin=3.0, likelihood="gaussian", beta=0.0
    )
    out = loss(td)
    # pair 0: no action, L1 0.2; pair 1: action, relu(3 - 2) = 1 -> mean 0.6 (gamma 1).
    torch.testing.assert_close(out["loss_action"], torch.tensor(0.6))
    torch.testing.assert_close(out["action_loss"], torch.tensor(0.6))
    assert (float(out["gamma"]), float(out["margin"])) == (1.0, 3.0)
    # Identity decoder: reconstruction is exact, so the NLL is the default variance's constant.
    const = 0.5 * 3 * math.log(2 * math.pi * 0.05)
    torch.testing.assert_close(out["loss_reconstruction"], torch.tensor(const))
    wide = ActionContrastiveLoss(
        nn.Identity(), nn.Identity(), margin=3.0, likelihood="gaussian", beta=0.0, variance=0.5
    )(td)
    torch.testing.assert_close(
        wide["loss_reconstruction"], torch.tensor(0.5 * 3 * math.log(math.pi))
    )
    summed = ActionContrastiveLoss(
        nn.Identity(), nn.Identity(), margin=3.0, beta=0.0, likelihood="gaussian", reduction="sum"
    )(td)
    torch.testing.assert_close(summed["loss_action"], torch.tensor(1.2))
    # Session 17 audit: a sum over the 2 pairs of 1/2 (L_vae(x_i) + L_vae(x_j)) is 2 * const,
    # not the sum over all 4 images (which doubled the VAE terms against gamma * L_action).
    torch.testing.assert_close(summed["loss_reconstruction"], torch.tensor(2 * const))
    nan = td.clone()
    nan["image2"][0, 0] = math.nan
    with pytest.raises(ValueError, match="'image2'"):
        ActionContrastiveLoss(
            nn.Identity(), nn.Identity(), margin=3.0, beta=0.0, likelihood="gaussian"
        )(nan)
    unchecked = ActionContrastiveLoss(
        nn.Identity(),
        nn.Identity(),
        margin=3.0,
        beta=0.0,
        likelihood="gaussian",
        validate_inputs=False,
    )(nan)
    assert unchecked["loss_reconstruction"].isnan()
    with pytest.raises(ValueError, match=r"^on must be one of \['mean', 'sample'\], got 'codes'"):
        ActionContrastiveLoss(
            nn.Identity(), nn.Identity(), margin=1.0, on="codes", likelihood="gaussian"
        )
    with pytest.raises(ValueError, match="^ActionContrastiveLoss: gamma must be a number"):
        ActionContrastiveLoss(
            nn.Identity(), nn.Identity(), margin=1.0, gamma="big", likelihood="gaussian"
        )
    with pytest.raises(
        ValueError, match=r"'image1' \[2, 3\] and 'image2' \[2, 4\] differ in shape"
    ):
        loss(
            TensorDict(
                {"image1": x, "image2": torch.zeros(2, 4), "action": torch.tensor([0, 1])}, [2]
            )
        )


def test_action_contrastive_checks_images_and_passes_content_options():
    from trl_staterep.objectives.action import ActionContrastiveLoss

    net = RandomFeatureNet(1, width=2)
    loss = ActionContrastiveLoss(
        ImageIdentity(),
        Unflatten(),
        margin=1.0,
        beta=0.0,
        content_weight=0.5,
        content="features",
        feature_net=net,
    )
    assert loss.recon.feature_net is net and loss.recon.content == "features"
    x1, x2 = torch.rand(2, 1, 2, 2), torch.rand(2, 1, 2, 2)
    td = TensorDict({"image1": x1, "image2": x2, "action": torch.tensor([0, 1])}, [2])
    out = loss(td)
    both = torch.cat([x1, x2])
    expected = feature_distance(net, torch.sigmoid(both), both).mean()
    # weight * pixels per image (4) * the feature distance, averaged over both images.
    torch.testing.assert_close(out["loss_content"], 0.5 * 4 * expected, rtol=1e-5, atol=1e-7)
    for key in ("image1", "image2"):
        wrong = _unbatched(td, **{key: torch.rand(2, 1, 3, 3)})
        with pytest.raises(
            ValueError, match=rf"'{key}' must have shape \[batch, \.\.\., 1, 2, 2\]"
        ):
            loss(wrong)
        outside = td.clone()
        outside[key] = outside[key] - 1.0  # below the Bernoulli targets' range [0, 1]
        with pytest.raises(ValueError, match=f"'{key}'"):
            loss(outside)


# ----------------------------------------------------------------------------- VAE: posterior keys, outputs
class FixedPosterior(nn.Module):
    """A Gaussian 'encoder' with ``loc = x`` and a fixed scale."""

    def __init__(self, scale: torch.Tensor) -> None:
        super().__init__()
        self.fixed_scale = scale

    def encode(self, x):
        return x, self.fixed_scale.expand_as(x)


def test_vae_reads_a_given_posterior_instead_of_encoding():
    from trl_staterep.objectives.vae import VAELoss

    enc = FixedPosterior(torch.full((2,), 5.0))  # would give KL with scale 5 if it were used
    loss = VAELoss(enc, nn.Identity(), beta=1.0, likelihood="gaussian")
    loss.set_keys(loc="mu", scale="sigma")
    x = torch.randn(3, 2)
    mu, sigma = torch.randn(3, 2), torch.full((3, 2), 0.5)
    out = loss(TensorDict({"pixels": x, "mu": mu, "sigma": sigma}, [3]))
    kl = torch.distributions.kl_divergence(
        torch.distributions.Normal(mu, sigma), torch.distributions.Normal(0.0, 1.0)
    ).sum(-1)
    torch.testing.assert_close(out["loss_kl"], kl.mean())
    torch.testing.assert_close(out["latent_scale"], torch.tensor(0.5))
    # loc alone: a deterministic posterior, decoded as is.
    det = VAELoss(enc, nn.Identity(), beta=0.0, likelihood="gaussian")
    det.set_keys(loc="mu")
    out = det(TensorDict({"pixels": x, "mu": x.clone()}, [3]))
    assert out["mse"] == 0 and "latent_scale" not in out.keys()
    bad = VAELoss(enc, nn.Identity(), likelihood="gaussian")
    bad.set_keys(scale="sigma")
    with pytest.raises(
        ValueError, match=r"set_keys\(scale=\.\.\.\) needs set_keys\(loc=\.\.\.\) too"
    ):
        bad(TensorDict({"pixels": x, "sigma": sigma}, [3]))
    with pytest.raises(
        KeyError, match=r"posterior scale key 'sigma' must hold a float tensor .*got NoneType"
    ):
        loss(TensorDict({"pixels": x, "mu": mu}, [3]))
    with pytest.raises(
        KeyError, match=r"posterior loc key 'mu' must hold a float tensor .*got torch.int64"
    ):
        loss(
            TensorDict({"pixels": x, "mu": torch.ones(3, 2, dtype=torch.long), "sigma": sigma}, [3])
        )
    with pytest.raises(
        ValueError,
        match=r"posterior loc 'mu' has shape \(3, 1, 2\), expected \[3, latent_dim\] to match 'pixels'",
    ):
        loss(TensorDict({"pixels": x, "mu": torch.randn(3, 1, 2), "sigma": sigma}, [3]))


def test_vae_outputs_on_images_with_two_batch_dims():
    from trl_staterep.objectives.vae import VAELoss

    loss = VAELoss(ImageIdentity(), Unflatten(), beta=0.0, content_weight=0.2)
    x = torch.rand(2, 3, 1, 2, 2)
    out = loss(TensorDict({"pixels": x}, [2, 3]))
    nll = F.binary_cross_entropy_with_logits(x, x, reduction="none").sum((2, 3, 4))
    torch.testing.assert_close(out["loss_reconstruction"], nll.mean())
    s = ssim(torch.sigmoid(x), x)
    torch.testing.assert_close(out["ssim"], s.mean())
    torch.testing.assert_close(out["loss_content"], (0.2 * 4 * (1 - s)).mean())
    torch.testing.assert_close(out["mse"], (torch.sigmoid(x) - x).pow(2).mean())
    plain = VAELoss(ImageIdentity(), Unflatten(), beta=0.0)(TensorDict({"pixels": x}, [2, 3]))
    assert "loss_content" not in plain.keys() and "ssim" not in plain.keys()
    with pytest.raises(ValueError, match="'pixels'"):
        loss(TensorDict({"pixels": x + 1.0}, [2, 3]))  # Bernoulli targets must lie in [0, 1]


# ----------------------------------------------------------------------------- distances, actions
@pytest.mark.parametrize(
    "distance, fn",
    [
        ("l1", lambda d: d.abs().sum(-1)),
        ("l1_squared", lambda d: d.abs().sum(-1) ** 2),
        ("l2", lambda d: d.pow(2).sum(-1).sqrt()),
        ("l2_squared", lambda d: d.pow(2).sum(-1)),
    ],
)
def test_latent_distance_over_the_last_dim_of_batched_codes(distance, fn):
    from trl_staterep.objectives.action import latent_distance

    z1, z2 = torch.randn(2, 3, 4), torch.randn(2, 3, 4)
    got = latent_distance(z1, z2, distance)
    assert got.shape == (2, 3)
    torch.testing.assert_close(got, fn(z1 - z2))


def test_l2_distance_has_a_zero_gradient_at_zero_and_bad_names_are_listed():
    from trl_staterep.objectives.action import latent_distance

    z = torch.zeros(2, 3, requires_grad=True)
    latent_distance(z, torch.zeros(2, 3), "l2").sum().backward()
    assert torch.equal(z.grad, torch.zeros(2, 3))
    with pytest.raises(
        ValueError,
        match=r"^distance must be one of \['l1', 'l1_squared', 'l2', 'l2_squared'\], got 'cos'",
    ):
        latent_distance(z, z, "cos")


def test_action_key_shapes_messages_and_single_pair_means():
    from trl_staterep.objectives.action import ActionContrastiveLoss

    loss = ActionContrastiveLoss(
        nn.Identity(), nn.Identity(), margin=5.0, beta=0.0, likelihood="gaussian"
    )
    x, y = torch.zeros(2, 2), torch.tensor([[1.0, 2.0], [3.0, 1.0]])
    # One action pair (L1 3) and one no-action pair (L1 4): each mean is over a single pair.
    out = loss(TensorDict({"image1": x, "image2": y, "action": torch.tensor([[1], [0]])}, [2]))
    torch.testing.assert_close(out["distance_action"], torch.tensor(3.0))
    torch.testing.assert_close(out["distance_no_action"], torch.tensor(4.0))
    torch.testing.assert_close(out["loss_action"], torch.tensor((2.0 + 4.0) / 2))
    with pytest.raises(
        KeyError,
        match=r"^\"ActionContrastiveLoss: key 'action' \(1 = an action separates the pair\) not found",
    ):
        loss(TensorDict({"image1": x, "image2": y}, [2]))
    with pytest.raises(
        TypeError, match="ActionContrastiveLoss: 'action' must be a tensor, got NonTensorData"
    ):
        loss(
            TensorDict({"image1": x, "image2": y, "action": [1, 0]}, [2]).set_non_tensor(
                "action", [1, 0]
            )
        )
    with pytest.raises(
        ValueError,
        match=r"^ActionContrastiveLoss: 'action' must have shape \[2\] \(or with a trailing 1\)",
    ):
        loss(_unbatched(TensorDict({"image1": x, "image2": y}, [2]), action=torch.ones(2, 2)))
    with pytest.raises(
        ValueError, match=r"^ActionContrastiveLoss: 'action' must hold 0 \(no action\) or 1"
    ):
        loss(TensorDict({"image1": x, "image2": y, "action": torch.tensor([2, 0])}, [2]))


def test_ssim_window_fits_rectangular_images_and_a_single_image():
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 6, 9, generator=gen, dtype=torch.float64)
    y = torch.rand(2, 3, 6, 9, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(ssim(x, y), ssim_reference(x, y, 5), rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(
        ssim(x.mT, y.mT), ssim_reference(x.mT, y.mT, 5), rtol=1e-9, atol=1e-12
    )
    x, y = x[..., :6, :6].repeat(1, 1, 3, 3), y[..., :6, :6].repeat(1, 1, 3, 3)  # 18 x 18
    torch.testing.assert_close(
        ssim(x, y, window_size=7), ssim_reference(x, y, 7), rtol=1e-9, atol=1e-12
    )
    torch.testing.assert_close(
        ssim(x, y, window_size=8), ssim_reference(x, y, 7), rtol=1e-9, atol=1e-12
    )
    single = ssim(x[0], y[0])
    assert single.shape == () and single == pytest.approx(float(ssim(x, y)[0]))


# ----------------------------------------------------------------------------- input messages
class SignedImageIdentity(ImageIdentity):
    """ImageIdentity whose spec allows [-1, 1]: a loss's own range must win over the spec's."""

    input_spec = {"kind": "image", "shape": [1, 2, 2], "value_range": [-1.0, 1.0]}


class VectorSpecIdentity(nn.Module):
    """An identity encoder on 3-vectors with a (non-image) input spec and no value range."""

    input_spec = {"kind": "vector", "shape": [3]}

    def forward(self, x):
        return x


def test_read_messages_name_the_loss_the_key_and_the_expected_form():
    from trl_staterep.objectives.vae import VAELoss

    vec = VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", beta=0.0)
    with pytest.raises(
        KeyError,
        match=r"^\"VAELoss: key 'pixels' not found in the input tensordict \(keys: \['x'\]\); "
        r"rename with set_keys\(\)\.\"$",
    ):
        vec(TensorDict({"x": torch.zeros(2, 3)}, [2]))
    nested = VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", beta=0.0)
    nested.set_keys(pixels=("obs", "state"))
    with pytest.raises(KeyError, match=r"key 'obs\.state' not found .*\(keys: \['obs\.other'\]\)"):
        nested(TensorDict({"obs": {"other": torch.zeros(2, 3)}}, [2]))
    torch.testing.assert_close(  # the nested key itself is read
        nested(TensorDict({"obs": {"state": torch.zeros(2, 3)}}, [2]))["mse"], torch.tensor(0.0)
    )
    with pytest.raises(
        TypeError,
        match=r"^VAELoss: 'pixels' must be a tensor \(a float tensor\), got NonTensorData\.$",
    ):
        vec(TensorDict({"pixels": "abc"}, []))
    with pytest.raises(
        TypeError, match=r"^VAELoss: 'pixels' must be a float tensor, got dtype torch\.int64\.$"
    ):
        vec(TensorDict({"pixels": torch.zeros(2, 3, dtype=torch.long)}, [2]))
    img = VAELoss(ImageIdentity(), Unflatten(), beta=0.0)
    with pytest.raises(
        TypeError,
        match=r"^VAELoss: 'pixels' must be uint8 HWC \[\*batch, H, W, C\] or float CHW "
        r"\[\*batch, C, H, W\] in \[0, 1\], got dtype torch\.int64\.$",
    ):
        img(TensorDict({"pixels": torch.zeros(2, 1, 2, 2, dtype=torch.long)}, [2]))
    with pytest.raises(
        TypeError,
        match=r"^VAELoss: 'pixels' must be a tensor \(uint8 HWC .* in \[0, 1\]\), got NonTensorData\.$",
    ):
        img(TensorDict({"pixels": "abc"}, []))
    with pytest.raises(
        ValueError,
        match=r"^VAELoss: 'pixels' must have shape \[batch, \.\.\., 1, 2, 2\], got \[1, 2, 2\]\.$",
    ):
        img(TensorDict({"pixels": torch.rand(1, 2, 2)}, []))  # the event alone: no batch dim
    with pytest.raises(ValueError, match=r"^VAELoss: 'pixels' contains NaN or inf values\.$"):
        vec(TensorDict({"pixels": torch.tensor([[0.0, math.inf, 0.0]])}, [1]))
    with pytest.raises(
        ValueError,
        match=r"^VAELoss: 'pixels' must lie in \[0\.0, 1\.0\], got values in \[0, 2\] "
        r"\(0-255 values\? divide by 255\)\.$",
    ):
        img(TensorDict({"pixels": torch.tensor([0.0, 2.0, 1.0, 0.5]).reshape(1, 1, 2, 2)}, [1]))
    with pytest.raises(
        ValueError,
        match=r"^VAELoss: 'pixels' must lie in \[0\.0, 1\.0\], got values in \[-0\.5, 1\]\.$",
    ):
        img(TensorDict({"pixels": torch.tensor([-0.5, 1.0, 1.0, 0.5]).reshape(1, 1, 2, 2)}, [1]))


def test_read_range_tolerance_is_one_millionth_on_both_sides():
    from trl_staterep.objectives.vae import VAELoss

    loss = VAELoss(ImageIdentity(), Unflatten(), beta=0.0)
    inside = torch.tensor([-5e-7, 1.0 + 5e-7, 0.5, 0.5], dtype=torch.float64).reshape(1, 1, 2, 2)
    assert torch.isfinite(loss(TensorDict({"pixels": inside}, [1]))["loss_reconstruction"])
    for bad in (-2e-6, 1.0 + 2e-6):
        outside = torch.tensor([bad, 0.5, 0.5, 0.5], dtype=torch.float64).reshape(1, 1, 2, 2)
        with pytest.raises(ValueError, match=r"'pixels' must lie in \[0\.0, 1\.0\]"):
            loss(TensorDict({"pixels": outside}, [1]))


def test_loss_argument_messages():
    from trl_staterep.objectives.common import likelihood_for
    from trl_staterep.objectives.vae import VAELoss

    with pytest.raises(
        ValueError, match=r"^reduction must be one of \['mean', 'sum'\], got 'max'\.$"
    ):
        VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", reduction="max")
    with pytest.raises(TypeError, match=r"^encoder and decoder must be nn\.Modules\.$"):
        VAELoss(nn.Identity(), lambda z: z, likelihood="gaussian")
    with pytest.raises(TypeError, match=r"^encoder and decoder must be nn\.Modules\.$"):
        VAELoss(lambda x: x, nn.Identity(), likelihood="gaussian")
    loss = VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", beta=lambda step: -step)
    loss.global_step = 2
    with pytest.raises(
        ValueError,
        match=r"^VAELoss: beta schedule gave -2\.0 at step 2; beta must be a finite number >= 0\.$",
    ):
        _ = loss.beta
    with pytest.raises(
        ValueError,
        match=r"^likelihood=None needs a decoder with output_type \('logits' or 'mean'\); pass "
        r"likelihood='bernoulli' or 'gaussian'\.$",
    ):
        likelihood_for(nn.Identity(), None)
    with pytest.raises(
        ValueError,
        match=r"^likelihood must be one of \['bernoulli', 'gaussian'\] or None, got 'poisson'\.$",
    ):
        likelihood_for(nn.Identity(), "poisson")
    with pytest.raises(
        ValueError,
        match=r"^likelihood='gaussian' needs a decoder that outputs mean, but this decoder outputs "
        r"logits \(set decoder_output='mean' in its config\)\.$",
    ):
        likelihood_for(Unflatten(), "gaussian")
    enc = FixedPosterior(torch.ones(2))
    vae = VAELoss(enc, nn.Identity(), likelihood="gaussian")
    vae.set_keys(loc="mu", scale="sigma")
    with pytest.raises(
        ValueError,
        match=r"^VAELoss: posterior scale 'sigma' has shape \(3, 1, 2\), expected \[3, latent_dim\] "
        r"to match 'pixels'\.$",
    ):
        vae(
            TensorDict(
                {
                    "pixels": torch.zeros(3, 2),
                    "mu": torch.zeros(3, 2),
                    "sigma": torch.ones(3, 1, 2),
                },
                [3],
            )
        )
    with pytest.raises(
        KeyError,
        match=r"VAELoss: the posterior loc key 'mu' must hold a float tensor \[\*batch, latent_dim\] "
        r"\(got NoneType\); it is set with set_keys\(loc=\.\.\., scale=\.\.\.\)\.",
    ):
        vae(TensorDict({"pixels": torch.zeros(3, 2)}, [3]))


# ----------------------------------------------------------------------------- ReconstructionTerm
def test_reconstruction_term_checks_and_messages():
    from trl_staterep.objectives.common import ReconstructionTerm

    assert ReconstructionTerm().likelihood == "bernoulli"  # the default
    assert ReconstructionTerm().variance == 0.05 and ReconstructionTerm().content_weight == 0.0
    with pytest.raises(
        ValueError,
        match=r"^likelihood must be one of \['bernoulli', 'gaussian'\], got 'laplace'\.$",
    ):
        ReconstructionTerm("laplace")
    with pytest.raises(
        ValueError, match=r"^content must be one of \['ssim', 'features'\], got 'lpips'\.$"
    ):
        ReconstructionTerm("gaussian", content="lpips")
    for bad in (True, "1", 0, -0.5, math.nan):
        with pytest.raises(
            ValueError, match=rf"^variance must be a number > 0, got {re_escape(bad)}\.$"
        ):
            ReconstructionTerm("gaussian", variance=bad)
    assert ReconstructionTerm("gaussian", variance=2).variance == 2.0  # an int is a number
    for bad in (True, "1", -0.5):
        with pytest.raises(
            ValueError, match=rf"^content_weight must be a number >= 0, got {re_escape(bad)}\.$"
        ):
            ReconstructionTerm("gaussian", content_weight=bad)
    assert ReconstructionTerm("gaussian", content_weight=0).content_weight == 0.0
    assert ReconstructionTerm("gaussian", content_weight=2).content_weight == 2.0
    term = ReconstructionTerm("gaussian", variance=0.5, content_weight=1.0, content="ssim")
    with pytest.raises(
        ValueError, match=r"^decoder output shape \[2, 3\] does not match the target's \[2, 4\]\.$"
    ):
        term(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(
        ValueError, match=r"^content term 'ssim' needs images \[\*batch, C, H, W\], got \[2, 4\]\.$"
    ):
        term(torch.zeros(2, 4), torch.zeros(2, 4))


def re_escape(value) -> str:
    import re

    return re.escape(repr(value))


def test_reconstruction_term_known_outputs_and_default_feature_net():
    from trl_staterep.objectives.common import ReconstructionTerm

    out = ReconstructionTerm("gaussian", variance=0.5)(torch.ones(2, 3), torch.zeros(2, 3))
    # Per sample: 3 * (0.5 * (1 / 0.5 + log(2 pi 0.5))); event_ndim defaults to all but dim 0.
    torch.testing.assert_close(out["nll"], torch.full((2,), 1.5 * (2.0 + math.log(math.pi))))
    torch.testing.assert_close(out["mse"], torch.ones(2))
    torch.testing.assert_close(out["content"], torch.zeros(2))
    assert set(out) == {"nll", "mse", "content"}
    off = ReconstructionTerm("bernoulli", content="features")  # weight 0: no net is built
    assert off.feature_net is None
    term = ReconstructionTerm("bernoulli", content_weight=1.0, content="features", channels=2)
    assert isinstance(term.feature_net, RandomFeatureNet)
    assert term.feature_net.stages[0].in_channels == 2
    torch.testing.assert_close(
        term.feature_net.stages[0].weight, RandomFeatureNet(2).stages[0].weight
    )
    assert (
        ReconstructionTerm("bernoulli", content_weight=1.0, content="features")
        .feature_net.stages[0]
        .in_channels
        == 3
    )


def test_random_feature_net_defaults_and_train_mode():
    net = RandomFeatureNet()
    assert [s.in_channels for s in net.stages] == [3, 16, 32]
    assert [s.out_channels for s in net.stages] == [16, 32, 64]
    torch.testing.assert_close(net.stages[0].weight, RandomFeatureNet(3, 16, 0).stages[0].weight)
    assert not torch.equal(net.stages[0].weight, RandomFeatureNet(3, 16, 1).stages[0].weight)
    assert net.train() is net and not net.training  # frozen whatever mode is asked for
    assert not net.train(True).training


# ----------------------------------------------------------------------------- VAE base wiring
def test_vae_base_defaults_and_channel_wiring():
    from trl_staterep.objectives.vae import VAELoss

    loss = VAELoss(nn.Identity(), Unflatten())
    assert loss.likelihood == "bernoulli"  # likelihood=None follows the decoder's output_type
    assert loss.beta == 1.0 and loss.recon.variance == 0.05 and loss.recon.content_weight == 0.0
    assert loss.recon.content == "ssim" and loss.deterministic is False
    assert loss.reduction == "mean" and loss.validate_inputs is True
    assert loss._target_range() == (0.0, 1.0)
    gauss = VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", variance=0.3)
    assert gauss._target_range() is None and gauss.recon.variance == 0.3

    class TwoChannel(ImageIdentity):
        input_spec = {"kind": "image", "shape": [2, 2, 2], "value_range": [0.0, 1.0]}

    feats = VAELoss(TwoChannel(), Unflatten(), content_weight=0.5, content="features")
    assert feats.recon.content_weight == 0.5 and feats.recon.content == "features"
    assert feats.recon.feature_net.stages[0].in_channels == 2  # the spec's channel count
    states = VAELoss(
        VectorSpecIdentity(),
        nn.Identity(),
        likelihood="gaussian",
        content_weight=0.5,
        content="features",
    )
    assert states.recon.feature_net.stages[0].in_channels == 3  # not an image spec: the default
    net = RandomFeatureNet(2, width=2)
    given = VAELoss(
        TwoChannel(), Unflatten(), content_weight=0.5, content="features", feature_net=net
    )
    assert given.recon.feature_net is net
    det = VAELoss(
        FixedPosterior(torch.full((3,), 5.0)),
        nn.Identity(),
        likelihood="gaussian",
        deterministic=True,
        beta=0.0,
    )
    assert det(TensorDict({"pixels": torch.zeros(4, 3)}, [4]))["mse"] == 0  # the mean is decoded
    with pytest.raises(
        ValueError,
        match=r"^beta=0\.5 needs a stochastic encoder \(a Gaussian head\); "
        r"this encoder is deterministic: use beta=0 for a plain autoencoder\.$",
    ):
        VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", beta=0.5)(
            TensorDict({"pixels": torch.zeros(4, 3)}, [4])
        )
    ae = VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", beta=0.0)
    out = ae(TensorDict({"pixels": torch.zeros(4, 3, dtype=torch.float64)}, [4]))
    assert out["kl"] == 0 and out["kl"].dtype == torch.float64


# ----------------------------------------------------------------------------- loss ranges win over spec ranges
def test_bernoulli_range_is_enforced_even_when_the_spec_allows_more():
    from trl_staterep.objectives.action import ActionContrastiveLoss
    from trl_staterep.objectives.vae import VAELoss

    neg = torch.full((2, 1, 2, 2), -0.5)  # inside the spec's [-1, 1], outside Bernoulli's [0, 1]
    ok = torch.rand(2, 1, 2, 2)
    msg = r"must lie in \[0\.0, 1\.0\], got values in \[-0\.5, -0\.5\]"
    with pytest.raises(ValueError, match=rf"^VAELoss: 'pixels' {msg}"):
        VAELoss(SignedImageIdentity(), Unflatten(), beta=0.0)(TensorDict({"pixels": neg}, [2]))
    act = ActionContrastiveLoss(SignedImageIdentity(), Unflatten(), margin=1.0, beta=0.0)
    for key in ("image1", "image2"):
        td = TensorDict({"image1": ok, "image2": ok, "action": torch.tensor([0, 1])}, [2])
        td[key] = neg
        with pytest.raises(ValueError, match=rf"^ActionContrastiveLoss: '{key}' {msg}"):
            act(td)
    lin = LinearisedVAELoss(SignedImageIdentity(), Unflatten())
    window = _window(ok, torch.rand(2, 1, 2, 2), torch.tensor([[0.5]]).expand(2, 1))
    for key, value in (("start", neg), ("goal", neg), ("intermediate", neg[:, None])):
        with pytest.raises(ValueError, match=rf"^LinearisedVAELoss: '{key}' {msg}"):
            lin(window.clone().set(key, value))
    for bad in (-0.25, 1.25):
        with pytest.raises(
            ValueError, match=r"^LinearisedVAELoss: 'progress' must lie in \[0\.0, 1\.0\]"
        ):
            lin(window.clone().set("progress", torch.full((2, 1), bad)))
    # Gaussian losses take the spec's range: -0.5 is fine, -1.5 is not.
    gauss = VAELoss(SignedImageIdentity(), nn.Identity(), likelihood="gaussian", beta=0.0)
    assert gauss._target_range() is None
    lin_g = LinearisedVAELoss(SignedImageIdentity(), Unflatten(), likelihood="bernoulli")
    assert lin_g._target_range() == (0.0, 1.0)


# ----------------------------------------------------------------------------- two batch dims with a spec
def test_pair_losses_and_linearised_take_two_batch_dims_with_a_spec_encoder():
    from trl_staterep.objectives.action import ActionContrastiveLoss
    from trl_staterep.objectives.contrastive import ContrastiveLoss

    x1, x2 = torch.rand(2, 3, 1, 2, 2), torch.rand(2, 3, 1, 2, 2)
    a = torch.tensor([[0, 1, 0], [1, 1, 0]])
    td = TensorDict({"image1": x1, "image2": x2, "action": a}, [2, 3])
    sq = (x1 - x2).flatten(2).pow(2).sum(-1)
    out = ContrastiveLoss(ImageIdentity(), margin=2.0)(td)
    per = 0.5 * (a * torch.relu(2.0 - sq) + (1 - a) * sq)
    torch.testing.assert_close(out["loss_contrastive"], per.mean())
    act = ActionContrastiveLoss(ImageIdentity(), Unflatten(), margin=3.0, beta=0.0)(td)
    d = (x1 - x2).flatten(2).abs().sum(-1)
    torch.testing.assert_close(act["action_loss"], (a * torch.relu(3.0 - d) + (1 - a) * d).mean())
    start, goal = torch.rand(2, 3, 1, 2, 2), torch.rand(2, 3, 1, 2, 2)
    progress = torch.full((2, 3, 1), 0.25)
    inter = (start + 0.25 * (goal - start))[:, :, None]
    lin = LinearisedVAELoss(ImageIdentity(), Unflatten())(
        TensorDict(
            {"start": start, "goal": goal, "intermediate": inter, "progress": progress}, [2, 3]
        )
    )
    nll = F.binary_cross_entropy_with_logits(inter, inter, reduction="none").sum((3, 4, 5))
    torch.testing.assert_close(lin["loss_reconstruction"], nll.mean())


# ----------------------------------------------------------------------------- linearised options
def test_linearised_sum_with_a_mask_adds_only_the_valid_frames():
    start, goal = torch.zeros(1, 2), torch.zeros(1, 2)
    inter = torch.tensor([[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]])
    td = TensorDict(
        {
            "start": start,
            "goal": goal,
            "intermediate": inter,
            "progress": torch.full((1, 3), 0.5),
            "mask": torch.tensor([[True, False, True]]),
        },
        [1],
    )
    loss = LinearisedVAELoss(
        nn.Identity(), nn.Identity(), likelihood="gaussian", variance=0.5, reduction="sum"
    )
    normal = torch.distributions.Normal(0.0, math.sqrt(0.5))
    expected = -(normal.log_prob(torch.tensor(1.0)) + normal.log_prob(torch.tensor(3.0))) * 2
    torch.testing.assert_close(loss(td)["loss_reconstruction"], expected)


def test_linearised_deterministic_and_content_options_reach_the_loss():
    enc = FixedPosterior(torch.full((4,), 3.0))  # huge noise unless the means are used
    x, g = torch.zeros(2, 4), torch.ones(2, 4)
    td = _window(x, g, torch.tensor([[0.5, 0.25]]).expand(2, 2))
    det = LinearisedVAELoss(enc, nn.Identity(), likelihood="gaussian", deterministic=True)
    assert det.deterministic is True
    assert det(td)["mse_intermediate"] == 0
    assert LinearisedVAELoss(enc, nn.Identity(), likelihood="gaussian").deterministic is False

    net = RandomFeatureNet(1, width=2)
    loss = LinearisedVAELoss(
        ImageIdentity(),
        Unflatten(),
        content_weight=0.5,
        content="features",
        feature_net=net,
        include_endpoints=True,
    )
    assert loss.recon.feature_net is net and loss.recon.content == "features"
    assert loss.recon.content_weight == 0.5
    start, goal = torch.rand(2, 1, 2, 2), torch.rand(2, 1, 2, 2)
    win = _window(start, goal, torch.tensor([[0.5, 0.5]]).expand(2, 2))
    win["intermediate"] = torch.rand(2, 2, 1, 2, 2)
    win["mask"] = torch.tensor([[True, False], [False, False]])
    out = loss(win)
    codes = torch.cat(
        [
            (start + 0.5 * (goal - start))[:, None].expand(2, 2, 1, 2, 2),
            start[:, None],
            goal[:, None],
        ],
        1,
    )
    targets = torch.cat([win["intermediate"], start[:, None], goal[:, None]], 1)
    dist = feature_distance(net, torch.sigmoid(codes), targets)  # [2, 4]
    w = torch.tensor([[1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 1.0, 1.0]])
    torch.testing.assert_close(
        out["loss_content"], 0.5 * 4 * (dist * w).sum() / w.sum(), rtol=1e-5, atol=1e-7
    )


def test_pair_distance_diagnostics_are_nan_without_a_pair_of_that_kind():
    from trl_staterep.objectives.action import _pair_distances

    d = torch.tensor([1.0, 3.0])
    none = _pair_distances(d, torch.zeros(2))
    assert none["distance_action"].isnan() and none["distance_no_action"] == 2.0
    both = _pair_distances(d, torch.ones(2))
    assert both["distance_no_action"].isnan() and both["distance_action"] == 2.0


def test_action_of_shape_batch_by_one_is_squeezed_on_its_last_axis():
    from trl_staterep.objectives.contrastive import ContrastiveLoss

    loss = ContrastiveLoss(nn.Identity(), margin=2.0)
    x1, x2 = torch.zeros(2, 3), torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    flat = loss(TensorDict({"image1": x1, "image2": x2, "action": torch.tensor([0, 1])}, [2]))
    col = loss(TensorDict({"image1": x1, "image2": x2, "action": torch.tensor([[0], [1]])}, [2]))
    torch.testing.assert_close(col["loss_contrastive"], flat["loss_contrastive"])
    torch.testing.assert_close(
        flat["loss_contrastive"], torch.tensor(0.5 * (0.5 * 1.0 + 0.5 * 2.0))
    )
    with pytest.raises(
        ValueError,
        match=r"^ContrastiveLoss: 'action' must have shape \[2\] \(or with a trailing 1\), got \[1, 2\]\.$",
    ):
        loss(TensorDict({"image1": x1, "image2": x2, "action": torch.tensor([[0, 1]])}, []))


# ----------------------------------------------------------------------------- second round (re-run survivors)
class NoSpecImage(nn.Module):
    """A flattening 'encoder' without an input spec: uint8 frames are still taken as images."""

    def forward(self, x):
        return x.flatten(1)


def test_uint8_frames_are_converted_with_the_spec_shape_or_without_a_spec():
    from trl_staterep.objectives.vae import VAELoss

    frames = (
        torch.tensor([[0, 255], [51, 102]], dtype=torch.uint8)
        .reshape(1, 2, 2, 1)
        .expand(2, 2, 2, 1)
    )
    as_float = frames.movedim(-1, -3).double() / 255
    expected = (
        F.binary_cross_entropy_with_logits(as_float, as_float, reduction="none")
        .sum((1, 2, 3))
        .mean()
    )
    for enc in (ImageIdentity(), NoSpecImage()):
        out = VAELoss(enc, Unflatten(), beta=0.0)(TensorDict({"pixels": frames}, [2]))
        torch.testing.assert_close(out["loss_reconstruction"].double(), expected)
    loss = VAELoss(ImageIdentity(), Unflatten(), beta=0.0)
    loss.set_keys(pixels="frame")
    with pytest.raises(
        ValueError,
        match=r"^VAELoss: image 'frame': expected \(C, H, W\) = \(1, 2, 2\), got \(1, 3, 3\) "
        r"from a torch\.uint8 tensor of shape \[2, 3, 3, 1\]$",
    ):
        loss(TensorDict({"frame": torch.zeros(2, 3, 3, 1, dtype=torch.uint8)}, [2]))


def test_range_check_boundaries_are_exact():
    from trl_staterep.objectives.vae import VAELoss

    loss = VAELoss(ImageIdentity(), Unflatten(), beta=0.0)
    # Exactly at the tolerance (float64, so the bound is the same double): accepted.
    at = torch.tensor([0.0 - 1e-6, 1.0 + 1e-6, 0.5, 0.5], dtype=torch.float64).reshape(1, 1, 2, 2)
    assert torch.isfinite(loss(TensorDict({"pixels": at}, [1]))["loss_reconstruction"])
    # hi == 1.5 is not taken for 0-255 data: no hint.
    with pytest.raises(ValueError, match=r"got values in \[0, 1\.5\]\.$"):
        loss(TensorDict({"pixels": torch.tensor([0.0, 1.5, 0.5, 0.5]).reshape(1, 1, 2, 2)}, [1]))


def test_action_shape_messages_keep_the_given_shape_and_squeeze_only_a_trailing_one():
    from trl_staterep.objectives.contrastive import ContrastiveLoss

    loss = ContrastiveLoss(nn.Identity(), margin=2.0)
    x1, x2 = torch.zeros(2, 3), torch.ones(2, 3)
    with pytest.raises(
        ValueError,
        match=r"'action' must have shape \[2\] \(or with a trailing 1\), got \[3, 1\]\.$",
    ):
        loss(TensorDict({"image1": x1, "image2": x2, "action": torch.zeros(3, 1)}, []))
    # Two batch dims: [2, 3, 1] is squeezed on its last axis to [2, 3].
    y1, y2 = torch.zeros(2, 3, 1, 2, 2), torch.full((2, 3, 1, 2, 2), 0.5)
    a = torch.tensor([[0, 1, 0], [1, 1, 0]])
    spec_loss = ContrastiveLoss(ImageIdentity(), margin=2.0)
    flat = spec_loss(TensorDict({"image1": y1, "image2": y2, "action": a}, [2, 3]))
    col = spec_loss(TensorDict({"image1": y1, "image2": y2, "action": a[..., None]}, [2, 3]))
    torch.testing.assert_close(col["loss_contrastive"], flat["loss_contrastive"])


def test_linearised_mask_with_one_valid_frame_divides_by_exactly_one():
    start, goal = torch.zeros(1, 2, dtype=torch.float64), torch.ones(1, 2, dtype=torch.float64)
    inter = torch.tensor([[[0.3, 0.9], [0.1, 0.2]]], dtype=torch.float64)
    progress = torch.tensor([[0.5, 0.25]], dtype=torch.float64)
    loss = LinearisedVAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian")
    masked = loss(
        TensorDict(
            {
                "start": start,
                "goal": goal,
                "intermediate": inter,
                "progress": progress,
                "mask": torch.tensor([[True, False]]),
            },
            [1],
        )
    )
    alone = loss(
        TensorDict(
            {
                "start": start,
                "goal": goal,
                "intermediate": inter[:, :1],
                "progress": progress[:, :1],
            },
            [1],
        )
    )
    assert masked["loss_reconstruction"].item() == alone["loss_reconstruction"].item()


def test_linearised_outputs_and_start_spec_check():
    loss = LinearisedVAELoss(ImageIdentity(), Unflatten(), beta=0.0)
    td = _window(torch.rand(2, 1, 2, 2), torch.rand(2, 1, 2, 2), torch.tensor([[0.5]]).expand(2, 1))
    out = loss(td)
    assert "loss_content" not in out.keys()  # content weight 0: no content term at all
    assert out["beta"] == 0.0 and out["beta"].shape == ()
    with pytest.raises(
        ValueError, match=r"^LinearisedVAELoss: 'start' must have shape \[batch, \.\.\., 1, 2, 2\]"
    ):
        loss(_unbatched(td, start=torch.rand(2, 1, 2, 3)))


def test_vae_base_reads_the_channel_count_from_the_first_spec_dim():
    from trl_staterep.objectives.vae import VAELoss

    class ThreeByFour(ImageIdentity):
        input_spec = {"kind": "image", "shape": [2, 3, 4], "value_range": [0.0, 1.0]}

    loss = VAELoss(ThreeByFour(), Unflatten(), content_weight=0.5, content="features")
    assert loss.recon.feature_net.stages[0].in_channels == 2


def test_a_one_element_tuple_is_a_key_and_a_mapping_needs_a_kind():
    from trl_staterep.objectives.vae import VAELoss

    loss = VAELoss(nn.Identity(), nn.Identity(), likelihood="gaussian", beta=0.0)
    loss.set_keys(pixels=("obs",))  # a NestedKey of one part
    assert loss.tensor_keys.pixels == ("obs",)
    with pytest.raises(
        ValueError,
        match=r"^beta schedule 'kind' must be one of \['constant', 'cyclic', 'linear'\], got None\.$",
    ):
        make_schedule({"start": 0.0, "end": 1.0}, "beta")


def test_a_schedule_cut_short_warns_and_one_that_never_starts_is_refused():
    import warnings

    from trl_staterep.objectives.schedules import LinearSchedule, check_fits_training

    with pytest.warns(
        UserWarning, match=r"beta ramps 0.0 -> 1.5 until epoch 10.*reaches only 1.35"
    ):
        check_fits_training(LinearSchedule(0.0, 1.5, steps=10), "beta", 10, "epoch")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_fits_training(LinearSchedule(0.0, 1.5, steps=9), "beta", 10, "epoch")  # ends at 1.5
        check_fits_training(LinearSchedule(0.0, 1.0, steps=2000), "beta", 2000)  # 0.9995: noise
        check_fits_training(LinearSchedule(1.0, 1.0, steps=5, delay=50), "beta", 10)  # constant
    with pytest.raises(ValueError, match="gamma waits 10 steps at 0.0 before its ramp"):
        check_fits_training(LinearSchedule(40.0, 100.0, 5, delay=10, before=0.0), "gamma", 10)


@pytest.mark.parametrize("dtype", [torch.uint8, torch.int64])
def test_linearised_progress_is_a_value_not_an_image(dtype):
    """An integer ``progress`` is refused as the float fraction it must be, never read as a frame."""
    from trl_staterep.modules import build_decoder, build_encoder

    cfg = {"family": "mlp", "latent_dim": 3, "input_dim": 8}
    loss = LinearisedVAELoss(build_encoder(cfg), build_decoder(cfg))
    td = TensorDict(
        {
            "start": torch.rand(2, 8),
            "goal": torch.rand(2, 8),
            "intermediate": torch.rand(2, 5, 8),
            "progress": torch.ones(2, 5, dtype=dtype),
        },
        [2],
    )
    with pytest.raises(
        TypeError,
        match=rf"^LinearisedVAELoss: 'progress' must be a float tensor in \[0\.0, 1\.0\], got dtype {dtype}\.$",
    ):
        loss(td)
