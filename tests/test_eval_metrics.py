"""Known-answer tests for the representation metrics in trl_staterep.eval.representation."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr

from trl_staterep.eval.representation import (
    ground_truth_correlation,
    knn_mse,
    linear_probe_r2,
    progress_correlation,
)


def brute_knn_mse(z: np.ndarray, s: np.ndarray, k: int) -> float:
    errs = []
    for i in range(len(z)):
        d = np.linalg.norm(z - z[i], axis=1)
        d[i] = np.inf
        nn_idx = np.argsort(d, kind="stable")[:k]
        errs.append(np.mean(np.sum((s[nn_idx] - s[i]) ** 2, axis=1)))
    return float(np.mean(errs))


def white_states(n: int, d: int, seed: int = 0) -> np.ndarray:
    """States whose columns have zero mean, equal variance and exactly zero correlation."""
    x = np.random.default_rng(seed).normal(size=(n, d))
    q, _ = np.linalg.qr(x - x.mean(0))
    return q * np.sqrt(n)


@pytest.fixture
def states() -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, size=(300, 3))


# --------------------------------------------------------------------------- progress
def test_straight_lines_score_one_and_reversal_minus_one():
    rng = np.random.default_rng(1)
    start, goal = rng.normal(size=(4, 1, 6)), rng.normal(size=(4, 1, 6))
    c = np.linspace(0, 1, 12)[None, :, None]
    lines = start + c * (goal - start)  # [4, 12, 6]
    out = progress_correlation(lines)
    np.testing.assert_allclose(out["spearman"], 1.0)
    np.testing.assert_allclose(out["falling_fraction"], 1.0)
    assert out["spearman_mean"] == pytest.approx(1.0)
    away = progress_correlation(lines, goal=start[:, 0])
    np.testing.assert_allclose(away["spearman"], -1.0)
    assert away["falling_fraction_mean"] == 0.0


def test_progress_known_answer_and_random_walk():
    z = np.array([3.0, 2.0, 2.5, 1.0, 0.0])[:, None]
    out = progress_correlation(torch.tensor(z))
    assert out["falling_fraction"][0] == pytest.approx(0.75)
    expected = spearmanr([3.0, 2.0, 2.5, 1.0, 0.0], [4, 3, 2, 1, 0]).statistic
    assert out["spearman"][0] == pytest.approx(expected) and expected < 1
    walk = np.cumsum(np.random.default_rng(0).normal(size=(8, 40, 3)), axis=1)
    assert progress_correlation(walk, goal=np.zeros(3))["spearman_mean"] < 0.9


def test_progress_mask_and_lists_agree():
    rng = np.random.default_rng(2)
    trajs = [rng.normal(size=(t, 3)) for t in (5, 9, 7)]
    padded = np.full((3, 9, 3), 1e3)
    mask = np.zeros((3, 9), bool)
    for i, t in enumerate(trajs):
        padded[i, : len(t)] = t
        mask[i, : len(t)] = True
    a = progress_correlation(trajs)
    b = progress_correlation(padded, mask=torch.tensor(mask))
    np.testing.assert_allclose(a["spearman"], b["spearman"])
    np.testing.assert_allclose(a["falling_fraction"], b["falling_fraction"])


def test_progress_constant_distance_is_nan_and_skipped():
    circle = np.stack([np.cos(np.linspace(0, 3, 6)), np.sin(np.linspace(0, 3, 6))], -1)
    line = np.linspace(1, 0, 6)[:, None] * np.ones((1, 2))
    out = progress_correlation([circle, line], goal=np.zeros((2, 2)))
    assert math.isnan(out["spearman"][0]) and out["spearman_mean"] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"latents": np.zeros(5)}, "shape"),
        ({"latents": np.zeros((2, 3, 4, 5))}, "shape"),
        ({"latents": np.zeros((2, 1, 3))}, "need >= 2"),
        ({"latents": np.zeros((2, 4, 3)), "mask": np.ones((2, 5), bool)}, "mask"),
        ({"latents": np.zeros((2, 4, 3)), "goal": np.zeros(4)}, "goal"),
        ({"latents": np.full((4, 3), np.nan)}, "NaN"),
        ({"latents": []}, "no trajectories"),
    ],
)
def test_progress_bad_inputs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        progress_correlation(**kwargs)


# --------------------------------------------------------------------------- GTC
def test_gtc_identity_affine_and_permutation_are_perfect(states):
    out = ground_truth_correlation(states, states)
    np.testing.assert_allclose(out["per_dim"], 1.0)
    np.testing.assert_array_equal(out["argmax"], [0, 1, 2])
    z = np.concatenate([-2 * states[:, [2, 0, 1]] + 5, np.zeros((300, 1))], 1)
    out = ground_truth_correlation(torch.tensor(z), states)
    assert out["mean"] == pytest.approx(1.0)
    np.testing.assert_array_equal(out["argmax"], [1, 2, 0])


def test_gtc_rotation_known_answer():
    s = white_states(500, 2)
    rot = np.array([[1.0, 1.0], [-1.0, 1.0]]) / np.sqrt(2)
    out = ground_truth_correlation(s @ rot, s)
    np.testing.assert_allclose(out["per_dim"], 1 / np.sqrt(2), atol=1e-9)


def test_gtc_random_encoder_low_and_true_true_correlation_not_counted(states):
    noise = np.random.default_rng(5).normal(size=(300, 8))
    assert ground_truth_correlation(noise, states)["mean"] < 0.3
    # two identical true dims: counting true-true correlations would give 1 here
    dup = np.concatenate([states[:, :1], states[:, :1]], 1)
    assert ground_truth_correlation(noise, dup)["mean"] < 0.3


def test_gtc_constant_state_dim_is_nan_and_excluded(states):
    s = np.concatenate([states, np.ones((300, 1))], 1)
    out = ground_truth_correlation(states, s)
    assert math.isnan(out["per_dim"][3]) and out["mean"] == pytest.approx(1.0)


def test_gtc_shape_errors(states):
    with pytest.raises(ValueError, match="same number of samples"):
        ground_truth_correlation(states[:10], states)
    with pytest.raises(ValueError, match=r"\[N, D\]"):
        ground_truth_correlation(np.zeros((3, 4, 5)), np.zeros((3, 2)))
    with pytest.raises(TypeError, match="numpy array or torch tensor"):
        ground_truth_correlation("latents", states)


# --------------------------------------------------------------------------- KNN-MSE
def test_knn_known_answers():
    grid = np.arange(10.0)[:, None]
    assert knn_mse(grid, grid, k=2) == pytest.approx(1.3)
    pts = np.array([[0.0], [1.0], [3.0]])
    assert knn_mse(pts, pts, k=1) == pytest.approx(2.0)  # would be 0 if points were their own NN


def test_knn_identity_is_minimal_and_scale_invariant(states):
    ident = knn_mse(states, states, k=5)
    assert ident == pytest.approx(brute_knn_mse(states, states, 5))
    assert knn_mse(torch.tensor(7.0 * states), states, k=5) == pytest.approx(ident)
    rng = np.random.default_rng(3)
    noise = rng.normal(size=(300, 3))
    proj = np.tanh(states @ rng.normal(size=(3, 2)))  # a random lossy encoder
    for z in (noise, proj):
        assert knn_mse(z, states, k=5) > ident
        assert knn_mse(z, states, k=5) == pytest.approx(brute_knn_mse(z, states, 5))
    assert knn_mse(noise, states, k=5, chunk_size=7) == pytest.approx(knn_mse(noise, states, k=5))


@pytest.mark.parametrize("k", [0, 300, 2.5, True])
def test_knn_bad_k(states, k):
    with pytest.raises(ValueError, match="k must be"):
        knn_mse(states, states, k=k)


# --------------------------------------------------------------------------- linear probe
def test_probe_identity_and_invertible_map_are_perfect(states):
    assert linear_probe_r2(states, states)["r2"] == pytest.approx(1.0)
    z = states @ np.random.default_rng(4).normal(size=(3, 6)) - 3.0
    out = linear_probe_r2(torch.tensor(z, dtype=torch.float32), states, ridge=0.0)
    np.testing.assert_allclose(out["r2_per_dim"], 1.0, atol=1e-6)
    assert (out["n_train"], out["n_test"]) == (240, 60)


def test_probe_random_encoder_is_poor_and_split_is_seeded(states):
    noise = np.random.default_rng(6).normal(size=(300, 4))
    out = linear_probe_r2(noise, states)
    assert out["r2"] < 0.2
    assert linear_probe_r2(noise, states, seed=1)["r2"] != pytest.approx(out["r2"], rel=1e-6)
    assert linear_probe_r2(noise, states, seed=0)["r2"] == pytest.approx(out["r2"], rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"train_fraction": 1.0}, "train_fraction"),
        ({"train_fraction": 0.0}, "train_fraction"),
        ({"ridge": -1.0}, "ridge"),
    ],
)
def test_probe_bad_arguments(states, kwargs, match):
    with pytest.raises(ValueError, match=match):
        linear_probe_r2(states, states, **kwargs)


def test_probe_too_few_samples():
    with pytest.raises(ValueError, match="at least 2"):
        linear_probe_r2(np.zeros((4, 2)), np.zeros((4, 1)), train_fraction=0.8)


def test_probe_noise_with_more_dimensions_than_samples_scores_below_zero():
    # 200 noise dimensions for 40 training samples fit the training states perfectly; only a
    # held-out score exposes that nothing was learned (kills "score on the fitting data").
    rng = np.random.default_rng(1)
    states, noise = rng.normal(size=(50, 2)), rng.normal(size=(50, 200))
    out = linear_probe_r2(noise, states)
    assert (out["n_train"], out["n_test"]) == (40, 10)
    assert out["r2"] < 0
    assert (out["r2_per_dim"] < 0).all()


def _sklearn_probe(z, s, train_fraction=0.8, seed=0, ridge=1e-6):
    """The probe's documented recipe, rebuilt from the same split with scikit-learn."""
    from sklearn.linear_model import Ridge
    from sklearn.metrics import r2_score

    n = len(z)
    n_train = int(round(train_fraction * n))
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).numpy()
    tr, te = perm[:n_train], perm[n_train:]
    xc = z[tr] - z[tr].mean(0)
    alpha = ridge * max(float(np.mean(np.sum(xc**2, axis=0))), 1e-12)
    model = Ridge(alpha=alpha, fit_intercept=True, solver="svd").fit(z[tr], s[tr])
    return r2_score(s[te], model.predict(z[te]), multioutput="raw_values")


