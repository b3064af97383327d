"""The family registries: a new encoder family and a new loss from this file alone.

Everything a newcomer writes to add an encoder family and a loss is in the fixture below (a
trunk, a decoder, a loss module and two ``register_*`` calls); nothing elsewhere in the tree
is edited, and the family trains through ``build_encoder`` / ``make_loss`` / ``train_step``.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

import trl_staterep  # noqa: F401  (registers the built-in families)
from tests.helpers import fresh_python
from trl_staterep.modules import (
    EncoderConfig,
    build_decoder,
    build_encoder,
    encoder_family,
    encoder_family_names,
    load_decoder,
    load_encoder,
    register_encoder_family,
    save_encoder,
    unregister_encoder_family,
)
from trl_staterep.objectives.registry import (
    loss_family,
    loss_family_names,
    register_loss_family,
    unregister_loss_family,
)
from trl_staterep.training import make_loss, make_training_data, train_step

# ----------------------------------------------------------------- the newcomer's code


class TinyTrunk(nn.Module):
    """``[N, D]`` -> ``[N, width]``: one linear layer and a tanh."""

    def __init__(self, input_shape: list[int], width: int) -> None:
        super().__init__()
        self.fc = nn.Linear(math.prod(input_shape), width)
        self.out_features = width

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.fc(x.flatten(1)))


class TinyDecoder(nn.Module):
    """``[*batch, d]`` -> ``[*batch, D]``: one linear layer."""

    def __init__(self, latent_dim: int, input_shape: list[int], width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(latent_dim, width), nn.Linear(width, input_shape[0]))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class TinyReconLoss(LossModule):
    """``weight * mean((decoder(encoder_mean(x)) - x)^2)`` on ``batch[key]``."""

    def __init__(self, encoder: nn.Module, decoder: nn.Module, key: str, weight: float = 1.0):
        super().__init__()
        self.encoder, self.decoder, self.key, self.weight = encoder, decoder, key, weight

    def forward(self, batch: TensorDictBase) -> TensorDict:
        x = batch[self.key]
        loss = self.weight * (self.decoder(self.encoder(x)) - x).pow(2).mean()
        return TensorDict({"loss_recon": loss, "weight": torch.tensor(self.weight)}, [])


@dataclasses.dataclass
class TinyModel:
    name: str = "tiny"
    loss: str = "tiny_recon"
    weight: float = 1.0


@pytest.fixture
def tiny_families():
    register_encoder_family(
        "tiny",
        trunk=lambda cfg: TinyTrunk(cfg.input_shape(), cfg.width),
        decoder=lambda cfg: TinyDecoder(cfg.latent_dim, cfg.input_shape(), cfg.decoder_width),
        width=5,
        depth=1,
        stochastic=False,
        inputs=("vector",),
    )
    register_loss_family(
        "tiny_recon",
        build=lambda req: TinyReconLoss(req.encoder, req.decoder, req.frame_key, **req.options),
        options=("weight",),
        data="frames",
        schema=TinyModel,
    )
    yield
    unregister_encoder_family("tiny")
    unregister_loss_family("tiny_recon")


# ----------------------------------------------------------------------------- tests
TINY = {"family": "tiny", "latent_dim": 3, "input_dim": 6}


def test_new_family_and_loss_train_one_step(tiny_families):
    torch.manual_seed(0)
    enc, dec = build_encoder(TINY), build_decoder(TINY)
    assert type(enc.trunk) is TinyTrunk and enc.trunk.out_features == 5  # the family default
    assert not enc.stochastic and enc.config["width"] == 5 and enc.config["decoder_width"] == 5
    loss = make_loss({"loss": "tiny_recon", "weight": 2.0}, enc, dec, frame_key="state")
    batch = TensorDict({"state": torch.randn(8, 6)}, [8])
    with torch.no_grad():  # the loss computed independently of the module
        expected = (
            2.0 * (dec(enc.head(enc.trunk(batch["state"]))[0]) - batch["state"]).pow(2).mean()
        )
    before = [p.detach().clone() for p in loss.parameters()]
    opt = torch.optim.SGD(loss.parameters(), lr=0.1)
    out, total = train_step(loss, batch, opt, step=1)
    torch.testing.assert_close(total.detach(), expected)
    assert float(out["weight"]) == 2.0
    assert all(not torch.equal(a, b) for a, b in zip(before, loss.parameters(), strict=True))


def test_new_family_checkpoint_round_trip(tiny_families, tmp_path):
    torch.manual_seed(1)
    enc, dec = build_encoder(TINY), build_decoder(TINY)
    save_encoder(tmp_path / "tiny.pt", enc, decoder=dec)
    enc2, dec2 = load_encoder(tmp_path / "tiny.pt"), load_decoder(tmp_path / "tiny.pt")
    x = torch.randn(4, 6)
    torch.testing.assert_close(enc2(x), enc(x))
    torch.testing.assert_close(dec2(enc2(x)), dec(enc(x)))
    assert enc2.state_dict().keys() == enc.state_dict().keys()


def test_unknown_names_list_the_registered_ones(tiny_families):
    with pytest.raises(ValueError, match=r"family must be one of \[.*'tiny'.*\], got 'gan'"):
        build_encoder({"family": "gan", "latent_dim": 3, "input_dim": 6})
    enc = build_encoder(TINY)
    with pytest.raises(ValueError, match=r"model.loss must be one of \[.*'tiny_recon'.*\]"):
        make_loss({"loss": "gan"}, enc, build_decoder(TINY))
    with pytest.raises(
        ValueError, match=r"do not apply to loss 'tiny_recon'; accepted: \['weight'\]"
    ):
        make_loss({"loss": "tiny_recon", "beta": 1.0}, enc, build_decoder(TINY))
    with pytest.raises(ValueError, match="loss 'tiny_recon' needs a decoder"):
        make_loss({"loss": "tiny_recon"}, enc)


def test_family_inputs_and_decoders_come_from_the_registry(tiny_families):
    with pytest.raises(ValueError, match="family='tiny' needs vector input"):
        EncoderConfig(family="tiny", latent_dim=3, image_size=32)
    # siamese has no decoder of its own: it is no valid decoder_family; tiny decodes vectors.
    with pytest.raises(
        ValueError, match=r"decoder_family must be one of \[.*'tiny'.*\], got 'siamese'"
    ):
        EncoderConfig(family="mlp", latent_dim=3, input_dim=6, decoder_family="siamese")
    with pytest.raises(ValueError, match=r"works with family=one of \['mlp', 'tiny'\] only"):
        EncoderConfig(family="conv", latent_dim=3, input_dim=6)
    cfg = EncoderConfig(family="mlp", latent_dim=3, input_dim=6, decoder_family="tiny")
    assert (cfg.decoder_width, cfg.decoder_depth) == (5, 1)  # tiny's defaults, not mlp's
    assert type(build_decoder(cfg).net) is TinyDecoder


def test_registration_is_checked(tiny_families):
    with pytest.raises(ValueError, match="'tiny' is already registered"):
        register_encoder_family("tiny", trunk=lambda cfg: nn.Identity())
    with pytest.raises(ValueError, match="'tiny_recon' is already registered"):
        register_loss_family("tiny_recon", build=lambda req: None, options=(), data="frames")
    with pytest.raises(ValueError, match=r"data must be one of \['frames', 'windows', 'pairs'\]"):
        register_loss_family("x", build=lambda req: None, options=(), data="videos")
    with pytest.raises(ValueError, match="inputs must be a non-empty subset"):
        register_encoder_family("x", trunk=lambda cfg: nn.Identity(), inputs=("audio",))
    assert "x" not in encoder_family_names() and "x" not in loss_family_names()


def test_training_data_follows_the_loss_data_kind(tiny_families, tmp_path):
    register_loss_family("tiny_windows", build=lambda req: None, options=(), data="windows")
    try:
        cfg = {
            "name": "point_mass_frames",
            "path": str(tmp_path / "f"),
            "size": 4,
            "image_size": 16,
        }
        with pytest.raises(ValueError, match="loss 'tiny_windows' needs trajectories"):
            make_training_data(cfg, loss="tiny_windows", batch_size=2, progress=False)
        with pytest.raises(
            ValueError, match=r"loss must be one of \[.*'tiny_recon'.*\], got 'gan'"
        ):
            make_training_data(cfg, loss="gan", batch_size=2, progress=False)
    finally:
        unregister_loss_family("tiny_windows")
    assert not (tmp_path / "f").exists()  # refused before anything was generated


def test_register_configs_stores_each_registered_schema(tiny_families):
    from hydra.core.config_store import ConfigStore

    from trl_staterep.configs import register_configs

    register_configs("train_encoder")
    stored = ConfigStore.instance().list("model")
    for name in ("vae", "linearised", "vae_a", "contrastive", "tiny_recon"):
        assert f"schema_{name}.yaml" in stored


def test_builtin_families_defaults():
    """The registry reproduces the tables config.py used to hold (widths, depths, norms)."""
    assert encoder_family_names() == ("conv", "mlp", "resnet18", "siamese")
    img = {"latent_dim": 4, "image_size": 64}
    conv = EncoderConfig(family="conv", **img)
    assert (conv.width, conv.depth, conv.norm, conv.stochastic, conv.decoder_family) == (
        32,
        4,
        "none",
        True,
        "conv",
    )
    res = EncoderConfig(family="resnet18", decoder_family="conv", **img)
    assert (res.width, res.depth, res.norm) == (64, 4, "batch")
    assert (res.decoder_width, res.decoder_depth) == (32, 4)  # conv's defaults at 64 pixels
    sia = EncoderConfig(family="siamese", depth=5, **img)
    assert (sia.width, sia.depth, sia.stochastic, sia.output_activation, sia.decoder_family) == (
        32,
        2,
        False,
        "relu",
        "conv",
    )
    mlp = EncoderConfig(family="mlp", latent_dim=4, input_dim=8)
    assert (mlp.width, mlp.depth, mlp.decoder_family, mlp.decoder_output) == (256, 2, "mlp", "mean")
    with pytest.raises(ValueError, match="too small for resnet18 \\(needs >= 32\\)"):
        EncoderConfig(family="resnet18", latent_dim=4, image_size=16)
    with pytest.raises(ValueError, match="works with family='mlp' only"):
        EncoderConfig(family="conv", latent_dim=4, input_dim=8)
    assert loss_family("vae").data == "frames" and loss_family("linearised").data == "windows"


def test_import_registers_every_family_in_a_fresh_process():
    code = (
        "import trl_staterep\n"
        "from trl_staterep.modules.registry import encoder_family_names\n"
        "from trl_staterep.objectives.registry import loss_family_names\n"
        "print(sorted(encoder_family_names()), sorted(loss_family_names()))\n"
    )
    assert fresh_python(code).strip() == (
        "['conv', 'mlp', 'resnet18', 'siamese'] ['contrastive', 'linearised', 'vae', 'vae_a']"
    )


def test_encoder_family_lookup_error():
    with pytest.raises(ValueError, match=r"one of \['conv', 'mlp', 'resnet18', 'siamese'\]"):
        encoder_family("nope")
