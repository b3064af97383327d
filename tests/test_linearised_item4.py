"""Issue 13 item 4 levers: LinearisedVAELoss endpoint_weight / key colours, fit_frame_decoder."""

import pytest
import torch

from tests.test_linearised_recon_weighting import _windows as moving_square_windows
from trl_staterep.modules import build_decoder, build_encoder
from trl_staterep.objectives import LinearisedVAELoss
from trl_staterep.objectives.linearised import colour_key_weights, fit_frame_decoder
from trl_staterep.training import make_loss

CFG = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}
GOLD = (218, 165, 32)


def _nets():
    torch.manual_seed(0)
    return build_encoder(CFG), build_decoder(CFG)


def _windows(b=3, n=4, size=16):
    """Windows with a small (2 px) gold "mass" moving over a light floor."""
    gold = tuple(v / 255 for v in GOLD)
    return moving_square_windows(b, n, size, background=0.9, colour=gold, side=2)


def test_colour_key_weights_marks_the_colour_only():
    x = torch.full((2, 3, 8, 8), 0.9)
    x[0, :, 2:4, 2:4] = torch.tensor(GOLD, dtype=torch.float32).view(3, 1, 1) / 255
    w = colour_key_weights(x, [GOLD])
    assert w.shape == x.shape
    assert float(w[0, 0, 2:4, 2:4].min()) == pytest.approx(1.0)
    assert float(w[1].sum()) == 0.0 and float(w[0].sum()) == pytest.approx(12.0)
    with pytest.raises(ValueError, match="RGB triples"):
        colour_key_weights(x, [(1, 2)])
    with pytest.raises(ValueError, match="tolerance"):
        colour_key_weights(x, [GOLD], tolerance=0)


def test_defaults_leave_the_loss_unchanged():
    td = _windows()
    base = LinearisedVAELoss(*_nets(), deterministic=True, include_endpoints=True)(td)
    same = LinearisedVAELoss(
        *_nets(), deterministic=True, include_endpoints=True, endpoint_weight=1.0, key_weight=0.0
    )(td)
    assert set(base.keys()) == set(same.keys())
    assert torch.equal(base["loss_reconstruction"], same["loss_reconstruction"])


def test_endpoint_weight_reweights_the_endpoint_frames():
    td = _windows()
    out1 = LinearisedVAELoss(*_nets(), deterministic=True, include_endpoints=True)(td)
    out4 = LinearisedVAELoss(
        *_nets(), deterministic=True, include_endpoints=True, endpoint_weight=4.0
    )(td)
    inter = LinearisedVAELoss(*_nets(), deterministic=True)(td)["loss_reconstruction"]
    # The same per-frame NLLs, averaged with weights 1 (intermediate) and 4 (endpoints).
    n = 4
    ends = ((n + 2) * out1["loss_reconstruction"] - n * inter) / 2
    expected = (n * inter + 8 * ends) / (n + 8)
    assert float(out4["loss_reconstruction"].detach()) == pytest.approx(
        float(expected.detach()), rel=1e-5
    )
    with pytest.raises(ValueError, match="include_endpoints"):
        LinearisedVAELoss(*_nets(), endpoint_weight=2.0)
    with pytest.raises(ValueError, match="endpoint_weight"):
        LinearisedVAELoss(*_nets(), include_endpoints=True, endpoint_weight=0.0)


def test_key_term_is_added_and_trains():
    td = _windows()
    loss = LinearisedVAELoss(*_nets(), deterministic=True, key_colours=[GOLD], key_weight=5.0)
    out = loss(td)
    assert float(out["loss_key_reconstruction"].detach()) > 0
    out["loss_key_reconstruction"].backward()
    assert any(p.grad is not None for p in loss.encoder.parameters())
    with pytest.raises(ValueError, match="needs key_colours"):
        LinearisedVAELoss(*_nets(), key_weight=1.0)
    with pytest.raises(ValueError, match="key_weight"):
        LinearisedVAELoss(*_nets(), key_colours=[GOLD], key_weight=-1.0)