@pytest.mark.parametrize(
    "kwargs", [{}, {"ridge": 0.5}, {"train_fraction": 0.6, "seed": 3}, {"ridge": 0.0}]
)
def test_probe_matches_sklearn_ridge_on_a_noisy_linear_encoding(kwargs):
    rng = np.random.default_rng(2)
    s = rng.normal(size=(80, 3)) * np.array([1.0, 3.0, 0.2]) + np.array([0.0, 5.0, -1.0])
    z = s @ rng.normal(size=(3, 5)) + 0.7 * rng.normal(size=(80, 5)) + 2.0
    out = linear_probe_r2(z, s, **kwargs)
    expected = _sklearn_probe(z, s, **kwargs)
    np.testing.assert_allclose(out["r2_per_dim"], expected, rtol=1e-6, atol=1e-8)
    assert out["r2"] == pytest.approx(float(expected.mean()), rel=1e-6)
    assert 0 < out["r2"] < 1


def test_probe_ridge_is_relative_to_the_feature_scale():
    # The same data at 1e-3 scale: a ridge relative to the features' variance gives the same
    # fit; an absolute penalty (or a floor of 1 under the scale) would swamp the tiny gram.
    rng = np.random.default_rng(5)
    s = rng.normal(size=(60, 2))
    z = s @ rng.normal(size=(2, 4)) + 0.3 * rng.normal(size=(60, 4))
    big, small = linear_probe_r2(z, s, ridge=0.5), linear_probe_r2(1e-3 * z, s, ridge=0.5)
    np.testing.assert_allclose(small["r2_per_dim"], big["r2_per_dim"], rtol=1e-9)
    np.testing.assert_allclose(
        small["r2_per_dim"], _sklearn_probe(1e-3 * z, s, ridge=0.5), rtol=1e-6
    )


