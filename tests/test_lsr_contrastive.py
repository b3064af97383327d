"""ContrastiveLoss's ``batch_negatives`` option (recipes/lsr_box_stacking.py's Siamese study).

Known answers on hand-set codes (an identity encoder: the inputs are the codes), the
write-up's loss left unchanged at weight 0, a gradient that separates rolled pairs only when
the option is on, and refusals of bad weights.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from trl_staterep.objectives.contrastive import ContrastiveLoss


def _batch(z1, z2, action):
    return TensorDict(
        {
            "image1": torch.tensor(z1, dtype=torch.float32),
            "image2": torch.tensor(z2, dtype=torch.float32),
            "action": torch.tensor(action),
        },
        [len(action)],
    )


def test_zero_weight_is_the_writeup_loss_exactly():
    torch.manual_seed(0)
    td = _batch(torch.rand(6, 3).tolist(), torch.rand(6, 3).tolist(), [1, 0, 1, 0, 0, 1])
    for form in ("writeup", "hadsell"):
        base = ContrastiveLoss(nn.Identity(), form=form)(td)
        off = ContrastiveLoss(nn.Identity(), form=form, batch_negatives=0.0)(td)
        assert torch.equal(base["loss_contrastive"], off["loss_contrastive"])
        assert "distance_batch_negative" not in off.keys()


def test_rolled_pairs_add_the_dissimilar_term_known_answer():
    # Two no-action pairs. Pair 0: z1 = (0, 0), z2 = (1, 0): similar term 1/2 * 1 = 0.5.
    # Pair 1: both (0, 0): 0. Rolled by one, image1 of row i meets image2 of row i - 1:
    # row 0 meets (0, 0): squared distance 0, dissimilar term max(0, 0.5 - 0) = 0.5;
    # row 1 meets (1, 0): squared distance 1, term max(0, 0.5 - 1) = 0.
    # Weight 1: per pair (0.5 + 1/2 * 0.5, 0 + 0) -> mean 0.375.
    td = _batch([[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [0.0, 0.0]], [0, 0])
    assert ContrastiveLoss(nn.Identity())(td)["loss_contrastive"].item() == pytest.approx(0.25)
    out = ContrastiveLoss(nn.Identity(), batch_negatives=1.0)(td)
    assert out["loss_contrastive"].item() == pytest.approx(0.375)
    assert out["distance_batch_negative"].item() == pytest.approx(0.5)  # mean of 0 and 1
    # Weight 2 doubles the added part: (0.5 + 0.5) / 2.
    out2 = ContrastiveLoss(nn.Identity(), batch_negatives=2.0)(td)
    assert out2["loss_contrastive"].item() == pytest.approx(0.5)
    # Hadsell form, margin 1 on the distance, no normalisation: rolled row 0 adds
    # 1/2 * max(0, 1 - 0)^2 = 0.5, row 1 adds max(0, 1 - 1)^2 = 0: (0.5 + 0.5 + 0) / 2.
    had = ContrastiveLoss(nn.Identity(), form="hadsell", normalize=False, batch_negatives=1.0)
    assert had(td)["loss_contrastive"].item() == pytest.approx(0.5)


def test_a_collector_shaped_batch_gets_the_term_its_flat_form_gets():
    # Audit 22: on a [T, B] batch the rolled term was dropped without a word (and the
    # distance_batch_negative entry that out_keys lists was missing).
    torch.manual_seed(0)
    z1, z2 = torch.rand(2, 3, 4), torch.rand(2, 3, 4)
    td = TensorDict({"image1": z1, "image2": z2, "action": torch.zeros(2, 3)}, [2, 3])
    loss = ContrastiveLoss(nn.Identity(), batch_negatives=1.0)
    grid, flat = loss(td), loss(td.reshape(-1))
    assert sorted(grid.keys()) == sorted(loss.out_keys)
    for key in ("loss_contrastive", "distance_batch_negative"):
        assert torch.allclose(grid[key], flat[key])
    assert grid["loss_contrastive"] > ContrastiveLoss(nn.Identity())(td)["loss_contrastive"]
    # one pair: nothing to roll against; the entry is there, NaN like an absent pair type
    one = loss(td[0, :1])
    assert sorted(one.keys()) == sorted(loss.out_keys)
    assert torch.isnan(one["distance_batch_negative"])


def test_only_the_option_pushes_codes_of_different_rows_apart():
    # Two no-action pairs whose images share their codes: eq. 5 is at its minimum (zero
    # gradient); the rolled term meets row 0 with row 1's code, 0.1 away, and pushes them apart.
    def grad(weight):
        z1 = torch.tensor([[0.5, 0.5], [0.6, 0.5]], requires_grad=True)
        td = TensorDict(
            {
                "image1": z1,
                "image2": z1.detach().clone(),
                "action": torch.zeros(2, dtype=torch.long),
            },
            [2],
        )
        ContrastiveLoss(nn.Identity(), batch_negatives=weight)(td)["loss_contrastive"].backward()
        return z1.grad

    assert torch.count_nonzero(grad(0.0)) == 0
    g = grad(1.0)
    # Gradient descent moves row 0 (x = 0.5) to smaller x, away from 0.6, and row 1 to larger.
    assert g[0, 0] > 0 and g[1, 0] < 0


@pytest.mark.parametrize("bad", [-0.1, True, "0.5", float("nan")])
def test_bad_weights_are_refused_by_name(bad):
    with pytest.raises(ValueError, match="batch_negatives must be a number >= 0"):
        ContrastiveLoss(nn.Identity(), batch_negatives=bad)


def test_the_recipe_config_reaches_the_loss():
    from trl_staterep.modules import build_encoder
    from trl_staterep.training import make_loss

    enc = build_encoder({"family": "siamese", "latent_dim": 12, "image_size": 32})
    loss = make_loss(
        {"loss": "contrastive", "form": "writeup", "margin": 0.5, "batch_negatives": 0.25},
        enc,
        None,
    )
    assert isinstance(loss, ContrastiveLoss) and loss.batch_negatives == 0.25
