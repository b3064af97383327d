"""Latent interpolation and path decoding (trl_staterep.planning.interpolation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trl_staterep.modules.builder import build_decoder
from trl_staterep.planning.interpolation import decode_path, interpolate, interpolate_at, slerp


@pytest.mark.parametrize("method", ["lerp", "slerp"])
def test_interpolate_hits_both_endpoints(method):
    z0, z1 = torch.randn(3, 2, 6), torch.randn(3, 2, 6)
    path = interpolate(z0, z1, num=7, method=method)
    assert path.shape == (3, 2, 7, 6)
    # exactly, as the docstrings say (audit 22: they missed by a rounding, slerp at both
    # ends, lerp at the goal), in every floating dtype
    for dtype in (torch.float16, torch.float32, torch.float64):
        a, b = z0.to(dtype), z1.to(dtype)
        path = interpolate(a, b, num=7, method=method)
        assert torch.equal(path[..., 0, :], a) and torch.equal(path[..., -1, :], b)
        assert torch.equal(interpolate_at(a, b, 0.0, method), a)
        assert torch.equal(interpolate_at(a, b, 1.0, method), b)


def test_lerp_is_evenly_spaced():
    path = interpolate(torch.zeros(2), torch.tensor([4.0, -4.0]), num=5)
    assert torch.allclose(
        path, torch.tensor([[0.0, 0.0], [1.0, -1.0], [2.0, -2.0], [3.0, -3.0], [4.0, -4.0]])
    )


def test_slerp_preserves_norm_for_equal_norm_endpoints():
    z0 = torch.nn.functional.normalize(torch.randn(10, 8), dim=-1) * 3.0
    z1 = torch.nn.functional.normalize(torch.randn(10, 8), dim=-1) * 3.0
    path = interpolate(z0, z1, num=9, method="slerp")
    assert torch.allclose(path.norm(dim=-1), torch.full((10, 9), 3.0), atol=1e-4)
    # The midpoint of a quarter turn is at 45 degrees.
    mid = slerp(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]), 0.5)
    assert torch.allclose(mid, torch.tensor([math.sqrt(0.5), math.sqrt(0.5)]), atol=1e-6)
    # lerp does not preserve it.
    assert (interpolate(z0, z1, num=9).norm(dim=-1)[:, 4] < 3.0 - 1e-3).all()


def test_slerp_degenerate_pairs_are_finite_with_finite_gradients():
    z0 = torch.tensor([[1.0, 2.0], [1.0, 0.0], [0.0, 0.0]], requires_grad=True)
    z1 = torch.tensor([[2.0, 4.0], [-1.0, 0.0], [1.0, 1.0]])  # parallel, antipodal, from zero
    out = slerp(z0, z1, torch.tensor([0.3, 0.3, 0.3]))
    assert torch.isfinite(out).all()
    assert torch.allclose(out[0], z0[0] + 0.3 * (z1[0] - z0[0]))  # parallel: falls back to lerp
    out.sum().backward()
    assert torch.isfinite(z0.grad).all()


def test_interpolate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="num"):
        interpolate(torch.zeros(3), torch.ones(3), num=1)
    with pytest.raises(ValueError, match="method"):
        interpolate(torch.zeros(3), torch.ones(3), num=3, method="cubic")
    with pytest.raises(ValueError, match="same shape"):
        interpolate(torch.zeros(3), torch.ones(4), num=3)
    with pytest.raises(ValueError, match=r"z1 contains NaN or inf values \(shape \[4\]\)"):
        interpolate(torch.zeros(4), torch.tensor([0.0, float("nan"), 0.0, 0.0]), 3)
    with pytest.raises(ValueError, match="z0 contains NaN or inf"):
        decode_path(lambda z: z, torch.full((2, 4), float("inf")), torch.zeros(2, 4), 3)


def test_decode_path_returns_images_in_unit_range():
    dec = build_decoder({"family": "conv", "latent_dim": 4, "image_size": 32, "width": 4})
    frames = decode_path(dec, torch.zeros(2, 4), torch.ones(2, 4), num=5, method="slerp")
    assert frames.shape == (2, 5, 3, 32, 32)
    assert frames.min() >= 0 and frames.max() <= 1  # sigmoid of the logits
    with torch.no_grad():
        assert torch.allclose(frames[:, 0], torch.sigmoid(dec(torch.zeros(2, 4))), atol=1e-6)
    # Any callable works too.
    assert decode_path(lambda z: z * 2, torch.zeros(3), torch.ones(3), num=3).shape == (3, 3)


def test_slerp_of_short_vectors_normalises_by_their_true_norm():
    # Norms below 1 must not be floored at 1: a quarter turn of radius 0.1 keeps radius 0.1.
    mid = slerp(torch.tensor([0.1, 0.0]), torch.tensor([0.0, 0.1]), 0.5)
    assert torch.allclose(mid, 0.1 * torch.tensor([math.sqrt(0.5), math.sqrt(0.5)]), atol=1e-7)
    mid = slerp(torch.tensor([0.1, 0.0]), torch.tensor([0.0, 2.0]), 0.5)
    assert torch.allclose(mid, torch.tensor([0.1, 2.0]) * math.sqrt(0.5), atol=1e-6)


def test_slerp_of_parallel_pairs_is_finite_although_their_cosine_rounds_above_one():
    torch.manual_seed(0)
    z0 = torch.randn(2000, 5)
    z1 = 3.0 * z0
    raw = (z0 / z0.norm(dim=-1, keepdim=True) * (z1 / z1.norm(dim=-1, keepdim=True))).sum(-1)
    assert (raw > 1).any()  # float32 rounding: acos would be NaN without the clamp
    z0.requires_grad_(True)
    out = slerp(z0, z1, 0.3)
    assert torch.isfinite(out).all()
    assert torch.allclose(out, z0 + 0.3 * (z1 - z0), rtol=1e-4, atol=1e-5)
    out.sum().backward()
    assert torch.isfinite(z0.grad).all()


def test_slerp_from_a_zero_code_is_lerp():
    z0, z1 = torch.zeros(2, 3), torch.tensor([[1.0, 1.0, 0.0], [0.0, 2.0, 1.0]])
    for a, b in ((z0, z1), (z1, z0)):
        out = slerp(a, b, torch.tensor([0.3, 0.6]))
        assert torch.allclose(out, a + torch.tensor([[0.3], [0.6]]) * (b - a), atol=1e-7)


def test_float64_paths_stay_float64_exactly():
    z0 = torch.tensor([0.0, 1.0], dtype=torch.float64)
    z1 = torch.tensor([1.0, -2.0], dtype=torch.float64)
    out = interpolate_at(z0, z1, 0.1)  # a Python float coefficient
    assert out.dtype == torch.float64
    assert torch.equal(out, z0 + torch.tensor(0.1, dtype=torch.float64) * (z1 - z0))
    path = interpolate(z0, z1, num=4)
    t = torch.linspace(0.0, 1.0, 4, dtype=torch.float64)[:, None]
    assert torch.equal(path, z0 + t * (z1 - z0))


def test_interpolate_smallest_path_and_messages():
    path = interpolate(torch.zeros(3), torch.ones(3), num=2)  # the minimum: both ends
    assert torch.equal(path, torch.stack([torch.zeros(3), torch.ones(3)]))
    for bad in (2.5, True, "3"):
        with pytest.raises(ValueError, match=f"num must be an int >= 2 .*got {bad!r}"):
            interpolate(torch.zeros(3), torch.ones(3), num=bad)
    # Audit 19: a numpy count was refused with "num must be an int >= 2, got np.int64(3)".
    assert torch.equal(
        interpolate(torch.zeros(3), torch.ones(3), num=np.int64(3)),
        interpolate(torch.zeros(3), torch.ones(3), num=3),
    )
    with pytest.raises(ValueError, match=r"same latent size, got \[2, 3\] and \[2, 4\]"):
        interpolate_at(torch.zeros(2, 3), torch.ones(2, 4), 0.5)
    with pytest.raises(ValueError, match=r"same shape, got \[3\] and \[4\]"):
        interpolate(torch.zeros(3), torch.ones(4), num=3)


def test_decode_path_passes_the_method_on():
    e0, e1 = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])
    path = decode_path(lambda z: z, e0, e1, num=3, method="slerp")
    assert torch.allclose(path[1], torch.tensor([math.sqrt(0.5), math.sqrt(0.5)]), atol=1e-6)
    assert torch.allclose(decode_path(lambda z: z, e0, e1, num=3)[1], torch.tensor([0.5, 0.5]))


def test_paths_stay_on_the_codes_device():
    # The meta device stands in for a GPU: coefficients made on the CPU would not mix with it.
    z0, z1 = torch.zeros(2, 3, device="meta"), torch.ones(2, 3, device="meta")
    assert interpolate(z0, z1, num=4).device.type == "meta"
    assert interpolate(z0, z1, num=4, method="slerp").shape == (2, 4, 3)
    assert interpolate_at(z0, z1, [0.2, 0.5]).device.type == "meta"


def test_slerp_falls_back_to_lerp_for_antipodal_and_parallel_float32_pairs():
    # The cosine clamp leaves sin(omega) ~ 4.9e-4 in float32 at both ends; the documented
    # lerp fallback must fire there, not the ill-conditioned spherical formula.
    from trl_staterep.planning.interpolation import lerp, slerp

    z0 = torch.tensor([[3.0, 4.0, 0.0]])
    for z1 in (-z0, 2.0 * z0):
        t = torch.tensor([0.0, 0.25, 0.5, 1.0])
        expected = lerp(z0.expand(4, 3), z1.expand(4, 3), t)
        assert torch.equal(slerp(z0.expand(4, 3), z1.expand(4, 3), t), expected)
    assert torch.equal(slerp(z0, -z0, 0.5), torch.zeros(1, 3))


@pytest.mark.parametrize("method", ["lerp", "slerp"])
def test_integer_and_numpy_codes_interpolate_as_floats(method):
    # probe14: integer codes interpolated in integer arithmetic (the midpoint of 0 and 1 was
    # 0, silently), and numpy codes (the roadmap's) raised "'str' object has no attribute
    # 'type'".
    import numpy as np

    ref = interpolate(torch.zeros(2, 3), torch.ones(2, 3), num=3, method=method)
    ints = interpolate(
        torch.zeros(2, 3, dtype=torch.long), torch.ones(2, 3, dtype=torch.long), 3, method
    )
    assert ints.dtype == torch.float32 and torch.equal(ints, ref)
    assert torch.allclose(ints[:, 1], torch.full((2, 3), 0.5))
    half = interpolate_at(
        torch.zeros(3, dtype=torch.int32), torch.ones(3, dtype=torch.int32), 0.5, method
    )
    assert torch.equal(half, interpolate_at(torch.zeros(3), torch.ones(3), 0.5, method))
    arrays = interpolate(np.zeros((2, 3)), np.ones((2, 3)), 3, method)
    assert arrays.dtype == torch.float64 and torch.allclose(arrays, ref.double())
    with pytest.raises(TypeError, match=r"z0 must be a torch.Tensor or numpy array"):
        interpolate([0.0, 0.0], torch.ones(2), 3, method)


def test_decode_path_takes_float64_numpy_codes_as_a_roadmap_gives_them():
    # Session 17 audit: LatentSpaceRoadmap.centers are float64; the decoder raised a raw
    # "mat1 and mat2 must have the same dtype" from its first layer.
    import numpy as np

    dec = build_decoder({"family": "conv", "latent_dim": 8, "image_size": 32})
    z0, z1 = np.zeros(8), np.linspace(-1.0, 1.0, 8)
    got = decode_path(dec, z0, z1, num=3)
    want = decode_path(dec, torch.zeros(8), torch.linspace(-1.0, 1.0, 8), num=3)
    assert got.dtype == torch.float32 and got.shape == (3, 3, 32, 32)
    torch.testing.assert_close(got, want)


def test_integer_codes_interpolate_as_floats_and_half_precision_slerp_has_finite_gradients():
    """An audit: lerp on int codes cast t to int (0.5 -> 0) and returned z0; slerp's clamp
    rounded to 1 in float16, where acos's gradient is infinite (NaN gradients)."""
    from trl_staterep.planning.interpolation import lerp, slerp

    assert torch.equal(
        lerp(torch.tensor([0, 0]), torch.tensor([2, 4]), 0.5), torch.tensor([1.0, 2.0])
    )
    assert torch.allclose(
        slerp(torch.tensor([1, 0]), torch.tensor([0, 1]), 0.5),
        torch.tensor([0.7071, 0.7071]),
        atol=1e-4,
    )
    for dtype in (torch.float16, torch.bfloat16):
        for z1 in ([1.0, 2.0], [-1.0, -2.0], [0.0, 0.0]):  # identical, antipodal, zero
            z0 = torch.tensor([1.0, 2.0], dtype=dtype, requires_grad=True)
            out = slerp(z0, torch.tensor(z1, dtype=dtype), 0.3)
            out.sum().backward()
            assert out.dtype == dtype and torch.isfinite(z0.grad).all(), (dtype, z1)


@pytest.mark.parametrize("bad", ["z0", "z1", "t"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_interpolate_at_refuses_nan_and_inf(bad, value):
    """inf * 0 is NaN: an inf code or coefficient must be refused, not passed on as NaN codes."""
    args = {"z0": torch.zeros(2, 3), "z1": torch.ones(2, 3), "t": torch.tensor([0.0, 0.5])}
    args[bad] = args[bad].clone()
    args[bad].view(-1)[0] = value
    with pytest.raises(ValueError, match=rf"^interpolate_at: {bad} contains NaN or inf values\.$"):
        interpolate_at(args["z0"], args["z1"], args["t"])
    with pytest.raises(ValueError, match="t contains NaN"):
        interpolate_at(torch.zeros(3), torch.ones(3), float("nan"))