def test_probe_smallest_split_and_its_error_message():
    rng = np.random.default_rng(6)
    z, s = rng.normal(size=(4, 1)), rng.normal(size=(4, 1))
    out = linear_probe_r2(z, s, train_fraction=0.5)  # 2 + 2 is the smallest split allowed
    assert (out["n_train"], out["n_test"]) == (2, 2)
    with pytest.raises(ValueError, match="leaves 2 train / 1 test samples"):
        linear_probe_r2(z[:3], s[:3], train_fraction=0.5)


@pytest.mark.parametrize("fraction", [0.0, 1.0, 1.5, "0.5", -0.2])
def test_probe_train_fraction_outside_the_open_interval(fraction):
    z = np.random.default_rng(0).normal(size=(50, 2))
    with pytest.raises(ValueError, match=r"train_fraction must be in \(0, 1\)"):
        linear_probe_r2(z, z, train_fraction=fraction)


def test_a_state_constant_on_the_test_split_up_to_jitter_has_no_r2():
    # Audit 20 (item 4): a one-episode test split holds object positions constant but for
    # physics jitter (std 1e-6..1e-8 on values about 0.5, far above float rounding), and
    # R^2 = 1 - SS_res / SS_tot came out around -1e11 for it, written as a result.
    from trl_staterep.eval.representation import (
        NEGLIGIBLE_TEST_SPREAD,
        _undefined_r2,
        nonlinear_probe_r2,
    )

    rng = np.random.default_rng(0)
    n_ep, per = 10, 20
    groups = np.repeat(np.arange(n_ep), per)
    z = rng.normal(size=(n_ep * per, 3))
    exact = z @ np.array([1.0, -2.0, 0.5])  # a state the latent gives exactly
    pos = np.repeat(rng.uniform(0.3, 0.7, n_ep), per)  # constant within an episode
    jitter = pos + 1e-6 * rng.normal(size=pos.shape)
    s = np.c_[exact, jitter, 1e-14 * exact, np.full(pos.shape, 0.5)]
    # train_fraction 0.9 of 10 episodes: the test split is one episode
    out = linear_probe_r2(z, s, train_fraction=0.9, groups=groups)
    assert out["n_test"] == per
    r2 = out["r2_per_dim"]
    assert r2[0] == pytest.approx(1.0) and r2[2] == pytest.approx(1.0)  # scale 1e-14: finite
    assert np.isnan(r2[1]) and np.isnan(r2[3])
    assert out["r2"] == pytest.approx(1.0)  # the mean leaves the NaN dims out
    knn = nonlinear_probe_r2(z, s, "knn", train_fraction=0.9, groups=groups)["r2_per_dim"]
    assert np.isnan(knn[1]) and np.isnan(knn[3]) and np.isfinite(knn[[0, 2]]).all()
    # the bound is relative to the training range, at any scale and offset
    train = np.array([[0.0], [1.0]])
    for scale, offset in ((1.0, 0.0), (1e-14, 0.0), (1.0, 1e6)):
        below = offset + scale * np.array([[0.0], [NEGLIGIBLE_TEST_SPREAD / 2]])
        above = offset + scale * np.array([[0.0], [4 * NEGLIGIBLE_TEST_SPREAD]])
        assert _undefined_r2(below, offset + scale * train).tolist() == [True]
        assert _undefined_r2(above, offset + scale * train).tolist() == [False]
    # a column varying on the test split only (flat in training) keeps its R^2
    assert _undefined_r2(np.array([[0.0], [1.0]]), np.array([[2.0], [2.0]])).tolist() == [False]


