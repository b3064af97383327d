"""trl_staterep.eval.linearised: known answers for the study's metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from trl_staterep.envs.point_mass import render_state
from trl_staterep.eval import progress_correlation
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


def test_a_perfectly_linear_latent_is_perfect_progress():
    rng = np.random.default_rng(0)
    trajs = []
    for length in (7, 12, 30):
        z0, zg = rng.normal(size=5), rng.normal(size=5)
        t = np.linspace(0.0, 1.0, length)[:, None]
        trajs.append(z0 + t * (zg - z0))
    pc = progress_correlation(trajs)
    assert pc["spearman_mean"] == pytest.approx(1.0)
    assert pc["falling_fraction_mean"] == 1.0
    for traj, d in zip(trajs, distance_curves(trajs), strict=True):
        # The distance falls linearly from |zg - z0| to 0.
        expected = np.linalg.norm(traj[-1] - traj[0]) * np.linspace(1.0, 0.0, len(traj))
        np.testing.assert_allclose(d, expected, atol=1e-12)


def test_a_latent_that_rises_before_it_falls_is_not():
    d = np.concatenate([np.linspace(1.0, 2.0, 10), np.linspace(2.0, 0.0, 10)])
    z = d[:, None] * np.ones((1, 3))  # distance to the origin (the last point's norm is 0)
    pc = progress_correlation([z])
    # 9 rising steps, one flat (2.0 twice), 9 falling.
    assert pc["falling_fraction_mean"] == pytest.approx(9 / 19)
    assert pc["spearman_mean"] < 0.9


def test_distance_curves_with_a_given_goal_and_images():
    imgs = torch.zeros(3, 2, 2)
    imgs[1] += 1.0
    curves = distance_curves([imgs], goal=[torch.ones(2, 2)])
    np.testing.assert_allclose(curves[0], [2.0, 0.0, 2.0])
    with pytest.raises(ValueError, match="goal"):
        distance_curves([np.zeros((3, 2))], goal=[np.zeros(3)])


def test_norm_statistics_of_a_shell_and_of_a_gaussian():
    rng = np.random.default_rng(1)
    shell = rng.normal(size=(500, 16))
    shell /= np.linalg.norm(shell, axis=1, keepdims=True)
    s = norm_statistics(3.0 * shell)
    assert s["mean"] == pytest.approx(3.0) and s["relative_spread"] < 1e-9
    g = norm_statistics(rng.normal(size=(50000, 8)))
    assert g["relative_spread"] == pytest.approx(g["gaussian_relative_spread"], abs=0.004)
    # Exact reference for d = 1: |x| is half-normal, sd/mean = sqrt(pi/2 - 1).
    assert norm_statistics(rng.normal(size=(10, 1)))["gaussian_relative_spread"] == pytest.approx(
        math.sqrt(math.pi / 2 - 1)
    )
    with pytest.raises(ValueError, match=r"\[N >= 2, d\]"):
        norm_statistics(np.zeros(4))


@pytest.mark.parametrize("size", [32, 64])
def test_locate_objects_reads_rendered_states(size):
    rng = np.random.default_rng(size)
    true, imgs = [], []
    for _ in range(6):
        mass, block = rng.uniform(-2.0, 2.0, 2), rng.uniform(-2.0, 2.0, 2)
        if np.linalg.norm(mass - block) < 1.0:
            continue
        true.append([*mass, *block])
        imgs.append(render_state(mass, block, 0.0, (5.0, 5.0), image_size=size))
    found = locate_objects(np.stack(imgs))
    pixel = 5.6 / size
    np.testing.assert_allclose(found, np.array(true), atol=pixel / 2)
    # Decoder outputs: float CHW in [0, 1] give the same answer.
    chw = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0
    np.testing.assert_allclose(locate_objects(chw), found, atol=1e-6)


def test_locate_objects_without_the_mass_gives_nan():
    img = render_state((0.0, 0.0), (1.0, 1.0), 0.0, (-1.0, -1.0), image_size=32, show_mass=False)
    found = locate_objects(img)
    assert np.isnan(found[:2]).all() and np.isfinite(found[2:]).all()
    with pytest.raises(ValueError, match="tolerance"):
        locate_objects(img, tolerance=-1.0)


def test_plan_state_error_known_answers():
    expert = np.zeros((5, 8))
    expert[:, 0] = np.linspace(0.0, 4.0, 5)  # the mass walks along x
    assert plan_state_error(expert, expert) == {
        "mass": 0.0,
        "block": 0.0,
        "total": 0.0,
        "valid": 1.0,
        "mass_valid": 1.0,
        "block_valid": 1.0,
    }
    plan = positions(expert).copy()
    plan[:, 3] += 1.0  # the block one unit off the expert's
    assert plan_state_error(plan, expert)["block"] == pytest.approx(1.0)
    # A plan at another resolution is compared at the same progress.
    short = resample_path(positions(expert), 3)
    assert plan_state_error(short, expert)["mass"] == pytest.approx(0.0)
    plan[1] = np.nan  # objects not found in one decoded image
    res = plan_state_error(plan, expert)
    assert res["valid"] == pytest.approx(0.8) and res["block"] == pytest.approx(1.0)
    # A decoder that draws the block but not the mass: the block is still scored.
    no_mass = positions(expert).copy()
    no_mass[:, 3] += 1.0
    no_mass[:, :2] = np.nan
    res = plan_state_error(no_mass, expert)
    assert np.isnan(res["mass"]) and res["block"] == pytest.approx(1.0)
    assert res["mass_valid"] == 0.0 and res["block_valid"] == 1.0 and res["valid"] == 0.0
    no_mass[2, 2:] = np.nan  # and the block lost in one image
    assert plan_state_error(no_mass, expert)["block_valid"] == pytest.approx(0.8)
    with pytest.raises(ValueError, match="plan_state_error"):
        plan_state_error(np.zeros((3, 5)), expert)


def test_contact_free_moves_known_answers():
    t = np.linspace(0.0, 1.0, 11)[:, None]
    # Pushing: the mass stays in contact behind the block and both move together.
    gap = CONTACT_DISTANCE - 0.05
    push = np.hstack([t - gap, 0 * t, t, 0 * t])
    assert contact_free_moves(push) == {
        "moves": 10,
        "invalid": 0,
        "invalid_fraction": 0.0,
        "steps": 10,
    }
    # The block slides on its own while the mass stays far away: every move is invalid.
    ghost = np.hstack([0 * t - 2.0, 0 * t, t, 0 * t])
    assert contact_free_moves(ghost)["invalid_fraction"] == 1.0
    # Nothing moves: no moves, nothing invalid.
    assert contact_free_moves(np.zeros((4, 8)))["moves"] == 0
    # A NaN point drops the two steps that touch it.
    ghost[5] = np.nan
    res = contact_free_moves(ghost)
    assert res["steps"] == 8 and res["invalid"] == 8
    with pytest.raises(ValueError, match="move_tolerance"):
        contact_free_moves(push, move_tolerance=float("nan"))
    with pytest.raises(ValueError, match=r"\[K, 8\] or \[K, 4\]"):
        contact_free_moves(np.zeros((4, 3)))


def test_push_count_counts_runs_of_block_motion():
    from trl_staterep.eval.linearised import push_count

    def path(block_x):
        return np.array([[5.0, 5.0, x, 0.0] for x in block_x])

    assert push_count(path([0.0, 0.0, 0.0])) == 0
    assert push_count(path([0.0, 0.1, 0.2, 0.3])) == 1  # moving from the first step
    assert push_count(path([0.0, 0.0, 0.1, 0.2, 0.2, 0.3, 0.3, 0.4])) == 3
    assert push_count(path([0.0, 0.01, 0.02])) == 0  # below the tolerance
    assert push_count(path([0.0, 0.01, 0.02]), move_tolerance=0.005) == 1
    states = np.zeros((4, 8))
    states[2:, 5] = 1.0  # 8-D states: block y jumps once
    assert push_count(states) == 1
    with pytest.raises(ValueError, match="states"):
        push_count(np.zeros((3, 5)))
