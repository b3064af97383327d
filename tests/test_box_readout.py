"""trl_staterep.eval.box_readout: the box-stacking state read-out and the plan scores.

Known answers: hand-made legal and illegal state sequences, and a read-out trained on rendered
frames that reads held-out rendered frames (another seed) correctly.
"""

from __future__ import annotations

import math

import pytest
import torch

from trl_staterep.envs.box_stacking import STATES
from trl_staterep.eval.box_readout import (
    BoxStateReadout,
    box_plan_scores,
    gaussian_blur,
    load_box_readout,
    marginal_move_legal_share,
    readout_frames,
    save_box_readout,
    step_kinds,
    train_box_readout,
)


def test_step_kinds_known_answers():
    assert step_kinds([(3, 1, 0), (3, 1, 0)]) == ["stay"]
    assert step_kinds([(3, 1, 0), (2, 1, 1)]) == ["move"]  # top box of column 0 onto column 2
    assert step_kinds([(3, 1, 0), (1, 1, 2)]) == ["illegal"]  # two moves at once
    assert step_kinds(torch.tensor([[0, 1, 3], [1, 0, 3], [1, 1, 2]])) == ["move", "move"]


def test_plan_scores_legal_plan():
    plan = [(3, 1, 0), (2, 1, 1), (1, 1, 2)]
    s = box_plan_scores([plan], [(3, 1, 0)], [(1, 1, 2)], expert=[plan])
    assert (s["start_recognised"], s["goal_recognised"], s["legal_step_share"]) == (1.0, 1.0, 1.0)
    assert (s["all_legal_plans"], s["valid_plans"], s["expert_state_match"]) == (1.0, 1.0, 1.0)
    assert s["stay_step_share"] == 0.0 and s["steps"] == 2 and s["plans"] == 1


def test_plan_scores_illegal_and_wrong_ends():
    legal = [(3, 1, 0), (3, 1, 0), (2, 1, 1)]  # a stay then a move: legal, start and goal right
    jump = [(3, 1, 0), (1, 1, 2), (1, 1, 2)]  # a two-move jump: illegal
    wrong_goal = [(3, 1, 0), (2, 1, 1), (2, 2, 0)]  # legal moves, but ends elsewhere
    s = box_plan_scores(
        [legal, jump, wrong_goal],
        starts=[(3, 1, 0)] * 3,
        goals=[(2, 1, 1), (1, 1, 2), (2, 1, 1)],
        expert=[[(3, 1, 0), (2, 1, 1), (2, 1, 1)]] * 3,
    )
    assert s["start_recognised"] == 1.0
    assert s["goal_recognised"] == pytest.approx(2 / 3)
    assert s["legal_step_share"] == pytest.approx(5 / 6)  # one illegal step of six
    assert s["stay_step_share"] == pytest.approx(2 / 6)
    assert s["all_legal_plans"] == pytest.approx(2 / 3)
    assert s["valid_plans"] == pytest.approx(1 / 3)  # only the first is legal end to end
    # expert match per plan: 2/3 (t=1 differs), 1/3 (only t=0), 2/3 (t=2 differs)
    assert s["expert_state_match"] == pytest.approx((2 / 3 + 1 / 3 + 2 / 3) / 3)
    assert s["per_plan"]["kinds"][1] == ["illegal", "stay"]
    assert s["move_legal_share"] == pytest.approx(3 / 4)  # changes: move, illegal, move, move
    assert s["valid_given_ends"] == pytest.approx(1 / 2)  # ends right: plans 0 and 1
    assert s["ends_recognised"] == pytest.approx(2 / 3)


def test_marginal_move_legal_share_known_answers():
    assert marginal_move_legal_share([(3, 1, 0), (2, 1, 1)]) == 1.0
    assert marginal_move_legal_share([(3, 1, 0), (1, 1, 2)]) == 0.0
    # ordered pairs of different states: 310-211 (2, one move), 310-112 (4, two moves),
    # 211-112 (4, one move: the top box of column 0 onto column 2)
    three = [(3, 1, 0), (2, 1, 1), (1, 1, 2), (1, 1, 2)]
    assert marginal_move_legal_share(three) == pytest.approx((2 + 4) / (2 + 4 + 4))
    assert math.isnan(marginal_move_legal_share([(3, 1, 0), (3, 1, 0)]))
    # the plan scores pool every plan's states
    s = box_plan_scores([[(3, 1, 0), (2, 1, 1)]], [(3, 1, 0)], [(2, 1, 1)])
    assert s["move_legal_share_marginal"] == 1.0