def test_probe_constant_test_states_give_nan_without_warnings():
    z = np.random.default_rng(7).normal(size=(20, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice" on the all-NaN path
        out = linear_probe_r2(z, np.ones((20, 2)))
    assert math.isnan(out["r2"]) and np.isnan(out["r2_per_dim"]).all()


# --------------------------------------------------------------------------- input checks
def test_inputs_named_in_errors_and_their_limits():
    ok = np.random.default_rng(8).normal(size=(2, 3))  # 2 samples is the minimum
    assert ground_truth_correlation(ok, ok)["mean"] == pytest.approx(1.0)
    with pytest.raises(
        ValueError, match=r"states: need at least 2 samples and 1 dimension, got \[1, 3\]"
    ):
        ground_truth_correlation(ok, ok[:1])
    with pytest.raises(
        ValueError, match=r"latents: need at least 2 samples and 1 dimension, got \[5, 0\]"
    ):
        ground_truth_correlation(np.zeros((5, 0)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="same number of samples, got 3 and 4"):
        knn_mse(np.zeros((3, 7)), np.zeros((4, 2)), k=1)
    with pytest.raises(ValueError, match="states: contains NaN"):
        knn_mse(ok, np.full((2, 3), np.nan), k=1)
    with pytest.raises(
        TypeError, match="latents: expected a real numeric array, got dtype torch.bool"
    ):
        knn_mse(np.ones((3, 2), bool), ok[:, :2].repeat(2, 0)[:3], k=1)
    with pytest.raises(
        TypeError, match="latents: expected a real numeric array, got dtype torch.complex"
    ):
        knn_mse(np.ones((3, 2), complex), np.ones((3, 2)), k=1)
    with pytest.raises(TypeError, match="latents: expected a numeric array or tensor"):
        knn_mse([["a", "b"], ["c", "d"]], np.ones((2, 2)), k=1)
    with pytest.raises(TypeError, match="got str"):
        knn_mse("latents", np.ones((2, 2)), k=1)
    # A [N] vector is one dimension.
    line = np.arange(6.0)
    assert knn_mse(line, line, k=1) == pytest.approx(1.0)


def test_knn_default_k_and_chunk_size_checks(states):
    assert knn_mse(states, states) == pytest.approx(brute_knn_mse(states, states, 5))
    assert knn_mse(states, states, k=3, chunk_size=1) == pytest.approx(
        brute_knn_mse(states, states, 3)
    )
    for bad in (0, "8", 2.0):
        with pytest.raises(ValueError, match="knn_mse: chunk_size must be an int >= 1"):
            knn_mse(states, states, chunk_size=bad)


# --------------------------------------------------------------------------- GTC edge cases
def test_gtc_constant_latent_dim_is_zero_relative_to_the_other_dims_scale():
    # A column at 1e8 that moves by one float64 step (1.5e-8) is constant up to rounding next
    # to a column of scale 1e8: the relative tolerance must zero it, even though its jitter
    # follows the state's sign and would otherwise correlate better than the real column.
    rng = np.random.default_rng(9)
    s = rng.normal(size=(300, 1))
    jitter = 1e8 + 1.49e-8 * (s > 0)
    z = np.concatenate([1e8 * (s + 1.5 * rng.normal(size=(300, 1))), jitter], 1)
    assert np.ptp(jitter) > 0
    out = ground_truth_correlation(z, s)
    assert out["argmax"][0] == 0
    expected = abs(np.corrcoef(z[:, 0], s[:, 0])[0, 1])
    assert out["per_dim"][0] == pytest.approx(expected, rel=1e-9)
    # The same jitter as a state dimension is constant: NaN, left out of the mean.
    states = np.concatenate([z[:, :1], jitter], 1)
    out = ground_truth_correlation(z[:, :1], states)
    assert out["per_dim"][0] == pytest.approx(1.0) and math.isnan(out["per_dim"][1])


def test_gtc_never_exceeds_one_despite_rounding():
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = rng.normal(size=(50, 3))
        out = ground_truth_correlation(s * rng.uniform(0.1, 10) + rng.normal(), s)
        assert (out["per_dim"] <= 1.0).all()


def test_gtc_constant_state_dims_relative_to_scale_and_all_nan_without_warnings():
    rng = np.random.default_rng(10)
    big = 1e8 * rng.normal(size=(300, 1))
    s = np.concatenate([big, np.full((300, 1), 0.1)], 1)  # the second is constant
    out = ground_truth_correlation(big, s)
    assert out["per_dim"][0] == pytest.approx(1.0) and math.isnan(out["per_dim"][1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = ground_truth_correlation(rng.normal(size=(20, 2)), np.ones((20, 2)))
    assert math.isnan(out["mean"]) and np.isnan(out["per_dim"]).all()


def test_gtc_does_not_depend_on_the_scale_of_the_data():
    # Audit 20: an absolute floor of 1e-12 on a column's norm made varying latents or states
    # of scale 1e-14 "constant" (the state's entry NaN, the latent's correlation 0). Flat is
    # decided as for R^2 and Spearman (_flat_columns): relative to the column's own scale.
    rng = np.random.default_rng(11)
    s = rng.normal(size=(200, 2))
    z = s @ np.array([[2.0, 0.3], [-0.5, 1.0]])
    ref = ground_truth_correlation(z, s)
    for scale in (1e-14, 1e-20):
        for got in (ground_truth_correlation(z, s * scale), ground_truth_correlation(z * scale, s)):
            np.testing.assert_allclose(got["per_dim"], ref["per_dim"], rtol=1e-12)
            np.testing.assert_array_equal(got["argmax"], ref["argmax"])
    # A column constant up to rounding is still flat at any scale: NaN as a state, 0 as a latent.
    tiny = np.c_[s[:, 0] * 1e-14, np.full(200, 1e-14)]
    out = ground_truth_correlation(tiny, tiny)
    assert out["per_dim"][0] == pytest.approx(1.0) and math.isnan(out["per_dim"][1])
    assert out["argmax"][0] == 0


# --------------------------------------------------------------------------- progress edge cases
def test_progress_two_steps_plateaus_and_single_trajectory_mask():
    two = progress_correlation(np.array([[2.0], [0.0]]), goal=np.zeros(1))  # the minimum length
    assert two["spearman"][0] == pytest.approx(1.0) and two["falling_fraction"][0] == 1.0
    plateau = progress_correlation(np.array([3.0, 2.0, 2.0, 1.0])[:, None], goal=np.zeros(1))
    assert plateau["falling_fraction"][0] == pytest.approx(2 / 3)  # a flat step is not falling
    z = np.array([4.0, 3.0, 9.0, 1.0, 0.0])[:, None]
    masked = progress_correlation(z, mask=np.array([True, True, False, True, True]))  # a [T] mask
    np.testing.assert_allclose(masked["falling_fraction"], 1.0)


def test_progress_flat_tolerance_is_relative_to_the_distance():
    # Distances 1e4 +- 1e-7 are constant up to rounding at that scale: NaN, not a ranking.
    far = np.array([1e4, 1e4 + 1e-7, 1e4 - 1e-7, 1e4])[:, None]
    assert math.isnan(progress_correlation(far, goal=np.zeros(1))["spearman"][0])
    # Near 1, a spread of 1.5e-9 is above the tolerance of 1e-9 and still ranks.
    near = np.array([1.0 + 1.5e-9, 1.0 + 1e-9, 1.0])[:, None]
    assert progress_correlation(near, goal=np.zeros(1))["spearman"][0] == pytest.approx(1.0)


def test_progress_all_nan_mean_without_warnings():
    circle = np.stack([np.cos(np.linspace(0, 3, 6)), np.sin(np.linspace(0, 3, 6))], -1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = progress_correlation(circle, goal=np.zeros(2))
    assert math.isnan(out["spearman_mean"]) and np.isnan(out["spearman"]).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (
            {"latents": [np.zeros((3, 2)), np.zeros(3)]},
            r"latents\[1\] must be \[T_i, D\], got \[3\]",
        ),
        ({"latents": [np.zeros((3, 2)), np.zeros((3, 4))]}, "need the same D"),
        ({"latents": [np.zeros((3, 2))], "mask": np.ones(3, bool)}, "mask is only for padded"),
        ({"latents": [np.zeros((3, 2)), np.full((3, 2), np.nan)]}, r"latents\[1\]: contains NaN"),
        ({"latents": np.full((3, 2), np.nan)}, "^latents: contains NaN"),
        (
            {"latents": np.zeros((2, 4, 3)), "mask": np.ones((2, 5), bool)},
            r"= \[2, 4\], got \[2, 5\]",
        ),
        ({"latents": np.zeros((2, 4, 3)), "mask": np.ones((2, 4))}, "mask must be bool"),
        ({"latents": np.zeros((2, 4, 3)), "goal": np.full(3, np.nan)}, "goal: contains NaN"),
        ({"latents": np.zeros((1, 1, 3))}, "trajectory 0 has 1 valid step"),
        ({"latents": np.zeros((2, 4, 0))}, None),
    ],
)
def test_progress_errors_name_the_input(kwargs, match):
    if match is None:  # D = 0 is legal: every distance is 0, so each trajectory is flat
        assert math.isnan(progress_correlation(**kwargs)["spearman_mean"])
        return
    with pytest.raises((ValueError, TypeError), match=match):
        progress_correlation(**kwargs)


@pytest.mark.parametrize("const", [0.1, 0.2, 0.7, 3.3])
def test_a_state_column_constant_up_to_rounding_has_no_r2(const):
    # Session 17 audit: the test split's mean of equal floats such as 0.1 is off by rounding,
    # so the absolute sum-of-squares test passed it as variance and it scored R^2 = 1.
    from trl_staterep.eval.representation import linear_probe_r2, nonlinear_probe_r2

    rng = np.random.default_rng(0)
    z = rng.normal(size=(50, 3))
    s = np.c_[2 * z[:, :1] + 0.1 * rng.normal(size=(50, 1)), np.full(50, const)]
    lin = linear_probe_r2(z, s)
    assert np.isnan(lin["r2_per_dim"][1]) and lin["r2"] == pytest.approx(lin["r2_per_dim"][0])
    knn = nonlinear_probe_r2(z, s, "knn")
    assert np.isnan(knn["r2_per_dim"][1]) and knn["r2"] == pytest.approx(knn["r2_per_dim"][0])


def test_r2_and_progress_do_not_depend_on_the_scale_of_the_data():
    # Audit 19: _flat_columns floored the tolerance at 1e-9 absolute, so a varying state
    # column of scale 1e-10 was "constant" (R^2 NaN), as were the distances of a trajectory
    # of that scale (Spearman NaN); the ridge penalty's floor of 1e-12 outweighed latents of
    # that scale (R^2 0.7 for an exact linear map). R^2 and rank correlations are scale-free.
    from trl_staterep.eval.representation import _flat_columns, nonlinear_probe_r2

    rng = np.random.default_rng(0)
    z = rng.normal(size=(100, 3))
    s = z @ rng.normal(size=(3, 2))
    ref = linear_probe_r2(z, s)["r2_per_dim"]
    np.testing.assert_allclose(ref, 1.0)
    for scale in (1e-10, 1e-14, 1e-100):
        np.testing.assert_allclose(linear_probe_r2(z, s * scale)["r2_per_dim"], ref)
        np.testing.assert_allclose(linear_probe_r2(z * scale, s)["r2_per_dim"], ref)
        line = np.linspace(0, 1, 10)[:, None] * np.ones((1, 3))
        assert progress_correlation(line * scale)["spearman"][0] == pytest.approx(1.0)
    knn = nonlinear_probe_r2(z, s)["r2_per_dim"]
    np.testing.assert_allclose(nonlinear_probe_r2(z, s * 1e-14)["r2_per_dim"], knn)
    np.testing.assert_allclose(nonlinear_probe_r2(z * 1e-14, s)["r2_per_dim"], knn)
    # A truly constant column is still flat at any scale, zeros included; a varying one of
    # any scale is not.
    cols = np.c_[np.full(4, 1e-12), np.zeros(4), [1e-300, 2e-300, 1e-300, 3e-300], np.full(4, 0.1)]
    assert _flat_columns(cols).tolist() == [True, True, False, True]
    out = linear_probe_r2(z, np.c_[s[:, 0] * 1e-12, np.full(100, 1e-12)])
    assert out["r2_per_dim"][0] == pytest.approx(1.0) and math.isnan(out["r2_per_dim"][1])
    # A latent column constant up to rounding (0.1: its mean is off by rounding) is not
    # fitted as a signal beside the others.
    with_flat = linear_probe_r2(np.c_[np.full(100, 0.1), z], s)["r2_per_dim"]
    np.testing.assert_allclose(with_flat, ref)