def test_make_loss_passes_the_options():
    enc, dec = _nets()
    loss = make_loss(
        {
            "loss": "linearised",
            "include_endpoints": True,
            "endpoint_weight": 3.0,
            "key_colours": [list(GOLD)],
            "key_weight": 2.0,
        },
        enc,
        dec,
        frame_key="pixels",
    )
    assert loss.endpoint_weight == 3.0 and loss.key_weight == 2.0


def test_fit_frame_decoder_leaves_the_encoder_and_resumes(tmp_path):
    enc, dec = _nets()
    enc.eval()
    frames = (torch.rand(24, 16, 16, 3) * 255).to(torch.uint8)
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    ck = tmp_path / "fd.pt"
    out = fit_frame_decoder(
        enc,
        dec,
        frames,
        steps=3,
        batch_size=4,
        recon_weighting="foreground",
        recon_weight=2.0,
        key_colours=[GOLD],
        key_weight=1.0,
        checkpoint=ck,
        checkpoint_every=2,
    )
    assert out["steps"] == 3 and out["resumed_from"] == 0 and ck.is_file()
    assert all(torch.equal(before[k], v) for k, v in enc.state_dict().items())
    again = fit_frame_decoder(enc, dec, frames, steps=5, batch_size=4, checkpoint=ck)
    assert again["resumed_from"] == 3
    with pytest.raises(ValueError, match="steps"):
        fit_frame_decoder(enc, dec, frames, steps=0)
    with pytest.raises(ValueError, match="frames"):
        fit_frame_decoder(enc, dec, frames[0], steps=1)


def test_interpolation_weight_warm_up():
    td = _windows()
    with pytest.raises(ValueError, match="include_endpoints"):
        LinearisedVAELoss(*_nets(), interpolation_weight=0.5)
    ramp = {"kind": "linear", "start": 0.0, "end": 1.0, "steps": 10}
    loss = LinearisedVAELoss(
        *_nets(), deterministic=True, include_endpoints=True, interpolation_weight=ramp
    )
    ends_only = loss(td)
    assert float(ends_only["interpolation_weight"]) == 0.0
    # At weight 0 the averaged term is the endpoints' reconstruction alone.
    n = 4
    full = LinearisedVAELoss(*_nets(), deterministic=True, include_endpoints=True)(td)
    inter = LinearisedVAELoss(*_nets(), deterministic=True)(td)["loss_reconstruction"]
    ends = ((n + 2) * full["loss_reconstruction"] - n * inter) / 2
    assert float(ends_only["loss_reconstruction"].detach()) == pytest.approx(
        float(ends.detach()), rel=1e-5
    )
    for _ in range(10):
        loss.step()
    assert float(loss(td)["interpolation_weight"]) == 1.0


# ------------------------------------------------------------------ the recipe's item-4 options
def _recipe_and_compose():
    from tests.test_linearised_recipe import _compose, _recipe

    return _recipe(), _compose


def test_recipe_item4_options_are_checked_and_passed():
    rec, compose = _recipe_and_compose()
    cfg = compose(
        [
            "train.key_colours=[mass]",
            "train.key_weight=5",
            "train.endpoint_weight=2",
            "train.interpolation_weight={kind: linear, start: 0.0, end: 1.0, steps: 10}",
        ]
    )
    rec.check_config(cfg)
    opts = rec.item4_loss_options(cfg.train)
    assert opts["key_colours"] == [(218, 165, 32)] and opts["endpoint_weight"] == 2.0
    assert opts["interpolation_weight"]["kind"] == "linear"
    assert rec.item4_loss_options(compose([]).train) == {}
    with pytest.raises(ValueError, match="train.key_colours"):
        rec.check_config(compose(["train.key_colours=[silver]"]))
    with pytest.raises(ValueError, match="train.frame_decoder_steps"):
        rec.check_config(compose(["train.frame_decoder_steps=-1"]))
    with pytest.raises(ValueError, match="train.frame_decoder_models"):
        rec.check_config(compose(["train.frame_decoder_models=[lin_state]"]))