def test_plan_scores_stays_only():
    s = box_plan_scores([[(3, 1, 0), (3, 1, 0)]], [(3, 1, 0)], [(2, 1, 1)])
    assert s["all_legal_plans"] == 1.0 and s["valid_plans"] == 0.0  # legal, but goes nowhere
    assert math.isnan(s["move_legal_share"]) and math.isnan(s["valid_given_ends"])


def test_plan_scores_bad_input_names_the_argument():
    with pytest.raises(ValueError, match=r"starts\[0\]"):
        box_plan_scores([[(3, 1, 0), (2, 1, 1)]], [(3, 1, 1)], [(2, 1, 1)])
    with pytest.raises(ValueError, match="one length"):
        box_plan_scores([[(3, 1, 0), (2, 1, 1)]], [(3, 1, 0)] * 2, [(2, 1, 1)])
    with pytest.raises(ValueError, match="at least 2 states"):
        box_plan_scores([[(3, 1, 0)]], [(3, 1, 0)], [(3, 1, 0)])
    with pytest.raises(ValueError, match=r"expert\[0\]"):
        box_plan_scores([[(3, 1, 0), (2, 1, 1)]], [(3, 1, 0)], [(2, 1, 1)], expert=[[(3, 1, 0)]])
    with pytest.raises(ValueError, match=r"states\[1\]"):
        step_kinds([(3, 1, 0), (4, 0, 0)])


def test_readout_frames_labels_and_seeding():
    a = readout_frames(2, image_size=16, views=("front", "left"), seed=3)
    b = readout_frames(2, image_size=16, views=("front", "left"), seed=3)
    assert a["images"].shape == (12 * 2 * 2, 16, 16, 3) and a["images"].dtype == torch.uint8
    assert torch.equal(a["images"], b["images"])
    assert a["labels"].tolist()[:4] == [0, 0, 1, 1] and a["views"].tolist()[-1] == 1
    assert torch.bincount(a["labels"]).tolist() == [4] * 12
    with pytest.raises(ValueError, match="per_state"):
        readout_frames(0, image_size=16)


def test_readout_module_shapes_and_errors():
    torch.manual_seed(0)
    m = BoxStateReadout(16, width=4)
    x = torch.zeros(5, 16, 16, 3, dtype=torch.uint8)
    assert m(x).shape == (5, 12)
    pred = m.predict(x)
    assert pred.shape == (5, 3) and all(tuple(s) in STATES for s in pred.tolist())
    assert torch.allclose(
        m.predict_proba(x.permute(0, 3, 1, 2).float() / 255).sum(-1), torch.ones(5)
    )
    with pytest.raises(ValueError, match="16x16"):
        m(torch.zeros(2, 3, 32, 32))
    with pytest.raises(ValueError, match=r"\[N, H, W, 3\]"):
        m(torch.zeros(2, 16, 16, dtype=torch.uint8))
    with pytest.raises(ValueError, match="image_size"):
        BoxStateReadout(8)


def test_gaussian_blur_keeps_constants_and_mean():
    x = torch.full((1, 3, 8, 8), 0.3)
    assert torch.allclose(gaussian_blur(x, 1.0), x)
    y = torch.zeros(1, 1, 9, 9)
    y[0, 0, 4, 4] = 1.0
    b = gaussian_blur(y, 1.0)
    assert b.sum() == pytest.approx(1.0, abs=1e-5) and b[0, 0, 4, 4] < 0.5
    assert torch.equal(gaussian_blur(y, 0.0), y)


def test_train_box_readout_bad_arguments():
    with pytest.raises(ValueError, match="test_seed"):
        train_box_readout(image_size=16, seed=1, test_seed=1)
    with pytest.raises(ValueError, match="blur_sigmas"):
        train_box_readout(image_size=16, blur_sigmas=[-1.0])


@pytest.mark.slow
def test_readout_reads_held_out_rendered_frames(tmp_path):
    """Known answer: trained on rendered frames, it reads frames of an unseen seed correctly."""
    model, info = train_box_readout(
        image_size=16,
        views=("front",),
        train_per_state=60,
        test_per_state=5,
        steps=600,
        batch_size=32,
        width=16,
        seed=0,
    )
    assert info["test_frames"] == 60 and info["train_frames"] == 720
    assert info["test_accuracy"] >= 0.9, info["test_accuracy_per_state"]
    held = readout_frames(3, image_size=16, views=("front",), seed=555)
    truth = torch.tensor([STATES[i] for i in held["labels"].tolist()])
    assert (model.predict(held["images"]) == truth).all(-1).float().mean() >= 0.9
    save_box_readout(tmp_path / "r.pt", model, info)
    again, info2 = load_box_readout(tmp_path / "r.pt")
    assert torch.equal(again.predict(held["images"]), model.predict(held["images"]))
    assert info2["test_accuracy"] == info["test_accuracy"]
