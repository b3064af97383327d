"""Encoders, decoders, latent heads, TensorDict views and checkpoints (trl_staterep.modules)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_staterep.modules.builder import build_decoder, build_encoder
from trl_staterep.modules.checkpoint import (
    load_decoder,
    load_encoder,
    read_checkpoint,
    save_encoder,
)
from trl_staterep.modules.config import EncoderConfig
from trl_staterep.modules.encoder import EncoderModule
from trl_staterep.modules.gaussian import LOG_VAR_RANGE, DeterministicHead, GaussianHead
from trl_staterep.modules.resnet import BasicBlock, ResNetEncoder
from trl_staterep.modules.siamese import SiameseEncoder

# Small widths keep every build and forward pass in milliseconds.
SMALL = {
    "conv": {"width": 4},
    "resnet18": {"width": 4},
    "siamese": {"width": 4},
    "mlp": {"width": 16},
}


def _cfg(family: str, size: int = 32, **kw) -> dict:
    return {"family": family, "latent_dim": 6, "image_size": size, **SMALL[family], **kw}


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("size", [32, 48, 64])
@pytest.mark.parametrize("family", ["conv", "resnet18", "siamese", "mlp"])
def test_image_encoder_decoder_shapes_any_batch_dims(family, size):
    enc, dec = build_encoder(_cfg(family, size)), build_decoder(_cfg(family, size))
    x = torch.rand(2, 3, 3, size, size)
    loc, scale = enc.encode(x)
    assert loc.shape == (2, 3, 6)
    assert enc(x).shape == (2, 3, 6)
    out = dec(loc)
    assert out.shape == (2, 3, 3, size, size)
    assert enc.input_spec == {
        "kind": "image",
        "shape": [3, size, size],
        "dtype": "float32",
        "value_range": [0.0, 1.0],
        "layout": "CHW",
    }
    # Batched and one-by-one encodings agree (flattening keeps samples apart); eval mode
    # because batch norm cannot train on one 1x1 sample.
    enc.eval()
    assert enc(x[0, 0]).shape == (6,)  # no batch dim at all
    assert torch.allclose(
        enc(x).reshape(6, 6),
        torch.stack([enc(xi) for xi in x.reshape(6, 3, size, size)]),
        atol=1e-5,
    )


@pytest.mark.parametrize("family", ["conv", "siamese"])
def test_large_image_shapes(family):
    enc, dec = build_encoder(_cfg(family, 256)), build_decoder(_cfg(family, 256))
    z = enc(torch.rand(1, 3, 256, 256))
    assert z.shape == (1, 6)
    assert dec(z).shape == (1, 3, 256, 256)


def test_odd_image_size_decoder_crops_to_size():
    dec = build_decoder(_cfg("conv", 50))
    assert dec(torch.zeros(2, 6)).shape == (2, 3, 50, 50)


def test_vector_mlp_encoder_decoder():
    cfg = {"family": "mlp", "latent_dim": 5, "input_dim": 8, "width": 32}
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    z = enc(torch.randn(4, 7, 8))
    assert z.shape == (4, 7, 5)
    assert dec(z).shape == (4, 7, 8)
    assert enc.input_spec["kind"] == "vector" and enc.input_spec["shape"] == [8]
    assert dec.output_type == "mean"


def test_resnet18_has_four_stages_of_two_basic_blocks():
    trunk = ResNetEncoder(image_size=48, width=64)
    assert len(trunk.stages) == 4
    assert all(
        len(stage) == 2 and all(isinstance(b, BasicBlock) for b in stage) for stage in trunk.stages
    )
    # Write-up 001: ResNet-18 without avgpool/fc on 48x48 leaves 512 x 2 x 2 features.
    assert trunk.out_features == 2048
    assert [stage[-1].conv2.out_channels for stage in trunk.stages] == [64, 128, 256, 512]
    # ResNet-18's 11.2M trunk parameters (torchvision's resnet18 minus its 513k fc).
    n = sum(p.numel() for p in trunk.parameters())
    assert 11_100_000 < n < 11_200_000


def test_writeup_001_heads_and_decoder():
    cfg = {
        "family": "resnet18",
        "latent_dim": 10,
        "image_size": 48,
        "decoder_family": "mlp",
        "decoder_width": 512,
        "decoder_depth": 1,
    }
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    assert isinstance(enc.head, GaussianHead)
    assert enc.head.loc.in_features == 2048 and enc.head.log_var.out_features == 10
    linears = [m for m in dec.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(10, 512), (512, 6912)]


def test_siamese_architecture_follows_writeup():
    trunk = SiameseEncoder(image_size=256)
    kinds = [type(m).__name__ for m in trunk.net]
    assert kinds == [
        "MaxPool2d",
        "Conv2d",
        "Identity",
        "ReLU",
        "Conv2d",
        "Identity",
        "ReLU",
        "MaxPool2d",
        "Flatten",
    ]
    assert trunk.net[0].kernel_size == 2 and trunk.net[7].kernel_size == 7
    assert trunk.net[1].kernel_size == (4, 4) and trunk.net[4].kernel_size == (4, 4)
    enc = build_encoder({"family": "siamese", "latent_dim": 12, "image_size": 64})
    assert not enc.stochastic and isinstance(enc.head, DeterministicHead)
    assert enc.config["output_activation"] == "relu"  # FC(12, relu)
    assert (enc(torch.rand(3, 3, 64, 64)) >= 0).all()


# ----------------------------------------------------------------------------- heads
def test_gaussian_head_scale_mappings():
    torch.manual_seed(0)
    h = torch.randn(5, 7)
    head = GaussianHead(7, 3, "exp")
    loc, scale = head(h)
    expected = torch.exp(0.5 * head.log_var(h).clamp(*LOG_VAR_RANGE))
    assert torch.allclose(scale, expected)
    assert torch.allclose(loc, head.loc(h))
    head = GaussianHead(7, 3, "softplus")
    _, scale = head(h)
    assert (scale > 0).all()
    assert torch.allclose(scale, torch.nn.functional.softplus(head.log_var(h)) + 1e-4)
    with pytest.raises(ValueError, match="scale_mapping"):
        GaussianHead(7, 3, "sigmoid")


def test_gaussian_sample_is_reparameterised():
    loc = torch.zeros(2000, 2, requires_grad=True)
    scale = torch.full((2000, 2), 2.0, requires_grad=True)
    z = GaussianHead.sample(loc, scale)
    assert abs(z.std().item() - 2.0) < 0.15
    z.sum().backward()
    # z = loc + scale * eps: dz/dloc = 1 and dz/dscale = eps = (z - loc) / scale.
    torch.testing.assert_close(loc.grad, torch.ones_like(loc))
    torch.testing.assert_close(scale.grad, z.detach() / 2.0)


def test_deterministic_head_normalize():
    head = DeterministicHead(4, 3, normalize=True)
    z, scale = head(torch.randn(6, 4))
    assert scale is None
    assert torch.allclose(z.norm(dim=-1), torch.ones(6), atol=1e-6)


# ----------------------------------------------------------------------------- TensorDict view
def test_tensordict_view_writes_the_mean_and_scale_for_any_batch_dims():
    enc = build_encoder({"family": "mlp", "latent_dim": 4, "input_dim": 3, "width": 8})
    mod = enc.as_tensordict_module(in_key="observation", out_key="z")
    assert isinstance(mod, EncoderModule)
    assert mod.in_keys == ["observation"] and mod.out_keys == ["z", "z_scale"]
    td = TensorDict({"observation": torch.randn(2, 5, 3)}, [2, 5])
    loc, scale = enc.encode(td["observation"])
    for mode in (ExplorationType.DETERMINISTIC, ExplorationType.RANDOM):
        enc.train()
        with set_exploration_type(mode):  # the latent is the mean, whatever the mode
            out = mod(td.clone())
        assert torch.equal(out["z"], loc) and torch.equal(out["z_scale"], scale)
    with pytest.raises(KeyError, match="observation"):
        mod(TensorDict({"pixels": torch.zeros(2, 3)}, [2]))


def test_tensordict_view_of_a_deterministic_encoder_writes_no_scale():
    enc = build_encoder({"family": "siamese", "latent_dim": 3, "image_size": 32, "width": 4})
    assert enc.out_keys == ["latent"]
    out = enc(TensorDict({"pixels": torch.rand(2, 3, 32, 32)}, [2]))
    assert set(out.keys()) == {"pixels", "latent"}
    assert torch.equal(out["latent"], enc(out["pixels"]))


def test_state_encoder_is_a_tensordict_module_on_raw_env_pixels():
    # Issue 12 item 14: env frames (uint8 HWC) go straight in, as in a policy.
    from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential

    from trl_staterep.envs import make_env

    enc = build_encoder({"family": "conv", "latent_dim": 4, "image_size": 32, "width": 4})
    assert isinstance(enc, TensorDictModuleBase)
    assert enc.in_keys == ["pixels"] and enc.out_keys == ["latent", "latent_scale"]
    env = make_env("PointMassPush", image_size=32)
    policy = TensorDictSequential(
        enc, TensorDictModule(nn.Linear(4, 2), in_keys=["latent"], out_keys=["action"])
    )
    td = env.rollout(3, policy)
    frames = td["pixels"]
    assert frames.dtype == torch.uint8 and frames.shape == (3, 32, 32, 3)
    floats = frames.permute(0, 3, 1, 2).float() / 255
    torch.testing.assert_close(td["latent"], enc(floats))
    assert torch.equal(enc(frames), enc(floats))  # one conversion, bit for bit


# ----------------------------------------------------------------------------- bad input
def test_encoder_rejects_bad_input_with_clear_errors():
    enc = build_encoder(_cfg("conv", 32))
    with pytest.raises(ValueError, match="looks like CHW: uint8 images must be HWC"):
        enc(torch.zeros(2, 3, 32, 32, dtype=torch.uint8))
    with pytest.raises(ValueError, match="looks like HWC"):
        enc(torch.rand(2, 32, 32, 3))
    with pytest.raises(
        ValueError, match=r"expected \(C, H, W\) = \(3, 32, 32\), got \(3, 48, 48\)"
    ):
        enc(torch.rand(2, 3, 48, 48))
    with pytest.raises(ValueError, match=r"\[0, 1\].*uint8 images should stay uint8 HWC"):
        enc(torch.rand(2, 3, 32, 32) * 255)
    with pytest.raises(TypeError, match="expected uint8 .* or float"):
        enc(torch.zeros(2, 3, 32, 32, dtype=torch.int64))
    with pytest.raises(ValueError, match="latent_dim|6"):
        build_decoder(_cfg("conv", 32))(torch.zeros(2, 5))


def test_config_validation():
    with pytest.raises(ValueError, match="family"):
        build_encoder({"family": "vit", "latent_dim": 4, "image_size": 32})
    with pytest.raises(ValueError, match="Unknown encoder config field.*colour"):
        build_encoder({"family": "conv", "latent_dim": 4, "image_size": 32, "colour": 1})
    with pytest.raises(ValueError, match="exactly one input"):
        EncoderConfig(family="mlp", latent_dim=4, image_size=32, input_dim=8)
    with pytest.raises(ValueError, match="family='mlp' only"):
        EncoderConfig(family="conv", latent_dim=4, input_dim=8)
    with pytest.raises(ValueError, match="latent_dim"):
        EncoderConfig(family="conv", latent_dim=0, image_size=32)
    with pytest.raises(ValueError, match="deterministic encoders only"):
        EncoderConfig(family="conv", latent_dim=4, image_size=32, stochastic=True, normalize=True)
    cfg = EncoderConfig(family="conv", latent_dim=4, image_size=48)
    assert cfg.depth == 4 and cfg.decoder_depth == 4  # resolved, so checkpoints record it
    assert EncoderConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.diff({**cfg.to_dict(), "latent_dim": 5}) == {"latent_dim": (4, 5)}


def test_gradients_reach_every_encoder_parameter():
    for family in ("conv", "resnet18", "siamese"):
        enc = build_encoder(_cfg(family, 32))
        loc, scale = enc.encode(torch.rand(4, 3, 32, 32))
        (loc.sum() + (scale.sum() if scale is not None else 0)).backward()
        missing = [n for n, p in enc.named_parameters() if p.grad is None]
        assert not missing, (family, missing)


# ----------------------------------------------------------------------------- checkpoints
def test_checkpoint_round_trip(tmp_path):
    cfg = _cfg("conv", 32)
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    x = torch.rand(3, 3, 32, 32)
    path = save_encoder(
        tmp_path / "sub" / "enc.pt",
        enc,
        step=7,
        extra={"epoch": 2, "losses": [1.0, 0.5]},
        decoder=dec,
    )
    loaded = load_encoder(path, expected_config=EncoderConfig.from_dict(cfg))
    assert not loaded.training
    enc.eval()
    assert torch.equal(loaded(x), enc(x))
    assert loaded.config == enc.config and loaded.input_spec == enc.input_spec
    assert loaded.checkpoint_info["step"] == 7 and loaded.checkpoint_info["extra"]["epoch"] == 2
    payload = read_checkpoint(path)
    assert set(payload) >= {"config", "input_spec", "state_dict", "step", "commit", "decoder"}
    dec2 = load_decoder(path)
    dec.eval()
    assert torch.equal(dec2(loaded(x)), dec(enc(x)))
    # A partial expected config compares only the fields it names.
    assert load_encoder(path, expected_config={"family": "conv", "latent_dim": 6}).latent_dim == 6
    assert [p.name for p in path.parent.iterdir()] == ["enc.pt"]  # no temp file left behind


def test_checkpoint_mismatch_names_fields(tmp_path):
    path = save_encoder(tmp_path / "enc.pt", build_encoder(_cfg("conv", 32)))
    with pytest.raises(ValueError, match=r"latent_dim: expected 8, checkpoint has 6") as err:
        load_encoder(path, expected_config={"latent_dim": 8, "image_size": 64})
    assert "image_size: expected 64, checkpoint has 32" in str(err.value)
    with pytest.raises(ValueError, match="family: expected 'resnet18'"):
        load_encoder(path, expected_config=EncoderConfig(**_cfg("resnet18", 32)))
    # Weights that do not fit the stored config (a tampered file).
    payload = read_checkpoint(path)
    payload["config"]["latent_dim"] = 9
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="weights do not match.*shape mismatch"):
        load_encoder(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="holds no decoder"):
        load_decoder(path)


def test_checkpoint_rejects_other_and_corrupt_files(tmp_path):
    torch.save({"weight": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a trl_staterep encoder checkpoint"):
        load_encoder(tmp_path / "other.pt")
    (tmp_path / "corrupt.pt").write_bytes(b"not a torch file at all")
    with pytest.raises(ValueError, match="not a readable"):
        load_encoder(tmp_path / "corrupt.pt")
    with pytest.raises(FileNotFoundError):
        load_encoder(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError, match="a folder without encoder.pt"):
        load_encoder(tmp_path)


@pytest.mark.parametrize("inside", ["encoder.pt", "encoder/encoder.pt"])
def test_a_run_folder_loads_its_encoder(tmp_path, inside):
    """train_encoder writes <run>/encoder.pt, ppo_vae <run>/encoder/encoder.pt."""
    from trl_staterep.transforms import EncoderTransform

    enc = build_encoder({"family": "mlp", "latent_dim": 3, "input_dim": 5})
    (tmp_path / inside).parent.mkdir(parents=True, exist_ok=True)
    save_encoder(tmp_path / inside, enc)
    got = load_encoder(tmp_path)
    x = torch.randn(4, 5)
    assert torch.equal(got.eval()(x), enc.eval()(x))
    t = EncoderTransform.from_checkpoint(tmp_path, in_keys=["observation"])
    assert torch.equal(t.encode(x, "observation"), enc(x))


def test_checkpoint_refuses_nan_weights_and_keeps_good_file(tmp_path):
    enc = build_encoder(_cfg("conv", 32))
    path = save_encoder(tmp_path / "enc.pt", enc, step=1)
    good = path.read_bytes()
    with torch.no_grad():
        enc.head.loc.weight[0, 0] = math.nan
    with pytest.raises(ValueError, match=r"non-finite weights \(head\.loc\.weight\)"):
        save_encoder(path, enc, step=2)
    assert path.read_bytes() == good
    assert load_encoder(path).checkpoint_info["step"] == 1
    with pytest.raises(TypeError, match="extra"):
        save_encoder(tmp_path / "x.pt", build_encoder(_cfg("conv", 32)), extra={"obj": object()})
    with pytest.raises(TypeError, match="StateEncoder"):
        save_encoder(tmp_path / "y.pt", torch.nn.Linear(2, 2))


def test_finetune_trunk_freezes_batchnorm_from_the_start():
    # freeze_batchnorm used to act only on a later .train() call, which no recipe made:
    # rollouts moved the pre-training statistics of a ResNet encoder.
    from trl_staterep.envs import make_env
    from trl_staterep.rl.models import make_ppo_models

    enc = build_encoder({"family": "resnet18", "latent_dim": 4, "image_size": 32, "width": 8})
    enc.train()
    stats = {k: v.clone() for k, v in enc.state_dict().items() if "running" in k}
    env = make_env("PointMassPush", image_size=32)
    m = make_ppo_models(env, "finetune", encoder=enc)
    assert m.posterior_keys == ("latent", "latent_scale")
    m.actor(env.reset().expand(2).clone())
    assert all(torch.equal(stats[k], v) for k, v in enc.state_dict().items() if k in stats)
    assert enc.trunk.training  # the rest still trains
    m.operator.train()
    assert not any(b.training for b in enc.modules() if isinstance(b, nn.BatchNorm2d))


def test_finetune_freezes_batchnorm_of_a_plain_encoder_without_latent_dim():
    # Audit 21 D7: a plain encoder gives no latent_dim, so the specs found it with a dummy
    # forward in eval mode, and the restore (encoder.train(True)) put the frozen batch norm
    # back in train mode: rollouts and PPO updates moved its statistics.
    from trl_staterep.envs import make_env
    from trl_staterep.rl.models import make_ppo_models

    torch.manual_seed(0)
    enc = nn.Sequential(nn.Flatten(), nn.Linear(3 * 16 * 16, 5), nn.BatchNorm1d(5)).train()
    env = make_env("PointMassPush", image_size=16)
    m = make_ppo_models(env, "finetune", encoder=enc, hidden_sizes=[8])
    assert enc.training and enc[1].training and not enc[2].training
    stats = enc[2].running_mean.clone()
    m.actor(env.reset().expand(2).clone())
    assert torch.equal(enc[2].running_mean, stats)


def test_eval_mode_restores_each_submodule_flag():
    from trl_staterep.modules.common import eval_mode, output_shape

    net = nn.Sequential(nn.Linear(2, 3), nn.Dropout(0.5), nn.BatchNorm1d(3)).train()
    net[2].eval()
    with eval_mode(net):
        assert not any(m.training for m in net.modules())
    assert [m.training for m in net.modules()] == [True, True, True, False]
    assert output_shape(net, (2,)) == (3,)
    assert [m.training for m in net.modules()] == [True, True, True, False]
    with pytest.raises(RuntimeError), eval_mode(net):
        raise RuntimeError  # restored on an error too
    assert [m.training for m in net.modules()] == [True, True, True, False]


def test_resnet18_at_32_px_names_the_batch_of_one_it_cannot_normalise():
    # Audit 20: resnet18 at 32 px ends in a 1x1 map, so a batch of one in train mode failed
    # with PyTorch's "Expected more than 1 value per channel", naming neither the size nor
    # the way out.
    from trl_staterep.modules.encoder import EncoderModule
    from trl_staterep.objectives import VAELoss

    cfg = {"family": "resnet18", "latent_dim": 4, "image_size": 32, "width": 4}
    enc, dec = build_encoder(cfg), build_decoder(cfg)
    message = r"ResNetEncoder: a batch of 1 image of 32x32 in train mode.*>= 2.*eval\(\).*>= 33"
    with pytest.raises(ValueError, match=message):
        enc(torch.rand(1, 3, 32, 32))
    with pytest.raises(ValueError, match=message):
        VAELoss(enc, dec)(TensorDict(pixels=torch.rand(1, 3, 32, 32), batch_size=[1]))
    assert enc(torch.rand(2, 3, 32, 32)).shape == (2, 4)  # a batch of two normalises
    view = EncoderModule(enc, freeze_batchnorm=True).train()  # the encoder stays in train mode
    assert view(TensorDict(pixels=torch.rand(1, 3, 32, 32), batch_size=[1]))["latent"].shape == (
        1,
        4,
    )
    enc.eval()
    assert enc(torch.rand(1, 3, 32, 32)).shape == (1, 4)
    enc.train()
    big = build_encoder({**cfg, "image_size": 33})  # a 2x2 last map: four values a channel
    assert big(torch.rand(1, 3, 33, 33)).shape == (1, 4)
