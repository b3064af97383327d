"""Known answers for trl_staterep.eval.linearised that the mutation run (tools/mutation.py) asked for.

Each test pins a value, a boundary or a message that a one-line change in the module would
alter; results/mutation.md names the mutants each one kills. Expected values are worked out
by hand in the comments, not with the module's own helpers.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from trl_staterep.envs.point_mass import ARENA_HALF_EXTENT, BLOCK_COLOR, MASS_COLOR
from trl_staterep.eval.linearised import (
    CONTACT_DISTANCE,
    contact_free_moves,
    distance_curves,
    locate_objects,
    norm_statistics,
    plan_state_error,
    positions,
    resample_path,
)

# An 8-D state whose every column differs: mass (1, 2), velocities 3, 4, block (5, 6), 7, 8.
STATE = np.arange(1.0, 9.0)


# --------------------------------------------------------------------------- positions
def test_positions_picks_columns_0_1_4_5_for_any_batch_shape():
    assert positions(STATE).tolist() == [1.0, 2.0, 5.0, 6.0]
    batched = positions(np.tile(STATE, (2, 4, 1)))  # [2, 4, 8]: shape[1] == 4, shape[-1] == 8
    assert batched.shape == (2, 4, 4) and (batched == [1.0, 2.0, 5.0, 6.0]).all()
    four = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]])
    assert positions(four).tolist() == four.tolist()  # already positions: unchanged
    with pytest.raises(ValueError) as err:
        positions(np.zeros((2, 5)))
    assert err.value.args[0] == (
        "positions: states must be [..., 8] (PointMassPush observations) or [..., 4] "
        "(positions), got [2, 5]"
    )
    with pytest.raises(ValueError, match=r"^states: contains NaN or inf$"):
        positions(np.full(8, np.nan))


# --------------------------------------------------------------------------- resample_path
def test_resample_path_known_points_and_lengths():
    two = np.array([[0.0, 10.0], [2.0, 30.0]])
    np.testing.assert_array_equal(resample_path(two, 3), [[0.0, 10.0], [1.0, 20.0], [2.0, 30.0]])
    np.testing.assert_array_equal(resample_path(two, 1), [[0.0, 10.0]])  # progress 0 only
    three = np.array([[0.0], [1.0], [4.0]])  # [3, 1]: progress 0, 0.5, 1
    np.testing.assert_allclose(resample_path(three, 5), [[0.0], [0.5], [1.0], [2.5], [4.0]])
    # A single point is a path too: every progress maps to it.
    np.testing.assert_array_equal(resample_path(np.array([[5.0, -1.0]]), 3), [[5.0, -1.0]] * 3)


def test_resample_path_errors_name_the_argument():
    for bad in (np.zeros(3), np.zeros((0, 2)), np.zeros((2, 2, 1))):
        with pytest.raises(ValueError) as err:
            resample_path(bad, 2)
        assert err.value.args[0] == (
            f"resample_path: path must be [T >= 1, D], got {list(bad.shape)}"
        )
    for num in (0, -1, 2.5, True):
        with pytest.raises(ValueError) as err:
            resample_path(np.zeros((2, 1)), num)
        assert err.value.args[0] == f"resample_path: num must be an int >= 1, got {num!r}"
    # a numpy count is an int (audit 19)
    assert resample_path(np.array([[0.0], [2.0]]), np.int64(3)).ravel().tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(ValueError, match=r"^path: contains NaN or inf$"):
        resample_path(np.array([[np.inf]]), 2)


# --------------------------------------------------------------------------- plan_state_error
def test_plan_state_error_reads_the_positions_of_8d_plans():
    expert = np.zeros((2, 4))
    plan = np.tile(STATE, (2, 1))  # mass (1, 2), block (5, 6) at both points
    res = plan_state_error(plan, expert)
    assert res["mass"] == pytest.approx(math.sqrt(5.0))  # |(1, 2)|
    assert res["block"] == pytest.approx(math.sqrt(61.0))  # |(5, 6)|
    assert res["total"] == pytest.approx((math.sqrt(5.0) + math.sqrt(61.0)) / 2)
    # Tensors (float32, even with requires_grad) and plain lists give the same answer.
    t = torch.tensor(plan, dtype=torch.float32, requires_grad=True)
    assert plan_state_error(t, expert)["block"] == pytest.approx(math.sqrt(61.0))
    assert plan_state_error(plan.tolist(), expert.tolist()) == res
    # None in a list is a missing point, like NaN.
    holed = [[None] * 4, [1.0, 2.0, 5.0, 6.0]]
    assert plan_state_error(holed, expert)["valid"] == 0.5


def test_plan_state_error_shape_message_and_all_missing_plan():
    with pytest.raises(ValueError) as err:
        plan_state_error(np.zeros((3, 5)), np.zeros((2, 4)))
    assert err.value.args[0] == (
        "plan_state_error: plan and expert must be [K, 8|4] and [T, 8|4], got [3, 5] and [2, 4]"
    )
    res = plan_state_error(np.full((2, 4), np.nan), np.zeros((2, 4)))
    assert res["valid"] == 0.0 and all(math.isnan(res[k]) for k in ("mass", "block", "total"))


# --------------------------------------------------------------------------- contact_free_moves
def _path(*rows) -> np.ndarray:
    return np.array(rows, dtype=np.float64)


def test_contact_free_moves_reads_the_positions_of_8d_paths():
    # Mass at (1, 2) far from the block; the block (columns 4, 5) jumps by (0, 1) in y.
    a, b = STATE.copy(), STATE.copy()
    a[4:6] = (5.0, 6.0)
    b[4:6] = (5.0, 7.0)
    b[[2, 3, 6, 7]] = -9.0  # velocities differ: they must not count as positions
    res = contact_free_moves(_path(a, b))
    assert res == {"moves": 1, "invalid": 1, "invalid_fraction": 1.0, "steps": 1}
    # The mass sitting on the block's y (column 1 vs 5): in contact, so the move is valid.
    a[:2], b[:2] = (5.0, 6.0), (5.0, 7.0)
    assert contact_free_moves(_path(a, b))["invalid"] == 0
    # Column 0 (mass x) is read: the mass far away in x only makes it contact-free.
    a[0] = b[0] = -5.0
    assert contact_free_moves(_path(a, b))["invalid"] == 1


def test_contact_free_moves_gap_uses_both_block_coordinates():
    # Block at (0, 0.6), mass at the origin: gap 0.6 < 0.69 + 0.1, in contact. A gap that
    # took the block's y for both coordinates would be |(-0.6, -0.6)| = 0.85: contact-free.
    path = _path([0.0, 0.0, 0.0, 0.6], [0.0, 0.0, 0.0, 0.7])
    assert contact_free_moves(path, move_tolerance=0.05, contact_margin=0.1)["invalid"] == 0
    far = _path([0.0, 0.0, 2.0, 1.0], [0.0, 0.0, 2.0, 1.2])
    assert contact_free_moves(far, move_tolerance=0.05)["invalid"] == 1


def test_contact_free_moves_boundaries_are_strict():
    c = CONTACT_DISTANCE
    # Gap exactly CONTACT_DISTANCE + 0 at both ends: not contact-free ("exceeds").
    at_gap = _path([0.0, 0.0, c, 0.0], [0.0, 0.0, 0.0, c])
    assert np.linalg.norm(at_gap[:, 2:], axis=1).tolist() == [c, c]  # the premise, exactly
    res = contact_free_moves(at_gap, contact_margin=0.0)
    assert res["moves"] == 1 and res["invalid"] == 0
    # A displacement of exactly move_tolerance is no move.
    step = _path([-2.0, 0.0, 0.0, 0.0], [-2.0, 0.0, 0.5, 0.0])
    assert contact_free_moves(step, move_tolerance=0.5)["moves"] == 0
    assert contact_free_moves(step, move_tolerance=0.25)["moves"] == 1


def test_contact_free_moves_default_margin_and_tolerance():
    # Gap 0.69 + 0.5: free under the default margin 0.1, not under a margin of 1.
    g = CONTACT_DISTANCE + 0.5
    path = _path([0.0, 0.0, g, 0.0], [0.0, 0.0, 0.0, g])
    assert contact_free_moves(path)["invalid"] == 1
    assert contact_free_moves(path, contact_margin=1.0)["invalid"] == 0
    # The default move tolerance 0.02: a shift of 0.03 moves, 0.01 does not.
    for shift, moves in ((0.03, 1), (0.01, 0)):
        p = _path([-2.0, 0.0, 0.0, 0.0], [-2.0, 0.0, shift, 0.0])
        assert contact_free_moves(p)["moves"] == moves


def test_contact_free_moves_counts_each_step_on_its_own():
    far = -3.0
    path = _path(
        [0.0, 0.0, 0.5, 0.0],  # step 0: in contact at the start -> valid move
        [far, 0.0, 1.0, 0.0],  # step 1: free at both ends, block moves -> invalid
        [far, 0.0, 1.5, 0.0],  # step 2: block stays -> no move
        [far, 0.0, 1.5, 0.0],
    )
    res = contact_free_moves(path, move_tolerance=0.1)
    assert res == {"moves": 2, "invalid": 1, "invalid_fraction": 0.5, "steps": 3}
    still = contact_free_moves(np.zeros((4, 8)))
    assert still == {"moves": 0, "invalid": 0, "invalid_fraction": 0.0, "steps": 3}


def test_contact_free_moves_inputs_and_messages():
    path = _path([-2.0, 0.0, 0.0, 0.0], [-2.0, 0.0, 0.5, 0.0])
    t = torch.tensor(path, requires_grad=True)
    assert contact_free_moves(t)["invalid"] == 1
    assert contact_free_moves([[-2, 0, 0, 0], [-2, 0, 1, 0]])["invalid"] == 1  # ints
    holed = [[-2.0, 0.0, 0.0, 0.0], [None] * 4, [-2.0, 0.0, 1.0, 0.0]]
    assert contact_free_moves(holed)["steps"] == 0
    for name in ("move_tolerance", "contact_margin"):
        with pytest.raises(ValueError) as err:
            contact_free_moves(path, **{name: -0.01})
        assert err.value.args[0] == (
            f"contact_free_moves: {name} must be a finite number >= 0.0, got -0.01"
        )
    # A margin given is used (not replaced by its lower bound 0).
    g = CONTACT_DISTANCE + 0.05
    close = _path([0.0, 0.0, g, 0.0], [0.0, 0.0, 0.0, g])
    assert contact_free_moves(close, contact_margin=0.0)["invalid"] == 1
    assert contact_free_moves(close, contact_margin=0.1)["invalid"] == 0
    with pytest.raises(ValueError) as err:
        contact_free_moves(np.zeros((4, 3)))
    assert err.value.args[0] == "contact_free_moves: path must be [K, 8] or [K, 4], got [4, 3]"


# --------------------------------------------------------------------------- distance_curves
def test_distance_curves_inputs_goals_and_messages():
    z = np.array([[3.0, 4.0], [0.0, 0.0]])
    for traj in (z, torch.tensor(z)):  # one array: a list of one curve
        curves = distance_curves(traj)
        assert len(curves) == 1 and curves[0].tolist() == [5.0, 0.0]
    # Goals given per trajectory (an array [N, D] works like a list).
    out = distance_curves([z, z], goal=np.array([[3.0, 0.0], [0.0, 4.0]]))
    assert [c.tolist() for c in out] == [[4.0, 3.0], [3.0, 4.0]]
    with pytest.raises(ValueError) as err:
        distance_curves([z, np.zeros((0, 2))])
    assert err.value.args[0] == "distance_curves: trajectories[1] must be [T, ...] with T >= 1"
    with pytest.raises(ValueError) as err:
        distance_curves([np.float64(1.0)])
    assert err.value.args[0] == "distance_curves: trajectories[0] must be [T, ...] with T >= 1"
    with pytest.raises(ValueError) as err:
        distance_curves([z], goal=[np.zeros(3)])
    assert err.value.args[0] == "distance_curves: goal[0] has 3 values, the trajectory's steps 2"
    with pytest.raises(ValueError, match=r"^trajectories\[1\]: contains NaN or inf$"):
        distance_curves([z, np.full((2, 2), np.nan)])
    with pytest.raises(ValueError, match=r"^goal\[0\]: contains NaN or inf$"):
        distance_curves([z], goal=[np.array([np.nan, 0.0])])


# --------------------------------------------------------------------------- norm_statistics
def test_norm_statistics_known_moments():
    # Norms 1, 1, 4 (1-D codes): mean 2, centred (-1, -1, 2), variance 2,
    # skew (-1 - 1 + 8) / 3 / 2**1.5, excess kurtosis (1 + 1 + 16) / 3 / 4 - 3 = -1.5.
    s = norm_statistics(np.array([[1.0], [-1.0], [4.0]]))
    assert s["dim"] == 1
    assert s["mean"] == pytest.approx(2.0) and s["std"] == pytest.approx(math.sqrt(2.0))
    assert s["relative_spread"] == pytest.approx(math.sqrt(2.0) / 2.0)
    assert s["skew"] == pytest.approx(2.0 / 2.0**1.5)
    assert s["excess_kurtosis"] == pytest.approx(-1.5)
    # d = 2: |x| is Rayleigh, E|x| = sqrt(pi / 2), Var = 2 - pi / 2.
    two = norm_statistics(np.array([[3.0, 4.0], [0.0, 1.0]]))
    assert two["dim"] == 2
    assert two["gaussian_relative_spread"] == pytest.approx(math.sqrt(4.0 / math.pi - 1.0))
    # d = 3: E|x| = 2 sqrt(2 / pi), Var = 3 - 8 / pi.
    three = norm_statistics(np.eye(3))
    assert three["gaussian_relative_spread"] == pytest.approx(
        math.sqrt(3.0 - 8.0 / math.pi) / (2.0 * math.sqrt(2.0 / math.pi))
    )


def test_norm_statistics_degenerate_inputs():
    same = norm_statistics(np.array([[3.0, 4.0], [0.0, 5.0]]))  # both norms 5: no spread
    assert same["std"] == 0.0 and same["relative_spread"] == 0.0
    assert math.isnan(same["skew"]) and math.isnan(same["excess_kurtosis"])
    zero = norm_statistics(np.zeros((3, 2)))
    assert zero["mean"] == 0.0 and math.isnan(zero["relative_spread"])
    for bad in (np.zeros(4), np.zeros((1, 3)), np.zeros((2, 2, 2))):
        with pytest.raises(ValueError) as err:
            norm_statistics(bad)
        assert err.value.args[0] == (
            f"norm_statistics: latents must be [N >= 2, d], got {list(bad.shape)}"
        )
    with pytest.raises(ValueError, match=r"^latents: contains NaN or inf$"):
        norm_statistics(np.array([[1.0], [np.inf]]))


# --------------------------------------------------------------------------- locate_objects
FLOOR = (236, 234, 228)


def _pixel_centre(row: int, col: int, size: int) -> tuple[float, float]:
    # Pixel (row, col) covers [col, col + 1] * 5.6 / size - 2.8 in x, rows grow downwards.
    px = 2.0 * ARENA_HALF_EXTENT / size
    return (col + 0.5) * px - ARENA_HALF_EXTENT, ARENA_HALF_EXTENT - (row + 0.5) * px


def test_locate_objects_single_pixels_map_to_their_centres():
    size = 8
    img = np.full((size, size, 3), FLOOR, dtype=np.uint8)
    img[1, 6] = MASS_COLOR
    img[5, 2] = BLOCK_COLOR
    found = locate_objects(img)
    assert found.shape == (4,)
    np.testing.assert_allclose(found, [*_pixel_centre(1, 6, size), *_pixel_centre(5, 2, size)])
    batch = locate_objects(np.stack([img, img[:, ::-1]]))  # [2, H, W, 3] -> [2, 4]
    assert batch.shape == (2, 4)
    np.testing.assert_allclose(batch[1], [*_pixel_centre(1, 1, size), *_pixel_centre(5, 5, size)])
    # Float CHW decoder output in [0, 1] and a tensor give the same.
    chw = torch.from_numpy(img).permute(2, 0, 1).float()[None] / 255.0
    np.testing.assert_allclose(locate_objects(chw)[0], found, atol=1e-9)


def test_locate_objects_weights_pixels_by_closeness_and_default_tolerance():
    size = 4
    img = np.full((size, size, 3), FLOOR, dtype=np.uint8)
    img[0, 0] = MASS_COLOR  # weight 1
    off = np.array(MASS_COLOR, dtype=np.int64)
    off[2] -= 30  # colour distance 30: weight 1 - 30 / 60 = 0.5 under the default tolerance
    img[3, 3] = off
    x0, y0 = _pixel_centre(0, 0, size)
    x1, y1 = _pixel_centre(3, 3, size)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the missing block is NaN without a 0 / 0 warning
        found = locate_objects(img)
    np.testing.assert_allclose(found[:2], [(x0 + 0.5 * x1) / 1.5, (y0 + 0.5 * y1) / 1.5])
    assert np.isnan(found[2:]).all()  # no red pixel: NaN
    # tolerance 30: the off pixel is at the limit (weight 0), only the exact one counts.
    np.testing.assert_allclose(locate_objects(img, tolerance=30.0)[:2], [x0, y0])
    with pytest.raises(ValueError) as err:
        locate_objects(img, tolerance=-1.0)
    assert err.value.args[0] == "locate_objects: tolerance must be a finite number >= 0.0, got -1.0"


def test_locate_objects_zero_tolerance_takes_the_exact_colour_only():
    img = np.full((4, 4, 3), FLOOR, dtype=np.uint8)
    img[2, 1] = MASS_COLOR
    near = np.array(MASS_COLOR)
    near[0] -= 1
    img[0, 0] = near
    found = locate_objects(img, tolerance=0.0)
    # Only the exact colour counts (the tolerance is floored at 1e-9, not divided by 0).
    np.testing.assert_allclose(found[:2], _pixel_centre(2, 1, 4))
    assert np.isnan(found[2:]).all()


def test_locate_objects_shape_errors():
    with pytest.raises(ValueError) as err:
        locate_objects(np.zeros((4, 4), dtype=np.uint8))
    assert err.value.args[0] == (
        "locate_objects: images must be [N, H, W, 3] or [N, 3, H, W], got (4, 4)"
    )
    with pytest.raises(ValueError) as err:
        locate_objects(np.zeros((1, 4, 4, 3), dtype=np.float32))  # float but HWC
    assert err.value.args[0] == "locate_objects: float images must be [N, 3, H, W] in [0, 1]"
    with pytest.raises(ValueError) as err:
        locate_objects(np.zeros((1, 4, 6, 3), dtype=np.uint8))
    assert err.value.args[0] == "locate_objects: images must be square RGB, got (1, 4, 6, 3)"
    with pytest.raises(ValueError) as err:
        locate_objects(np.zeros((1, 4, 4, 4), dtype=np.uint8))
    assert err.value.args[0] == "locate_objects: images must be square RGB, got (1, 4, 4, 4)"


def test_distance_curves_of_scalar_steps_and_of_a_single_step():
    # [T] trajectories are T scalar steps; a single step is its own goal.
    assert distance_curves([np.array([3.0, 1.0, 0.5])])[0].tolist() == [2.5, 0.5, 0.0]
    assert distance_curves([np.ones((1, 2))])[0].tolist() == [0.0]
    assert distance_curves(np.array([[1.0], [4.0]]), goal=[np.zeros(1)])[0].tolist() == [1.0, 4.0]


def test_locate_objects_fractional_colour_distances_of_float_images():
    # Float (decoder) images give colour distances below 1: the tolerance is used as given
    # (only floored at 1e-9). One exact mass pixel (weight 1), one 0.5 away (weight
    # 1 - 0.5 / 0.8 = 0.375 at tolerance 0.8).
    size = 4
    rgb = np.tile(np.array(FLOOR, dtype=np.float64), (size, size, 1))
    rgb[0, 0] = MASS_COLOR
    rgb[3, 3] = np.array(MASS_COLOR, dtype=np.float64) + (0.5, 0.0, 0.0)
    chw = torch.from_numpy(rgb / 255.0).permute(2, 0, 1)[None].requires_grad_()
    x0, y0 = _pixel_centre(0, 0, size)
    x1, y1 = _pixel_centre(3, 3, size)
    found = locate_objects(chw, tolerance=0.8)[0]
    w = 1.0 - 0.5 / 0.8
    np.testing.assert_allclose(found[:2], [(x0 + w * x1) / (1 + w), (y0 + w * y1) / (1 + w)])


def test_inputs_become_float64_and_degenerate_norms_give_nan_without_warnings():
    assert positions(list(range(8))).dtype == np.float64
    assert resample_path([[0], [3]], 4).tolist() == [[0.0], [1.0], [2.0], [3.0]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # std 0: NaN moments, not 0 / 0
        same = norm_statistics(np.array([[3.0, 4.0], [0.0, 5.0]]))
    assert math.isnan(same["skew"]) and math.isnan(same["excess_kurtosis"])


def test_norm_statistics_moments_are_scale_free_below_one():
    # Norms 0.1, 0.1, 0.4 (the 1, 1, 4 case scaled by 0.1): std 0.14 and mean 0.2, both < 1.
    s = norm_statistics(np.array([[0.1], [-0.1], [0.4]]))
    assert s["mean"] == pytest.approx(0.2) and s["std"] == pytest.approx(0.1 * math.sqrt(2.0))
    assert s["relative_spread"] == pytest.approx(math.sqrt(2.0) / 2.0)
    assert s["skew"] == pytest.approx(2.0 / 2.0**1.5)
    assert s["excess_kurtosis"] == pytest.approx(-1.5)


def test_plan_state_error_block_error_against_a_moving_expert_block():
    # Expert: the block goes from (1, 2) to (3, 6); the plan's block sits at (1, 2) throughout.
    expert = np.array([[0.0, 0.0, 1.0, 2.0], [0.0, 0.0, 3.0, 6.0]])
    plan = np.array([[0.0, 0.0, 1.0, 2.0], [0.0, 0.0, 1.0, 2.0]])
    # Errors 0 and |(2, 4)| = sqrt(20): mean sqrt(20) / 2.
    res = plan_state_error(plan, expert)
    assert res["block"] == pytest.approx(math.sqrt(20.0) / 2) and res["mass"] == 0.0


def test_distance_curves_need_one_goal_per_trajectory():
    """An audit: two trajectories and one goal raised a bare IndexError; an extra goal was
    ignored."""
    import numpy as np

    from trl_staterep.eval.linearised import distance_curves

    z = np.stack([np.arange(4.0), np.zeros(4)], 1)
    assert distance_curves(z, goal=np.array([3.0, 0.0]))[0].tolist() == [3.0, 2.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="one entry per trajectory \\(2\\), got 1"):
        distance_curves([z, z], goal=[np.zeros(2)])
    with pytest.raises(ValueError, match="one entry per trajectory \\(1\\), got 2"):
        distance_curves([z], goal=[np.zeros(2), np.zeros(2)])
