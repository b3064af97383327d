"""A device the process cannot use is refused where it is asked for, naming the setting.

Torch itself only fails at the first tensor moved there (``AssertionError: Torch not compiled
with CUDA enabled`` on a CPU build), after the env and the models are built.
"""

from __future__ import annotations

import pytest
import torch

from trl_staterep.modules import build_encoder
from trl_staterep.rl.config import resolve_device
from trl_staterep.transforms import EncoderTransform
from trl_staterep.validation import check_device


def test_usable_devices_pass_and_auto_picks_one():
    assert check_device("device", "cpu") == torch.device("cpu")
    assert check_device("device", torch.device("cpu")) == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")


def test_a_malformed_device_names_the_setting():
    with pytest.raises(
        ValueError, match=r"^EncoderTransform: device must be a torch device .* 'gpu'"
    ):
        EncoderTransform(
            build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3}), device="gpu"
        )
    with pytest.raises(ValueError, match=r"^device must be a torch device"):
        resolve_device("gpu0")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_cuda_is_a_clear_error():
    enc = build_encoder({"family": "mlp", "latent_dim": 2, "input_dim": 3})
    with pytest.raises(
        ValueError, match=r"EncoderTransform: device='cuda', but this torch has no usable CUDA"
    ):
        EncoderTransform(enc, device="cuda")
    with pytest.raises(
        ValueError, match=r"^device='cuda:1', but this torch has no usable CUDA .* use 'cpu'"
    ):
        resolve_device("cuda:1")
    # the encoder was not moved or changed by the refused call
    assert next(enc.parameters()).device.type == "cpu"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_a_cuda_index_past_the_last_device_is_refused():
    with pytest.raises(ValueError, match="CUDA device"):
        check_device("device", f"cuda:{torch.cuda.device_count()}")