@pytest.mark.slow
def test_quick_preset_with_the_item4_levers_scores_frame_decoder_plans(tmp_path):
    import json

    from tests.test_linearised_recipe import run_quick_preset

    run_dir = run_quick_preset(
        tmp_path,
        "stages=[data,plans]",
        "logger=csv",
        "train.include_endpoints=true",
        "train.endpoint_weight=2",
        "train.key_colours=[mass]",
        "train.key_weight=2",
        "train.recon_weighting=foreground",
        "train.recon_weight=2",
        "train.interpolation_weight={kind: linear, start: 0.0, end: 1.0, steps: 10}",
        "train.frame_decoder_steps=3",
    )
    plans = json.loads((run_dir / "stages" / "plans.json").read_text())["result"]
    names = [r["plan"] for r in plans["table"]]
    assert any("pixels-lin" in n and "+framedec" in n for n in names)
    assert any("pixels-vae" in n and "+framedec" in n for n in names)
    info = json.loads(
        next((run_dir / "models").glob("pixels-lin-*/frame_decoder/frame_decoder.json")).read_text()
    )
    assert info["steps"] == 3 and info["options"]["key_weight"] == 2.0


def test_self_reconstruction_term_off_by_default_and_added_when_on():
    td = _windows()
    base = LinearisedVAELoss(*_nets(), deterministic=True)(td)
    assert "loss_self_reconstruction" not in base.keys()
    same = LinearisedVAELoss(*_nets(), deterministic=True, self_reconstruction_weight=0.0)(td)
    assert set(base.keys()) == set(same.keys())
    assert torch.equal(base["loss_reconstruction"], same["loss_reconstruction"])
    loss = LinearisedVAELoss(
        *_nets(),
        deterministic=True,
        recon_weighting="foreground",
        recon_weight=3.0,
        self_reconstruction_weight=2.0,
    )
    out = loss(td)
    # The interpolation terms are unchanged; the self term is 2x the frames' own-code NLL.
    ref = LinearisedVAELoss(
        *_nets(), deterministic=True, recon_weighting="foreground", recon_weight=3.0
    )(td)
    assert torch.allclose(out["loss_reconstruction"], ref["loss_reconstruction"])
    enc, dec = _nets()
    x = td["intermediate"].reshape(-1, *td["intermediate"].shape[-3:])
    nll = torch.nn.functional.binary_cross_entropy_with_logits(
        dec(enc(x)), x, reduction="none"
    ).sum((-3, -2, -1))
    assert float(out["loss_self_reconstruction"].detach()) == pytest.approx(
        2.0 * float(nll.mean().detach()), rel=1e-4
    )
    assert float(out["loss_self_weighted_reconstruction"].detach()) > 0
    (out["loss_self_reconstruction"] + out["loss_self_weighted_reconstruction"]).backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.encoder.parameters())
    with pytest.raises(ValueError, match="self_reconstruction_weight"):
        LinearisedVAELoss(*_nets(), self_reconstruction_weight=-1.0)
    loss = make_loss(
        {"loss": "linearised", "self_reconstruction_weight": 0.5}, *_nets(), frame_key="pixels"
    )
    assert loss.self_reconstruction_weight == 0.5


def test_self_reconstruction_skips_padding_frames():
    td = _windows()
    mask = torch.ones(td["progress"].shape, dtype=torch.bool)
    mask[0, 1:] = False
    td["mask"] = mask
    out = LinearisedVAELoss(*_nets(), deterministic=True, self_reconstruction_weight=1.0)(td)
    # Only the valid frames are encoded (so batch norm never sees the padding frames).
    enc, dec = _nets()
    x = td["intermediate"][mask]
    nll = torch.nn.functional.binary_cross_entropy_with_logits(
        dec(enc(x)), x, reduction="none"
    ).sum((-3, -2, -1))
    assert float(out["loss_self_reconstruction"].detach()) == pytest.approx(
        float(nll.mean().detach()), rel=1e-4
    )


