"""Encoder checkpoints that were damaged on disk fail on load with our message (issue 12.6, 16b)."""

from __future__ import annotations

import pytest
import torch

from trl_staterep.modules import (
    build_decoder,
    build_encoder,
    load_decoder,
    load_encoder,
    save_encoder,
)
from trl_staterep.modules.checkpoint import read_checkpoint

CFG = {"family": "conv", "latent_dim": 4, "image_size": 16, "width": 4}


def _flip_bytes_of(path, tensor: torch.Tensor) -> None:
    """Flip one byte inside ``tensor``'s stored data (the zip entry's CRC is not checked)."""
    raw = bytearray(path.read_bytes())
    data = tensor.detach().contiguous().view(torch.uint8).numpy().tobytes()
    at = raw.find(data)
    assert at > 0, "the tensor's bytes are stored verbatim"
    raw[at + 5] ^= 0x10
    path.write_bytes(bytes(raw))


def _largest(module) -> torch.Tensor:
    return max(module.state_dict().values(), key=lambda t: t.numel())


def test_flipped_weight_bytes_fail_on_load_naming_the_file(tmp_path):
    torch.manual_seed(0)
    enc, dec = build_encoder(CFG), build_decoder(CFG)
    path = save_encoder(tmp_path / "enc.pt", enc, decoder=dec)
    assert load_encoder(path).latent_dim == 4 and load_decoder(path) is not None
    _flip_bytes_of(path, _largest(enc))
    with pytest.raises(ValueError, match=r"enc\.pt: the encoder weights do not match the checksum"):
        load_encoder(path)
    path = save_encoder(tmp_path / "dec.pt", enc, decoder=dec)
    _flip_bytes_of(path, _largest(dec))
    with pytest.raises(ValueError, match=r"dec\.pt: the decoder weights do not match the checksum"):
        load_decoder(path)


def test_nonfinite_weights_without_a_checksum_fail_on_load(tmp_path):
    """A checkpoint written before the checksum (none stored) is still checked for NaN/inf."""
    enc = build_encoder(CFG)
    path = save_encoder(tmp_path / "old.pt", enc)
    payload = torch.load(path, weights_only=True)
    del payload["checksum"]
    assert load_encoder_from(payload, tmp_path / "old_ok.pt").latent_dim == 4
    key = next(k for k, v in payload["state_dict"].items() if v.is_floating_point())
    payload["state_dict"][key][0] = float("nan")
    torch.save(payload, tmp_path / "old.pt")
    with pytest.raises(ValueError, match=rf"old\.pt: the encoder weights hold NaN.*{key}"):
        load_encoder(tmp_path / "old.pt")


def load_encoder_from(payload, path):
    torch.save(payload, path)
    return load_encoder(path)


@pytest.mark.parametrize("content", [b"garbage" * 10, b"", None])
def test_garbage_checkpoint_gives_our_message(tmp_path, content):
    path = tmp_path / "enc.pt"
    if content is None:  # a truncated real checkpoint
        save_encoder(path, build_encoder(CFG))
        path.write_bytes(path.read_bytes()[:200])
    else:
        path.write_bytes(content)
    with pytest.raises(
        ValueError, match=r"enc\.pt is not a readable trl_staterep encoder checkpoint"
    ) as err:
        read_checkpoint(path)
    assert "weights_only" not in str(err.value)


def test_expected_config_with_null_fields_resolves_them_as_build_encoder_does(tmp_path):
    # Session 17 audit: a Hydra config's `null` (the family default) was compared literally,
    # so the very dict an encoder was built from failed its own checkpoint's check.
    cfg = {**CFG, "depth": None, "stochastic": None}
    path = save_encoder(tmp_path / "e.pt", build_encoder(cfg))
    assert load_encoder(path, expected_config=cfg).latent_dim == 4
    # null is the default, so a checkpoint of a non-default depth still mismatches it (and
    # the message gives the default null resolves to, audit 20)
    deep = save_encoder(tmp_path / "deep.pt", build_encoder({**CFG, "depth": 3}))
    with pytest.raises(ValueError, match=r"depth: expected 2, checkpoint has 3"):
        load_encoder(deep, expected_config=cfg)


def test_a_float64_encoder_and_decoder_come_back_float64(tmp_path):
    # Audit 19a: load rebuilt the modules from their config in float32 and copied the
    # float64 weights into them, without a word.
    torch.manual_seed(0)
    enc, dec = build_encoder(CFG).double().eval(), build_decoder(CFG).double().eval()
    path = save_encoder(tmp_path / "e.pt", enc, decoder=dec)
    payload = torch.load(path, weights_only=True)
    assert payload["dtype"] == "float64" and payload["decoder"]["dtype"] == "float64"
    back, back_dec = load_encoder(path), load_decoder(path)
    assert {p.dtype for p in back.parameters()} == {torch.float64}
    assert {p.dtype for p in back_dec.parameters()} == {torch.float64}
    x = torch.rand(2, 3, 16, 16, dtype=torch.float64)
    with torch.no_grad():
        assert torch.equal(back(x), enc(x))
    # a float32 encoder says so; a checkpoint written before the dtype was stored loads
    # as float32, as it always did
    f32 = save_encoder(tmp_path / "f.pt", build_encoder(CFG))
    assert torch.load(f32, weights_only=True)["dtype"] == "float32"
    del payload["dtype"]
    torch.save(payload, tmp_path / "old.pt")
    assert {p.dtype for p in load_encoder(tmp_path / "old.pt").parameters()} == {torch.float32}
    payload["dtype"] = "int64"
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError) as err:
        load_encoder(tmp_path / "bad.pt")
    assert err.value.args[0] == (
        f"{tmp_path / 'bad.pt'}: the stored encoder dtype 'int64' is not a floating torch "
        f"dtype name (e.g. 'float32')."
    )


def test_an_encoder_mixing_float_dtypes_is_refused_before_writing(tmp_path):
    enc = build_encoder(CFG)
    next(enc.parameters()).data = next(enc.parameters()).data.double()
    with pytest.raises(ValueError, match=r"^save_encoder: the encoder's floating weights mix "):
        save_encoder(tmp_path / "mixed.pt", enc)
    assert not (tmp_path / "mixed.pt").exists()


def test_expected_config_none_reports_the_default_it_resolves_to(tmp_path):
    # Audit 20: expected_config={"width": None} (the family default, as a Hydra null) was
    # reported as "width: expected None", not as the default the checkpoint was compared to.
    enc = build_encoder({"family": "conv", "latent_dim": 2, "image_size": 16, "width": 8})
    path = save_encoder(tmp_path / "enc.pt", enc)
    with pytest.raises(ValueError, match=r"width: expected 32, checkpoint has 8"):
        load_encoder(path, expected_config={"width": None})
    with pytest.raises(ValueError, match=r"width: expected 16, checkpoint has 8"):
        load_encoder(path, expected_config={"width": 16})
    assert load_encoder(path, expected_config={"width": 8, "depth": None}).latent_dim == 2
