"""Known-answer tests for the representation metrics in trl_staterep.eval.representation."""

from __future__ import annotations

import math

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
