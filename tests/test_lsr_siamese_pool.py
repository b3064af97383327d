"""The Siamese encoder's ``pool`` option (recipes/lsr_box_stacking.py's Siamese study).

Write-up 002's ``MaxPool(7x7)`` as torch sizes it drops the map's last ``size mod 7`` rows
and columns: at 64 px the net never sees image pixels 54-63. ``pool="ceil"`` sees them all.
Checked by the input gradient (which pixels can change the code), on tiny widths.
"""

from __future__ import annotations

import pytest
import torch

from trl_staterep.modules import build_encoder
from trl_staterep.modules.siamese import SiameseEncoder


def _seen(trunk: SiameseEncoder, size: int) -> tuple[int, int]:
    """The last image column and row that can reach the trunk's output.

    Positive weights, no biases: a lit column (or row) on a black image gives a non-zero
    output exactly when some output window sees it.
    """
    with torch.no_grad():
        for module in trunk.modules():
            if isinstance(module, torch.nn.Conv2d):
                module.weight.abs_()
                module.bias.zero_()
        last = []
        for axis in (3, 2):
            lit = []
            for k in range(size):
                x = torch.zeros(1, 3, size, size)
                x.select(axis, k).fill_(1.0)
                if trunk(x).abs().sum() > 0:
                    lit.append(k)
            assert lit == list(range(lit[-1] + 1))  # no blind gap before the last seen pixel
            last.append(lit[-1])
    return last[0], last[1]


@pytest.mark.parametrize(("size", "flatten_last", "features"), [(64, 53, 3 * 3), (32, 25, 1)])
def test_default_pool_is_blind_past_the_last_full_window(size, flatten_last, features):
    floor = SiameseEncoder(size, width=2)
    assert floor.out_features == 4 * features  # 2 * width channels
    assert _seen(floor, size) == (flatten_last, flatten_last)


@pytest.mark.parametrize("size", [32, 64, 100])
def test_ceil_pool_sees_the_whole_image(size):
    ceil = SiameseEncoder(size, width=2, pool="ceil")
    assert _seen(ceil, size) == (size - 1, size - 1)


def test_ceil_pool_through_the_config_and_refusals():
    enc = build_encoder(
        {"family": "siamese", "latent_dim": 3, "image_size": 64, "width": 2, "pool": "ceil"}
    )
    assert enc(torch.rand(2, 3, 64, 64)).shape == (2, 3)
    assert enc.trunk.out_features == 4 * 4 * 4  # a 4x4 map at 64 px (3x3 without ceil)
    with pytest.raises(ValueError, match="pool"):
        SiameseEncoder(64, pool="avg")
    with pytest.raises(ValueError, match="pool"):
        build_encoder({"family": "siamese", "latent_dim": 3, "image_size": 64, "pool": "max"})


def test_study_heads_linear_and_normalised_codes():
    """The session-10 study's Siamese heads: ``output_activation="none"`` (a linear FC, not the
    write-up's FC(12, relu)) gives signed codes, ``normalize=True`` unit-norm ones (the follow-up
    code's embedding, which the roadmap then clusters; the Hadsell loss's own normalisation
    alone would leave the codes the roadmap sees unnormalised)."""
    torch.manual_seed(0)
    base = {"family": "siamese", "latent_dim": 6, "image_size": 64, "width": 2, "pool": "ceil"}
    x = torch.rand(8, 3, 64, 64)
    relu = build_encoder(base)
    assert relu.config["output_activation"] == "relu" and (relu(x) >= 0).all()
    linear = build_encoder({**base, "output_activation": "none"})
    assert (linear(x) < 0).any()
    unit = build_encoder({**base, "output_activation": "none", "normalize": True})
    assert torch.allclose(unit(x).norm(dim=-1), torch.ones(8), atol=1e-5)
    with pytest.raises(ValueError, match="output_activation"):
        build_encoder({**base, "output_activation": "linear"})