def test_warm_start_weights_copies_a_vae_into_a_deterministic_model():
    from trl_staterep.objectives.linearised import warm_start_weights

    torch.manual_seed(1)
    src_enc = build_encoder({**CFG, "stochastic": True})
    src_dec = build_decoder({**CFG, "stochastic": True})
    enc, dec = build_encoder({**CFG, "stochastic": False}), build_decoder(CFG)
    n = warm_start_weights(enc, dec, src_enc, src_dec)
    assert n["encoder"] == len(enc.state_dict()) and n["decoder"] == len(dec.state_dict())
    x = torch.rand(2, 3, 16, 16)
    src_enc.eval(), enc.eval()
    loc, _ = src_enc.encode(x) if hasattr(src_enc, "encode") else (src_enc(x), None)
    assert torch.allclose(enc(x), loc)
    z = torch.randn(2, 4)
    src_dec.eval(), dec.eval()
    assert torch.equal(dec(z), src_dec(z))
    other = build_encoder({**CFG, "latent_dim": 5, "stochastic": False})
    with pytest.raises(ValueError, match="architecture"):
        warm_start_weights(other, dec, src_enc, src_dec)


def test_recipe_self_reconstruction_and_warm_start_options():
    rec, compose = _recipe_and_compose()
    cfg = compose(
        [
            "train.self_reconstruction_weight=1",
            "train.warm_start=vae_pixels",
            "train.interpolation_trains_decoder=false",
        ]
    )
    rec.check_config(cfg)
    assert rec.item4_loss_options(cfg.train) == {
        "self_reconstruction_weight": 1.0,
        "interpolation_trains_decoder": False,
    }
    with pytest.raises(ValueError, match="train.interpolation_trains_decoder"):
        rec.check_config(compose(["train.interpolation_trains_decoder=false"]))
    with pytest.raises(ValueError, match="train.self_reconstruction_weight"):
        rec.check_config(compose(["train.self_reconstruction_weight=-2"]))
    with pytest.raises(ValueError, match="train.warm_start"):
        rec.check_config(compose(["train.warm_start=3"]))


def test_interpolation_can_leave_the_decoder_to_the_self_term():
    td = _windows()
    loss = LinearisedVAELoss(
        *_nets(),
        deterministic=True,
        recon_weighting="foreground",
        recon_weight=2.0,
        self_reconstruction_weight=1.0,
        interpolation_trains_decoder=False,
    )
    out = loss(td)
    ref = LinearisedVAELoss(
        *_nets(), deterministic=True, recon_weighting="foreground", recon_weight=2.0
    )(td)
    # The same values; only the gradient paths differ.
    assert torch.allclose(out["loss_reconstruction"], ref["loss_reconstruction"])
    (out["loss_reconstruction"] + out["loss_weighted_reconstruction"]).backward()
    assert all(p.grad is None for p in loss.decoder.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.encoder.parameters())
    out = loss(td)
    out["loss_self_reconstruction"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.decoder.parameters())
    with pytest.raises(ValueError, match="self_reconstruction_weight > 0"):
        LinearisedVAELoss(*_nets(), interpolation_trains_decoder=False)


def test_latent_interpolation_term_is_scale_free():
    td = _windows()
    kw = dict(deterministic=True, self_reconstruction_weight=1.0, latent_interpolation_weight=3.0)
    out = LinearisedVAELoss(*_nets(), **kw)(td)
    assert float(out["loss_latent_interpolation"].detach()) > 0
    enc, dec = _nets()

    class Scaled(torch.nn.Module):  # the same encoder with every code x10
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, x):
            return 10.0 * self.inner(x)

    scaled = LinearisedVAELoss(Scaled(enc), dec, **kw)(td)
    assert float(scaled["loss_latent_interpolation"].detach()) == pytest.approx(
        float(out["loss_latent_interpolation"].detach()), rel=1e-4
    )
    with pytest.raises(ValueError, match="self_reconstruction_weight > 0"):
        LinearisedVAELoss(*_nets(), latent_interpolation_weight=1.0)
    with pytest.raises(ValueError, match="latent_interpolation_weight"):
        LinearisedVAELoss(*_nets(), self_reconstruction_weight=1.0, latent_interpolation_weight=-1)


