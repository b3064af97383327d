"""Known answers for the mutants session 9's full mutation runs left alive (issue 17).

Objectives: the session-8 options -- ``VAELoss(free_bits=, recon_weighting=, recon_weight=)``,
``pixel_weights`` and ``ContrastiveLoss(batch_negatives=)`` -- against independent
references (``torch.distributions`` for the KL, ``scipy.ndimage.sobel`` for the edge
weights, hand-computed sums for the rest), and the loss builders and registry no test
reached. eval: roadmap.py (one-edge roadmaps, no executed plan, tensors that need grad, node
states as a row, the default seed) and linearised.py's ``push_count``. transforms: messages,
option wiring and key handling of ``LatentDistanceReward`` and ``EncoderTransform``. Each
test names the mutants it kills (``results/mutation.md``, "Session 9").
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from scipy import ndimage
from tensordict import TensorDict
from torch import nn

from tests.test_roadmap import _blobs
from trl_staterep.envs.box_stacking import STATES
from trl_staterep.eval import roadmap as roadmap_eval
from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives.contrastive import ContrastiveLoss
from trl_staterep.objectives.vae import VAELoss, pixel_weights
from trl_staterep.planning import LatentSpaceRoadmap
from trl_staterep.training import make_loss

_CFG = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 8}


class _ConstantDecoder(nn.Module):
    """Decodes every code ``[N, d]`` to the same image ``value`` (a known output)."""

    def __init__(self, value: float, shape=(3, 16, 16)):
        super().__init__()
        self.shape = shape
        self.value = nn.Parameter(torch.tensor(float(value)))

    def forward(self, z):
        return self.value.expand(z.shape[0], *self.shape)


def _posterior_loss(**kw) -> VAELoss:
    """A VAELoss that reads its posterior from the batch (keys ``loc``/``scale``)."""
    torch.manual_seed(0)
    decoder = kw.pop("decoder", None) or build_decoder(_CFG)
    scale = "scale" if kw.get("beta", 0.0) or kw.get("free_bits") else None
    stochastic = kw.pop("stochastic", scale is not None)  # a loc alone: a deterministic one
    loss = VAELoss(build_encoder({**_CFG, "stochastic": stochastic}), decoder, **kw)
    loss.set_keys(loc="loc", scale=scale)
    return loss


# --------------------------------------------------------------------------- free bits
def test_free_bits_per_dim_kl_matches_torch_distributions_over_a_batch():
    # Kills vae._kl_per_dim__mutmut_3 (scale**3), _6 (+ log var), _10 (loc**3): the
    # earlier test used loc in {0, 1} and scale 1, where those powers and the log's sign
    # change nothing. Two rows: forward__mutmut_54 (sum over every element, not per sample).
    loc = torch.tensor([[2.0, 0.0, 0.5, -1.0], [0.0, 0.0, 0.0, 0.0]])
    scale = torch.tensor([[0.5, 2.0, 1.0, 0.3], [1.0, 1.0, 1.0, 1.0]])
    free_bits, beta = 0.2, 0.5
    loss = _posterior_loss(beta=beta, free_bits=free_bits)
    td = TensorDict({"pixels": torch.rand(2, 3, 16, 16), "loc": loc, "scale": scale}, [2])
    out = loss(td)
    per_dim = torch.distributions.kl_divergence(
        torch.distributions.Normal(loc.double(), scale.double()),
        torch.distributions.Normal(0.0, 1.0),
    )
    expect = beta * per_dim.clamp_min(free_bits).sum(-1).mean()
    assert out["loss_kl"].item() == pytest.approx(float(expect), rel=1e-6)
    # The diagnostic is the plain KL (no floor), averaged over the rows.
    assert out["kl"].item() == pytest.approx(float(per_dim.sum(-1).mean()), rel=1e-6)


def test_free_bits_with_two_batch_dims_is_the_flat_batch_loss():
    # Kills vae.forward__mutmut_56 (sum(+1): over the second batch dim instead of the latent
    # dims) and _weighted_nll__mutmut_29 (sum((-3, +2, -1)): a repeated dim with two batch dims).
    g = torch.Generator().manual_seed(4)
    pixels = torch.rand(2, 3, 3, 16, 16, generator=g)
    loc = torch.randn(2, 3, 4, generator=g)
    scale = 0.2 + torch.rand(2, 3, 4, generator=g)
    kw = dict(
        beta=0.3, free_bits=0.4, recon_weighting="edges", recon_weight=0.5, deterministic=True
    )
    nested = _posterior_loss(**kw)(
        TensorDict({"pixels": pixels, "loc": loc, "scale": scale}, [2, 3])
    )
    flat = _posterior_loss(**kw)(
        TensorDict(
            {
                "pixels": pixels.reshape(6, 3, 16, 16),
                "loc": loc.reshape(6, 4),
                "scale": scale.reshape(6, 4),
            },
            [6],
        )
    )
    for key in ("loss_kl", "loss_weighted_reconstruction", "loss_reconstruction"):
        assert torch.allclose(nested[key], flat[key], rtol=1e-5), key


def test_free_bits_with_a_deterministic_encoder_leave_the_kl_at_zero():
    # Kills vae.forward__mutmut_42 (`or` for `and`: the floor applied without a scale).
    loss = _posterior_loss(beta=0.0, free_bits=0.5, stochastic=False)
    loss.set_keys(loc="loc", scale=None)
    out = loss(TensorDict({"pixels": torch.rand(3, 3, 16, 16), "loc": torch.randn(3, 4)}, [3]))
    assert out["loss_kl"].item() == 0.0


@pytest.mark.parametrize("bad", [True, "0.5", None])
def test_free_bits_and_recon_weight_must_be_numbers(bad):
    # Kills VAELoss.__init____mutmut_10 (`and` for `or`: True accepted, a string reaching
    # math.isfinite as a TypeError).
    for name in ("free_bits", "recon_weight"):
        with pytest.raises(ValueError, match=f"VAELoss: {name} must be a finite number >= 0"):
            VAELoss(build_encoder(_CFG), build_decoder(_CFG), **{name: bad})


# --------------------------------------------------------------------------- weighted term
def _foreground_frames():
    # Four frames, the first with a white 4 x 4 square the others lack: the foreground is
    # that square of frame 0 (3 channels x 16 pixels), nothing else.
    pixels = torch.zeros(4, 3, 16, 16)
    pixels[0, :, 2:6, 2:6] = 1.0
    return pixels


def test_gaussian_weighted_reconstruction_known_answer():
    # Kills vae._weighted_nll__mutmut_13-_19 (the Gaussian NLL branch had no test) and
    # forward__mutmut_59 (`recon_weight > 1`: a weight of 1 dropped the term).
    # Decoder output 0.5 everywhere, variance 0.25: each element's NLL term is
    # 0.5 * 0.5**2 / 0.25 = 0.5 (x is 0 or 1). Foreground: 48 elements of frame 0 -> 24;
    # mean over the 4 frames 6, weight 1.
    loss = _posterior_loss(
        beta=0.0,
        likelihood="gaussian",
        variance=0.25,
        deterministic=True,
        recon_weighting="foreground",
        recon_weight=1.0,
        decoder=_ConstantDecoder(0.5),
    )
    out = loss(TensorDict({"pixels": _foreground_frames(), "loc": torch.zeros(4, 4)}, [4]))
    assert out["loss_weighted_reconstruction"].item() == pytest.approx(6.0, rel=1e-6)
    # Bernoulli likelihood, the same frames: BCE of logit 0 is log 2 per element.
    loss = _posterior_loss(
        beta=0.0,
        likelihood="bernoulli",
        deterministic=True,
        recon_weighting="foreground",
        recon_weight=2.0,
        decoder=_ConstantDecoder(0.0),
    )
    out = loss(TensorDict({"pixels": _foreground_frames(), "loc": torch.zeros(4, 4)}, [4]))
    expect = 2.0 * 48 * np.log(2.0) / 4
    assert out["loss_weighted_reconstruction"].item() == pytest.approx(expect, rel=1e-6)


def test_recon_weight_defaults_to_zero_and_needs_a_weighting():
    # Kills VAELoss.__init____mutmut_2 (default recon_weight 1) and _25 (`or True`: a
    # weight without a weighting kept, and the "none" mask of ones added as a term).
    enc, dec = build_encoder(_CFG), build_decoder(_CFG)
    batch = TensorDict({"pixels": torch.rand(2, 3, 16, 16)}, [2])
    only_kind = VAELoss(enc, dec, beta=0.5, recon_weighting="edges")
    assert only_kind.recon_weight == 0.0
    assert "loss_weighted_reconstruction" not in only_kind(batch).keys()
    only_weight = VAELoss(enc, dec, beta=0.5, recon_weight=2.0)
    assert only_weight.recon_weight == 0.0
    assert "loss_weighted_reconstruction" not in only_weight(batch).keys()


def test_weighted_reconstruction_on_vectors_names_the_shape():
    # Kills vae._weighted_nll__mutmut_3, _4 (the message, and the shape in it).
    loss = VAELoss(
        nn.Linear(6, 4),
        nn.Linear(4, 6),
        beta=0.0,
        likelihood="gaussian",
        recon_weighting="foreground",
        recon_weight=1.0,
    )
    with pytest.raises(
        ValueError,
        match=r"recon_weighting='foreground' needs images \[\*batch, C, H, W\], got \[5, 6\]",
    ):
        loss(TensorDict({"pixels": torch.rand(5, 6)}, [5]))


def test_make_loss_reads_the_frame_key():
    # Kills vae._build_vae__mutmut_7 (set_keys(pixels=None): the frame key ignored).
    loss = make_loss(
        {"loss": "vae", "beta": 0.1}, build_encoder(_CFG), build_decoder(_CFG), frame_key="frames"
    )
    assert loss.tensor_keys.pixels == "frames"


# --------------------------------------------------------------------------- pixel_weights
def _sobel_reference(x: np.ndarray) -> np.ndarray:
    """Edge weights of ``[N, C, H, W]`` images with scipy: replicate ("nearest") borders."""
    out = np.empty_like(x)
    for n in range(x.shape[0]):
        mag = np.stack(
            [
                np.hypot(
                    ndimage.sobel(x[n, c], axis=1, mode="nearest"),
                    ndimage.sobel(x[n, c], axis=0, mode="nearest"),
                )
                for c in range(x.shape[1])
            ]
        ).max(0)
        out[n] = mag / max(mag.max(), 1e-12)
    return out


def test_edge_weights_match_scipy_sobel_per_image():
    # Kills pixel_weights__mutmut_57 (zero padding: edges at the border of a bright image),
    # _81 (no transpose: gy = gx), _94 (max over the width, not the channels), _100, _102
    # (one maximum for the whole batch), _105, _106 (a maximum per row / per column) and
    # _109 (clamp_min(1.000000000001): a low-contrast image is not scaled up to a maximum of 1).
    g = torch.Generator().manual_seed(0)
    x = torch.rand(3, 3, 9, 7, generator=g)
    x[1] = 0.02 * x[1]  # low contrast: Sobel magnitudes far below 1
    x[2, :, :, :] = 0.75
    x[2, 1, :4, :] = 0.25  # one horizontal edge in one channel only, on a bright image
    w = pixel_weights(x, "edges")
    ref = _sobel_reference(x.double().numpy())
    assert w.shape == x.shape and w.dtype == torch.float32
    np.testing.assert_allclose(w.numpy(), ref, atol=1e-5)
    assert float(w[1].amax()) == pytest.approx(1.0)
    # The bright image's border is flat: no edge there, and none in the far half.
    assert w[2, :, -1, :].eq(0).all() and w[2, :, 6:, :].eq(0).all()


def test_edge_and_foreground_weights_of_float64_images_are_float64():
    # Kills pixel_weights__mutmut_47 (the Sobel kernel left float32: conv2d refuses
    # float64 images) and _25 (.to(None): the foreground mask left boolean).
    x = torch.rand(2, 3, 6, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    edges = pixel_weights(x, "edges")
    assert edges.dtype == torch.float64
    np.testing.assert_allclose(edges.numpy(), _sobel_reference(x.numpy()), atol=1e-12)
    assert pixel_weights(x, "foreground").dtype == torch.float64
    assert pixel_weights(x.float(), "foreground").dtype == torch.float32


def test_foreground_is_the_difference_from_a_grey_median_strictly_above_the_threshold():
    # Kills pixel_weights__mutmut_30 (flat + background: with a non-zero background every
    # pixel exceeds the threshold) and _34 (>=: a difference of exactly the threshold counts).
    x = torch.full((3, 3, 4, 4), 0.5)
    x[0, 0, 0, 0] = 0.75  # exactly 0.25 above the median: not foreground at threshold 0.25
    x[0, 2, 1, 1] = 0.875  # 0.375 above, in one channel: foreground in every channel
    w = pixel_weights(x, "foreground", threshold=0.25)
    expect = torch.zeros(3, 3, 4, 4)
    expect[0, :, 1, 1] = 1.0
    assert torch.equal(w, expect)


def test_pixel_weights_none_single_images_and_the_shape_message():
    # Kills pixel_weights__mutmut_11 (ones_like(None)), _5, _6 (a single [C, H, W] image
    # refused) and _7, _8 (the message, and the shape in it).
    x = torch.rand(2, 3, 5, 5, generator=torch.Generator().manual_seed(2))
    assert torch.equal(pixel_weights(x, "none"), torch.ones_like(x))
    single = pixel_weights(x[0], "edges")
    assert single.shape == (3, 5, 5)
    assert torch.equal(single, pixel_weights(x[:1], "edges")[0])
    assert torch.equal(pixel_weights(x[0], "foreground"), torch.zeros(3, 5, 5))
    with pytest.raises(ValueError, match=r"expected images \[\*batch, C, H, W\], got \[8, 8\]"):
        pixel_weights(torch.zeros(8, 8), "edges")


# --------------------------------------------------------------------------- batch negatives
def _pairs(z1, z2, action):
    return TensorDict(
        {
            "image1": torch.tensor(z1, dtype=torch.float32),
            "image2": torch.tensor(z2, dtype=torch.float32),
            "action": torch.tensor(action),
        },
        [len(action)],
    )


def test_rolled_pairs_use_the_squared_euclidean_distance():
    # Kills contrastive.forward__mutmut_111 (the rolled distance left at latent_distance's
    # default, L1). Rolled: row 0 meets (0, 0) (squared distance 0, term 0.5), row 1 meets
    # (0.3, 0.4): squared distance 0.25 -> max(0, 0.5 - 0.25) = 0.25 (its L1 distance 0.7
    # would give 0). Similar terms: 1/2 * 0.25 and 0. Weight 1: (0.125 + 0.25, 0 + 0.125).
    td = _pairs([[0.0, 0.0], [0.0, 0.0]], [[0.3, 0.4], [0.0, 0.0]], [0, 0])
    out = ContrastiveLoss(nn.Identity(), batch_negatives=1.0)(td)
    assert out["loss_contrastive"].item() == pytest.approx(0.25)
    assert out["distance_batch_negative"].item() == pytest.approx(0.25)  # mean of 0 and 0.5


def test_batch_negatives_need_two_rows_whatever_the_code_size():
    # Kills contrastive.forward__mutmut_89 (shape[+2]: the code size read as the row
    # count), _90 (shape[-3]: always 2) and _91 (>= 1: a single row meets itself).
    one_row = _pairs([[0.0, 0.0]], [[0.0, 0.0]], [0])
    base = ContrastiveLoss(nn.Identity())(one_row)
    out = ContrastiveLoss(nn.Identity(), batch_negatives=1.0)(one_row)
    # one pair: no rolled term; its entry (out_keys lists it) is NaN, like an absent pair type
    assert torch.isnan(out["distance_batch_negative"])
    assert torch.equal(out["loss_contrastive"], base["loss_contrastive"])
    # Two rows of 1-D codes: the rolled term applies (row 0 meets 0.0: 0.5; row 1 meets
    # 1.0: 0), added to the similar terms 0.5 and 0: (0.75 + 0) / 2.
    two_rows = _pairs([[0.0], [0.0]], [[1.0], [0.0]], [0, 0])
    out = ContrastiveLoss(nn.Identity(), batch_negatives=1.0)(two_rows)
    assert out["loss_contrastive"].item() == pytest.approx(0.375)
    assert "distance_batch_negative" in out.keys()


def test_make_loss_contrastive_keeps_the_encoder_and_the_default_margin():
    # Kills contrastive._build_contrastive__mutmut_3 (encoder None) and _10
    # (options.pop("margin") without a default: a config without a margin raised KeyError).
    enc = build_encoder({"family": "siamese", "latent_dim": 12, "image_size": 32})
    loss = make_loss({"loss": "contrastive", "form": "hadsell"}, enc, None)
    assert loss.encoder is enc and loss.margin == 1.0 and loss.normalize


# --------------------------------------------------------------------------- loss builders
def test_vae_a_builder_takes_a_number_or_the_auto_margin_of_its_distance():
    # Kills action._build_vae_a's mutants (no test reached it: make_loss's tests use the
    # other families): the margin's default and "auto", the distance the estimate is asked
    # for (default "l1"), the messages, float(margin) and the options passed on.
    from trl_staterep.objectives.action import ActionContrastiveLoss, _build_vae_a
    from trl_staterep.objectives.registry import LossRequest

    enc, dec = build_encoder(_CFG), build_decoder(_CFG)
    asked = []

    def estimate(distance):
        asked.append(distance)
        return {"l1": 0.25, "l2": 0.75}[distance]

    def build(options, auto=estimate):
        return _build_vae_a(LossRequest(enc, dec, dict(options), auto_margin=auto))

    given = build({"margin": 2, "distance": "l2", "on": "sample", "gamma": 0.5})
    assert isinstance(given, ActionContrastiveLoss) and given.encoder is enc
    assert given.decoder is dec
    assert (given.margin, given.distance, given.on) == (2.0, "l2", "sample")
    assert isinstance(given.margin, float) and asked == []
    assert build({}).margin == 0.25 and asked == ["l1"]
    assert build({"margin": "auto", "distance": "l2"}).margin == 0.75 and asked == ["l1", "l2"]
    with pytest.raises(
        ValueError, match=r"^model\.margin must be a number or 'auto', got 'big'\.$"
    ):
        build({"margin": "big"})
    for margin in (None, "auto"):
        with pytest.raises(
            ValueError,
            match=r"^vae_a: margin='auto' needs make_loss's reference-encoder estimate\.$",
        ):
            build({"margin": margin} if margin else {}, auto=None)


def test_linearised_builder_passes_the_encoder_decoder_and_options():
    # Kills linearised._build_linearised's mutants (encoder/decoder/options dropped).
    from trl_staterep.objectives.linearised import LinearisedVAELoss, _build_linearised
    from trl_staterep.objectives.registry import LossRequest

    enc, dec = build_encoder(_CFG), build_decoder(_CFG)
    loss = _build_linearised(
        LossRequest(enc, dec, {"method": "slerp", "include_endpoints": True, "beta": 0.5})
    )
    assert isinstance(loss, LinearisedVAELoss) and loss.encoder is enc and loss.decoder is dec
    assert (loss.method, loss.include_endpoints, loss.beta) == ("slerp", True, 0.5)


def test_loss_family_names_must_be_non_empty_strings():
    # Kills registry.register_loss_family__mutmut_2 (`and`: an empty name accepted) and _5
    # (the message).
    from trl_staterep.objectives.registry import loss_family_names, register_loss_family

    for bad in ("", 3):
        with pytest.raises(
            ValueError, match=rf"^loss family name must be a non-empty string, got {bad!r}\.$"
        ):
            register_loss_family(bad, build=lambda req: None, options=(), data="frames")
    assert "" not in loss_family_names()


# --------------------------------------------------------------------------- eval/roadmap.py
_S0, _S1 = STATES.index((3, 1, 0)), STATES.index((2, 1, 1))  # one move apart


def _two_blobs(pairs):
    # Two clusters of 6 codes around (0, 0) and (5, 0); their node states s0 and s1.
    lsr = LatentSpaceRoadmap.build(
        _blobs([(0, 0), (5, 0)]), np.asarray(pairs, np.int64).reshape(-1, 2)
    )
    ns = np.empty(2, np.int64)
    ns[int(lsr.nearest_nodes((0, 0))[0])] = _S0
    ns[int(lsr.nearest_nodes((5, 0))[0])] = _S1
    return lsr, ns


def test_edge_correctness_of_a_single_edge_and_nan_without_edges_quietly():
    # Kills edge_correctness__mutmut_21 (`== 1`: a one-edge roadmap read as edgeless) and
    # _19 (shape[1]: the no-edge short cut never taken, NaN from a mean of nothing with a
    # RuntimeWarning).
    one, ns = _two_blobs([(0, 6)])
    assert one.n_edges == 1 and roadmap_eval.edge_correctness(one, ns) == 1.0
    assert roadmap_eval.edge_correctness(one, ns[::-1].copy()) == 1.0
    none, ns = _two_blobs([])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert none.n_edges == 0 and math.isnan(roadmap_eval.edge_correctness(none, ns))


def test_node_states_given_as_a_row_are_flattened():
    # Kills _node_state__mutmut_3 (reshape(None): a [1, K] row kept, then refused as one state).
    lsr, ns = _two_blobs([(0, 6)])
    assert roadmap_eval.edge_correctness(lsr, ns.reshape(1, 2)) == 1.0


def test_no_executed_plan_gives_zero_shares():
    # Kills roadmap_path_scores__mutmut_152 (`or True`: 0 / 0 with no executed plan) and
    # _156 (1.0 instead of 0.0 then). Two blobs without an edge, one pair between them.
    lsr, ns = _two_blobs([])
    seed = next(
        s for s in range(100) if roadmap_eval.sample_start_goal_pairs(2, 1, s).tolist() == [[0, 1]]
    )
    hz = np.array([[0.0, 0.0], [5.0, 0.0]])
    out = roadmap_eval.roadmap_path_scores(lsr, ns, hz, [STATES[_S0], STATES[_S1]], 1, seed)
    assert out["no_path_pct"] == 100.0 and out["exec_any_pct"] == 0.0
    assert out["no_legal_move_pct"] == 0.0 and out["plans_with_no_legal_move_pct"] == 0.0


def test_path_scores_read_encodings_that_need_grad():
    # Kills roadmap_path_scores__mutmut_15 (the torch branch skipped: np.asarray refuses a
    # tensor that requires grad).
    lsr, ns = _two_blobs([(0, 6)])
    hz = np.array([[0.0, 0.0], [5.0, 0.0]])
    states = [STATES[_S0], STATES[_S1]]
    want = roadmap_eval.roadmap_path_scores(lsr, ns, hz, states, 8, 0, False)
    got = roadmap_eval.roadmap_path_scores(
        lsr, ns, torch.tensor(hz, requires_grad=True), states, 8, 0, False
    )
    assert got == want and want["paths_all_pct"] == 100.0


def test_roadmap_metrics_default_seed_is_0(monkeypatch):
    # Kills roadmap_metrics__mutmut_2 (default seed 1).
    seen = []
    real = roadmap_eval.roadmap_path_scores

    def spy(*args, **kwargs):
        seen.append(args[5] if len(args) > 5 else kwargs["seed"])
        return real(*args, **kwargs)

    monkeypatch.setattr(roadmap_eval, "roadmap_path_scores", spy)
    lsr, ns = _two_blobs([(0, 6)])
    states = np.repeat([_S0, _S1], 6)
    states[lsr.labels == int(lsr.nearest_nodes((5, 0))[0])] = _S1
    states[lsr.labels == int(lsr.nearest_nodes((0, 0))[0])] = _S0
    roadmap_eval.roadmap_metrics(lsr, states, lsr.encodings, states, n_pairs=4, execute=False)
    assert seen == [0]


def test_register_loss_family_stores_every_field():
    # Kills registry.register_loss_family__mutmut_16 (name None), _21 and _27 (schema
    # dropped) and _26 (needs_decoder dropped: the schema shifted into its place). The
    # built-in families register at import, before a mutant is switched on, so only a
    # family registered inside a test reaches these lines.
    from trl_staterep.configs import ContrastiveModel
    from trl_staterep.objectives.registry import (
        loss_family,
        register_loss_family,
        unregister_loss_family,
    )

    def build(req):
        return nn.Identity()

    fam = register_loss_family(
        "s9_probe",
        build,
        options=["a", "b"],
        data="windows",
        needs_decoder=False,
        schema="trl_staterep.configs:ContrastiveModel",
    )
    try:
        assert loss_family("s9_probe") is fam
        assert (fam.name, fam.build, fam.options, fam.data, fam.needs_decoder) == (
            "s9_probe",
            build,
            ("a", "b"),
            "windows",
            False,
        )
        assert fam.schema == "trl_staterep.configs:ContrastiveModel"
        assert fam.schema_class() is ContrastiveModel
    finally:
        unregister_loss_family("s9_probe")


# --------------------------------------------------------------------------- transforms
def _vector_env(reward_dtype=torch.float32):
    """A torchrl env with a 2-D vector ``obs``, a goal two levels down at ("outer", "inner",
    "goal") and a reward of ``reward_dtype``. No renderer, no gymnasium."""
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import EnvBase

    class VectorEnv(EnvBase):
        def __init__(self):
            super().__init__(batch_size=[])
            self.observation_spec = Composite(
                obs=Unbounded(shape=(2,)),
                outer=Composite(inner=Composite(goal=Unbounded(shape=(2,)))),
            )
            self.action_spec = Unbounded(shape=(2,))
            self.reward_spec = Unbounded(shape=(1,), dtype=reward_dtype)

        def _obs(self):
            goal = TensorDict(goal=torch.ones(2), batch_size=[])
            outer = TensorDict(inner=goal, batch_size=[])
            return TensorDict(obs=self.x.clone(), outer=outer, batch_size=[])

        def _reset(self, tensordict):
            self.x = torch.zeros(2)
            return self._obs()

        def _step(self, tensordict):
            self.x = self.x + tensordict["action"]
            out = self._obs()
            out.set("reward", torch.zeros(1, dtype=reward_dtype))
            out.set("done", torch.zeros(1, dtype=torch.bool))
            out.set("terminated", torch.zeros(1, dtype=torch.bool))
            return out

        def _set_seed(self, seed):
            return seed

    return VectorEnv()


def _reward(**kw):
    from trl_staterep.transforms.latent_reward import LatentDistanceReward

    kw.setdefault("in_key", "obs")
    kw.setdefault("goal_key", ("outer", "inner", "goal"))
    return LatentDistanceReward(nn.Identity(), input_kind="vector", **kw)


def test_latent_reward_constructor_messages():
    # Kills latent_reward.__init____mutmut_13 (replace_reward message), _check_fixed_goal
    # __mutmut_4 (both goals), _12, _13 (the goal's type), _23 (`and`: an int or a 0-d goal
    # latent accepted) and _34 (" with latent_dim=None" when the dimension is unknown).
    with pytest.raises(
        TypeError, match=r"^LatentDistanceReward: replace_reward must be a bool, got 'yes'$"
    ):
        _reward(replace_reward="yes")
    with pytest.raises(
        ValueError, match=r"^LatentDistanceReward: give goal= or goal_latent=, not both$"
    ):
        _reward(goal=torch.zeros(2), goal_latent=torch.zeros(2))
    with pytest.raises(
        TypeError,
        match=r"^LatentDistanceReward: goal_latent must be a torch\.Tensor or numpy array, got list$",
    ):
        _reward(goal_latent=[0.0, 1.0])
    for bad, shown in (
        (torch.tensor([1, 2]), "torch.int64 of shape [2]"),
        (torch.tensor(1.0), "torch.float32 of shape []"),
    ):
        with pytest.raises(ValueError) as err:
            _reward(goal_latent=bad)
        assert err.value.args[0] == (
            f"LatentDistanceReward: goal_latent must be a float tensor [*batch, latent_dim], got {shown}"
        )


def test_latent_reward_spec_hooks_need_a_parent():
    # Kills latent_reward._parent_observation_spec__mutmut_3 (the message).
    from torchrl.data import Composite

    with pytest.raises(RuntimeError, match=r"^LatentDistanceReward: specs need a parent env$"):
        _reward().transform_observation_spec(Composite())


def test_latent_reward_goal_key_naming_a_nested_sub_spec_is_refused():
    # Kills latent_reward._new_specs__mutmut_20, _21 (keys(None) / keys(False): only the top
    # level searched, so a sub-spec two levels down passed as "no goal from the env").
    from torchrl.envs import TransformedEnv

    env = TransformedEnv(_vector_env(), _reward(goal_key=("outer", "inner")))
    with pytest.raises(KeyError) as err:
        env.observation_spec  # noqa: B018
    assert err.value.args[0] == (
        "LatentDistanceReward: goal_key ('outer', 'inner') names a sub-spec of the env's "
        "observation spec, not an observation (leaf keys: [\"('outer', 'inner', 'goal')\", 'obs'])"
    )


def test_latent_reward_keeps_the_env_reward_dtype():
    # Kills latent_reward._new_specs__mutmut_50, _53 (the reward spec's dtype dropped:
    # float32 for a float64 reward).
    from torchrl.envs import TransformedEnv, check_env_specs

    env = TransformedEnv(_vector_env(torch.float64), _reward(replace_reward=False))
    assert env.observation_spec["latent_reward"].dtype == torch.float64
    assert env.observation_spec["latent_distance"].dtype == torch.float32
    check_env_specs(env)


def test_encoder_transform_out_keys_message_and_latent_dim_check():
    # Kills encoder.EncoderTransform.__init____mutmut_20 (the out_keys message) and _57, _61
    # (latent_dim not passed on: a wrong size no longer refused, the spec no longer from it).
    from torchrl.data import Composite, Unbounded

    from trl_staterep.transforms.encoder import EncoderTransform

    with pytest.raises(
        ValueError, match=r"^EncoderTransform: out_keys must be distinct, got \['z', 'z'\]$"
    ):
        EncoderTransform(
            nn.Identity(), in_keys=["a", "b"], out_keys=["z", "z"], input_kind="vector"
        )
    t = EncoderTransform(nn.Identity(), in_keys=["obs"], input_kind="vector", latent_dim=3)
    spec = t.transform_observation_spec(Composite(obs=Unbounded(shape=(2,))))
    assert spec["latent"].shape == (3,)
    with pytest.raises(
        ValueError,
        match=r"^EncoderTransform: the encoder returned latents of size 2, but latent_dim is 3$",
    ):
        t(TensorDict(obs=torch.zeros(1, 2), batch_size=[1]))


def test_encoder_transform_spec_of_an_encoder_without_latent_dim_and_the_key_in_messages():
    # Kills encoder.transform_observation_spec__mutmut_25 (latent_spec given no encoder: the
    # dummy forward that finds the size has nothing to run) and _27 (the key left out of the
    # shape message).
    from torchrl.data import Composite, Unbounded

    from trl_staterep.transforms.encoder import EncoderTransform

    torch.manual_seed(0)
    t = EncoderTransform(nn.Linear(2, 5), in_keys=["obs"], input_kind="vector")
    spec = t.transform_observation_spec(Composite(obs=Unbounded(shape=(4, 2))))
    assert spec["latent"].shape == (4, 5) and spec["latent"].dtype == torch.float32

    class Vec2(nn.Module):
        latent_dim = 2
        input_spec = {"kind": "vector", "shape": [2]}

        def forward(self, x):
            return x

    t = EncoderTransform(Vec2(), in_keys=["obs"])
    with pytest.raises(ValueError) as err:
        t.transform_observation_spec(Composite(obs=Unbounded(shape=(3,))))
    assert err.value.args[0] == (
        "EncoderTransform: the encoder expects vector input (D,) = (2,) (its input_spec), "
        "but 'obs' has (D,) = (3,) (a torch.float32 tensor/spec of shape [3])"
    )


def test_encoder_transform_frozen_on_cpu_takes_the_inference_layout_for_device_cpu_too():
    # Kills EncoderTransform.__init____mutmut_40 (`!=`: device="cpu" skipped the encoder's
    # inference_memory_format).
    from trl_staterep.transforms.encoder import EncoderTransform

    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 16, "width": 8})
    fmt = enc.inference_memory_format
    assert fmt == torch.channels_last  # the conv trunk's declared layout

    def layout(t):
        w = next(p for p in t.encoder.parameters() if p.ndim == 4)
        return w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous()

    assert layout(EncoderTransform(enc)) and layout(EncoderTransform(enc, device="cpu"))


def test_encoder_transform_missing_keys_skip_only_themselves():
    # Kills encoder._encode_td__mutmut_29 (`break`: a missing first key stopped the others)
    # and forward__mutmut_17 (strict under "next": a key found at the root but missing
    # under "next" raised).
    from trl_staterep.transforms.encoder import EncoderTransform

    t = EncoderTransform(
        nn.Identity(), in_keys=["a", "b"], out_keys=["za", "zb"], input_kind="vector"
    )
    t.set_missing_tolerance(True)
    out = t(TensorDict(b=torch.ones(1, 2), batch_size=[1]))
    assert "zb" in out.keys() and "za" not in out.keys()
    t.set_missing_tolerance(False)
    td = TensorDict(
        a=torch.ones(1, 2),
        b=torch.ones(1, 2),
        next=TensorDict(a=torch.zeros(1, 2), batch_size=[1]),
        batch_size=[1],
    )
    out = t(td)
    assert torch.equal(out["zb"], torch.ones(1, 2)) and torch.equal(
        out["next", "za"], torch.zeros(1, 2)
    )


def test_trainable_transform_in_a_worker_process_message(monkeypatch):
    # Kills encoder.set_container__mutmut_5 (the message; the multi-process test that
    # reaches it is left out of the mutation run, its workers invisible to mutmut).
    from torchrl.envs import TransformedEnv

    from trl_staterep.transforms import encoder as encoder_mod

    monkeypatch.setattr(encoder_mod, "_in_worker_process", lambda: True)
    with pytest.raises(
        RuntimeError,
        match=r"^EncoderTransform\(trainable=True\) is attached to an env in a worker process "
        r"\(a ParallelEnv or multi-process collector worker\): it would encode with a copy",
    ):
        TransformedEnv(
            _vector_env(),
            encoder_mod.EncoderTransform(
                nn.Identity(), in_keys=["obs"], input_kind="vector", trainable=True
            ),
        )


def test_a_trainable_transform_encodes_with_the_encoder_it_holds_now():
    # Kills encoder._EncoderCaller._bind__mutmut_1 (`is`: never rebinds) and _2 (rebinds to
    # None): replacing transform.encoder (e.g. with a fine-tuned copy) reaches the encoding.
    from trl_staterep.transforms.encoder import EncoderTransform

    t = EncoderTransform(nn.Identity(), in_keys=["obs"], input_kind="vector", trainable=True)
    td = TensorDict(obs=torch.tensor([[1.0, 2.0]]), batch_size=[1])
    assert torch.equal(t(td.clone())["latent"], torch.tensor([[1.0, 2.0]]))
    double = nn.Linear(2, 2, bias=False)
    with torch.no_grad():
        double.weight.copy_(2 * torch.eye(2))
    t.encoder = double
    assert torch.equal(t(td.clone())["latent"].detach(), torch.tensor([[2.0, 4.0]]))


# --------------------------------------------------------------------------- eval/linearised.py
def test_push_count_edges_one_state_exact_tolerance_and_messages():
    # Kills linearised.push_count__mutmut_18, _19 (a single state refused), _36 (`or True`:
    # moved[0] of nothing), _47 (1 push for a single state), _34 (`>=`: a shift of exactly
    # the tolerance counted), _14 (`and`: a [2, 3, 4] batch accepted), _17 (shape[1]: an
    # empty trajectory accepted), _20, _21 (the message) and _3, _5, _6, _9, _10 (the
    # tolerance's check: its name, its minimum 0, its owner).
    from trl_staterep.eval.linearised import push_count

    def path(block_x):
        return np.array([[5.0, 5.0, x, 0.0] for x in block_x])

    assert push_count(path([0.5])) == 0
    assert push_count(path([0.0, 0.25, 0.25]), move_tolerance=0.25) == 0
    assert push_count(path([0.0, 0.375, 0.375]), move_tolerance=0.25) == 1
    for bad in (np.zeros((2, 3, 4)), np.zeros((0, 4))):
        with pytest.raises(ValueError) as err:
            push_count(bad)
        assert err.value.args[0] == (
            f"push_count: states must be [T >= 1, 8] or [T, 4], got {list(bad.shape)}"
        )
    with pytest.raises(ValueError) as err:
        push_count(path([0.0, 1.0]), move_tolerance=-1)
    assert err.value.args[0] == "push_count: move_tolerance must be a finite number >= 0.0, got -1"