@pytest.mark.slow
def test_quick_preset_with_self_reconstruction_and_warm_start(tmp_path):
    import json

    from tests.test_linearised_recipe import run_quick_preset

    run_dir = run_quick_preset(
        tmp_path,
        "stages=[data,plans]",
        "logger=csv",
        "train.recon_weighting=foreground",
        "train.recon_weight=2",
        "train.self_reconstruction_weight=1",
        "train.warm_start=vae_pixels",
    )
    info = json.loads(next((run_dir / "models").glob("pixels-lin-*/model.json")).read_text())
    assert info["warm_start"]["from"].endswith("encoder.pt")
    assert "pixels-vae" in info["warm_start"]["from"]
    ckpt = next((run_dir / "models").glob("pixels-lin-*/encoder.pt"))
    assert ckpt.is_file()


def test_freeze_encoder_after_trains_the_decoder_only_from_that_step():
    td = _windows()
    kw = dict(deterministic=True, self_reconstruction_weight=1.0, freeze_encoder_after=2)
    loss = LinearisedVAELoss(*_nets(), **kw)
    ref = LinearisedVAELoss(*_nets(), deterministic=True, self_reconstruction_weight=1.0)
    for step, frozen in ((0, False), (1, False), (2, True), (5, True)):
        loss.global_step = step
        loss.zero_grad(set_to_none=True)
        out = loss(td)
        # The values are unchanged; only the encoder's gradient path is cut.
        assert torch.allclose(out["loss_reconstruction"], ref(td)["loss_reconstruction"])
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        enc_grads = [p.grad for p in loss.encoder.parameters()]
        assert all(g is None for g in enc_grads) == frozen
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in loss.decoder.parameters())
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="freeze_encoder_after"):
            LinearisedVAELoss(*_nets(), freeze_encoder_after=bad)


def test_recipe_freeze_encoder_after_option():
    rec, compose = _recipe_and_compose()
    cfg = compose(["train.self_reconstruction_weight=1", "train.freeze_encoder_after=1500"])
    rec.check_config(cfg)
    assert rec.item4_loss_options(cfg.train)["freeze_encoder_after"] == 1500
    with pytest.raises(ValueError, match="train.freeze_encoder_after"):
        rec.check_config(compose(["train.freeze_encoder_after=-3"]))
    with pytest.raises(ValueError, match="train.freeze_encoder_after"):
        rec.check_config(compose(["train.freeze_encoder_after=0.5"]))


def test_object_spread_tells_a_drawn_disc_from_two():
    import numpy as np

    from trl_staterep.envs.point_mass import render_state
    from trl_staterep.eval.linearised import object_spread

    a = render_state((1.0, -0.5), (-1.0, 1.0), 0.0, (2.0, 2.0), image_size=64)
    b = render_state((-1.0, -0.5), (-1.0, 1.0), 0.0, (2.0, 2.0), image_size=64)
    gold = np.linalg.norm(b.astype(float) - np.asarray(GOLD, float), axis=-1) < 30
    two = a.copy()
    two[gold] = b[gold]  # the mass drawn in two places, 2 apart
    blank = np.full((64, 64, 3), 230, np.uint8)
    s = object_spread(np.stack([a, two, blank]))
    assert s["spread"][0, 0] < 0.2 and s["weight"][0, 0] > 8  # one rendered disc
    assert s["spread"][1, 0] > 0.8  # two discs: not a drawn disc
    assert s["weight"][2, 0] == 0 and np.isnan(s["spread"][2, 0])
    with pytest.raises(ValueError, match="object_spread"):
        object_spread(blank)
