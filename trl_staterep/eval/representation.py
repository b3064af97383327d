"""Representation metrics: how well encodings reflect ground-truth states and task progress.

All functions accept numpy arrays or torch tensors (any float or int dtype) and compute in
float64. Definitions follow ``shared/reference/methods.md`` and the S-RL toolbox's metrics
(with its GTC flaw fixed: only learned-vs-true correlations count).
"""

from __future__ import annotations

import numbers
import warnings
from typing import Any

import numpy as np
import torch
from scipy.stats import rankdata

from trl_staterep.validation import check_int, check_number

__all__ = [
    "KUKA_TRAY_FLOOR",
    "grasp_targets",
    "ground_truth_correlation",
    "knn_mse",
    "linear_probe_r2",
    "nonlinear_probe_r2",
    "probe_split",
    "progress_correlation",
]


def _as_tensor(x: Any, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        t = x.detach().cpu()
    elif isinstance(x, (np.ndarray, list, tuple)):
        try:
            t = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError) as err:
            raise TypeError(f"{name}: expected a numeric array or tensor ({err})") from None
    else:
        raise TypeError(f"{name}: expected a numpy array or torch tensor, got {type(x).__name__}")
    if t.dtype == torch.bool or t.is_complex():
        raise TypeError(f"{name}: expected a real numeric array, got dtype {t.dtype}")
    t = t.to(torch.float64)
    if t.numel() and not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return t


def _as_matrix(x: Any, name: str) -> torch.Tensor:
    t = _as_tensor(x, name)
    if t.ndim == 1:
        t = t[:, None]
    if t.ndim != 2:
        raise ValueError(
            f"{name}: expected shape [N, D] (or [N]), got {list(t.shape)}; "
            f"flatten trajectories first, e.g. x.reshape(-1, x.shape[-1])"
        )
    if t.shape[0] < 2 or t.shape[1] < 1:
        raise ValueError(f"{name}: need at least 2 samples and 1 dimension, got {list(t.shape)}")
    return t


def _paired(latents: Any, states: Any) -> tuple[torch.Tensor, torch.Tensor]:
    z = _as_matrix(latents, "latents")
    s = _as_matrix(states, "states")
    if z.shape[0] != s.shape[0]:
        raise ValueError(
            f"latents and states must have the same number of samples, got "
            f"{z.shape[0]} and {s.shape[0]}"
        )
    return z, s


# ----------------------------------------------------------------------------- progress
def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / denom) if denom > 0 else float("nan")


def progress_correlation(
    latents: Any,
    goal: Any | None = None,
    mask: Any | None = None,
) -> dict[str, Any]:
    """Does the latent distance to the goal fall steadily along each trajectory?

    For trajectory ``i`` with valid steps ``t = 0..T_i-1``, ``d_t = ||z_t - z_goal||_2`` is
    compared with the number of remaining steps ``T_i - 1 - t``:

    - ``spearman``: Spearman rank correlation of ``d_t`` with the remaining steps (1 means
      the distance shrinks monotonically towards the goal; NaN when ``d`` is constant up to
      rounding);
    - ``falling_fraction``: fraction of the ``T_i - 1`` transitions with ``d_{t+1} < d_t``.

    Args:
        latents: ``[T, D]`` (one trajectory), ``[N, T, D]`` (padded batch), or a list of
            ``[T_i, D]`` arrays.
        goal: the goal latent, ``[D]`` or ``[N, D]``; by default each trajectory's last
            valid latent.
        mask: ``[N, T]`` (or ``[T]``) bool, True on valid steps, for padded batches; the
            valid steps of a trajectory are taken in order.

    Returns:
        ``{"spearman": ndarray[N], "falling_fraction": ndarray[N], "spearman_mean": float,
        "falling_fraction_mean": float}``; the means ignore NaN entries.

    Raises:
        ValueError: wrong shapes, a trajectory with fewer than 2 valid steps, NaN inputs.

    Example:
        >>> import numpy as np
        >>> z = np.linspace(0, 1, 10)[:, None] * np.ones((1, 3))  # a straight line
        >>> out = progress_correlation(z)
        >>> round(out["spearman_mean"], 6), out["falling_fraction_mean"]
        (1.0, 1.0)
    """
    if isinstance(latents, (list, tuple)) and all(
        isinstance(z, (np.ndarray, torch.Tensor)) for z in latents
    ):
        if mask is not None:
            raise ValueError("progress_correlation: mask is only for padded [N, T, D] latents")
        trajs = [_as_tensor(z, f"latents[{i}]") for i, z in enumerate(latents)]
        for i, z in enumerate(trajs):
            if z.ndim != 2:
                raise ValueError(
                    f"progress_correlation: latents[{i}] must be [T_i, D], got {list(z.shape)}"
                )
    else:
        z = _as_tensor(latents, "latents")
        if z.ndim == 2:
            z = z[None]
        if z.ndim != 3:
            raise ValueError(
                f"progress_correlation: latents must be [T, D], [N, T, D] or a list of "
                f"[T_i, D], got shape {list(z.shape)}"
            )
        if mask is None:
            trajs = list(z)
        else:
            m = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask)
            m = m.cpu()
            if m.ndim == 1:
                m = m[None]
            if m.shape != z.shape[:2]:
                raise ValueError(
                    f"progress_correlation: mask must have shape [N, T] = {list(z.shape[:2])}, "
                    f"got {list(m.shape)}"
                )
            if m.dtype != torch.bool:
                raise TypeError(f"progress_correlation: mask must be bool, got {m.dtype}")
            trajs = [zi[mi] for zi, mi in zip(z, m, strict=True)]
    if not trajs:
        raise ValueError("progress_correlation: no trajectories given")
    dims = {t.shape[-1] for t in trajs}
    if len(dims) != 1:
        raise ValueError(f"progress_correlation: all trajectories need the same D, got {dims}")
    (dim,) = dims
    n = len(trajs)
    if goal is not None:
        g = _as_tensor(goal, "goal")
        if g.ndim == 1:
            g = g[None].expand(n, -1)
        if g.shape != (n, dim):
            raise ValueError(
                f"progress_correlation: goal must be [D] = [{dim}] or [N, D] = [{n}, {dim}], "
                f"got {list(g.shape)}"
            )
    spearman = np.empty(n)
    falling = np.empty(n)
    for i, zi in enumerate(trajs):
        if zi.shape[0] < 2:
            raise ValueError(
                f"progress_correlation: trajectory {i} has {zi.shape[0]} valid step(s); need >= 2"
            )
        gi = zi[-1] if goal is None else g[i]
        d = torch.linalg.vector_norm(zi - gi, dim=-1).numpy()
        remaining = np.arange(len(d) - 1, -1, -1, dtype=np.float64)
        # distances equal up to rounding carry no ranking information
        flat = bool(_flat_columns(d[:, None])[0])
        spearman[i] = float("nan") if flat else _spearman(d, remaining)
        falling[i] = float(np.mean(np.diff(d) < 0))
    return {
        "spearman": spearman,
        "falling_fraction": falling,
        "spearman_mean": float(np.nanmean(spearman))
        if np.isfinite(spearman).any()
        else float("nan"),
        "falling_fraction_mean": float(falling.mean()),
    }


# ----------------------------------------------------------------------------- GTC
def ground_truth_correlation(latents: Any, states: Any) -> dict[str, Any]:
    """For each true state dimension, the largest |Pearson correlation| with a learned one.

    Only latent-vs-state correlations are considered (the S-RL toolbox's GTC also counted
    state-vs-state correlations, which inflates the score). A constant latent dimension
    correlates 0 with everything; a constant state dimension gets NaN and is left out of
    the mean. Constant means constant up to rounding relative to the column's own scale
    (``_flat_columns``, as for the probes' R^2), so the result does not depend on the scale
    of the data.

    Args:
        latents: ``[N, D_latent]`` encodings.
        states: ``[N, D_state]`` ground-truth states (``[N]`` for one dimension).

    Returns:
        ``{"per_dim": ndarray[D_state], "mean": float, "argmax": ndarray[D_state]}`` where
        ``argmax`` is the best-matching latent dimension for each state dimension.

    Example:
        >>> import numpy as np
        >>> s = np.random.default_rng(0).normal(size=(200, 2))
        >>> round(ground_truth_correlation(3 * s + 1, s)["mean"], 6)
        1.0
        >>> round(ground_truth_correlation(3e-9 * s, 1e-9 * s)["mean"], 6)  # any scale
        1.0
        >>> round(ground_truth_correlation(3e-14 * s, 1e-14 * s)["mean"], 6)
        1.0
    """
    z, s = _paired(latents, states)
    zc = z - z.mean(0)
    sc = s - s.mean(0)
    zn = zc.norm(dim=0)
    sn = sc.norm(dim=0)
    # Each column by its own norm (0 for a flat one, set apart below): a clamp on the product
    # of norms made data of scale 1e-8 read |r| 0.01 where it is 1.
    corr = (zc / torch.where(zn > 0, zn, 1.0)).T @ (sc / torch.where(sn > 0, sn, 1.0))
    # Flat up to rounding relative to the column's own scale, as for R^2 and Spearman: an
    # absolute floor of 1e-12 on the norm made varying columns of scale 1e-14 "constant".
    corr[torch.as_tensor(_flat_columns(z.numpy())), :] = 0.0
    best, arg = corr.abs().max(0)
    per_dim = best.clamp(max=1.0).numpy().copy()
    per_dim[_flat_columns(s.numpy())] = np.nan
    mean = float(np.nanmean(per_dim)) if np.isfinite(per_dim).any() else float("nan")
    return {"per_dim": per_dim, "mean": mean, "argmax": arg.numpy()}


# ----------------------------------------------------------------------------- KNN-MSE
def knn_mse(latents: Any, states: Any, k: int = 5, chunk_size: int = 2048) -> float:
    """Mean squared ground-truth distance between each point and its k nearest latent neighbours.

    Neighbours are found with Euclidean distance in latent space, excluding the point itself;
    the error is ``mean_i mean_{j in kNN(i)} ||s_i - s_j||^2``. Lower is better; the identity
    encoding (latents = states) attains the minimum over all encoders. Memory is
    ``O(chunk_size * N)``.

    Args:
        latents: ``[N, D_latent]`` encodings.
        states: ``[N, D_state]`` ground-truth states.
        k: number of neighbours, ``1 <= k < N``.
        chunk_size: rows of the distance matrix computed at once.

    Returns:
        The KNN-MSE as a float.

    Example:
        >>> import numpy as np
        >>> s = np.arange(10.0)[:, None]  # neighbours at distance 1 (2.5 at the two ends)
        >>> knn_mse(s, s, k=2)
        1.3
    """
    z, s = _paired(latents, states)
    n = z.shape[0]
    k = check_int("k", k, 1, n - 1, owner="knn_mse")  # k < N: a point is not its own neighbour
    chunk_size = check_int("chunk_size", chunk_size, 1, owner="knn_mse")
    total = 0.0
    for start in range(0, n, chunk_size):
        stop = min(start + chunk_size, n)
        d = torch.cdist(z[start:stop], z)
        rows = torch.arange(stop - start)
        d[rows, rows + start] = float("inf")
        idx = d.topk(k, dim=1, largest=False).indices
        err = (s[start:stop, None, :] - s[idx]).pow(2).sum(-1)
        total += float(err.mean(1).sum())
    return total / n


# ----------------------------------------------------------------------------- linear probe
def probe_split(
    n: int,
    train_fraction: float = 0.8,
    seed: int = 0,
    groups: Any | None = None,
    where: str = "probe_split",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The probes' train/test split of ``n`` samples: ``(train rows, test rows)``.

    Without ``groups`` a seeded random permutation is cut at ``train_fraction``; with
    ``groups`` (e.g. episode ids) whole groups are drawn in a random order into the training
    split until it holds ``train_fraction`` of the samples (at most all groups but one), so
    one episode's frames are never on both sides. :func:`linear_probe_r2` and
    :func:`nonlinear_probe_r2` share it, so their test frames are the same.

    Example:
        >>> tr, te = probe_split(10, 0.8, seed=0, groups=[0] * 5 + [1] * 5)
        >>> len(tr), len(te)
        (5, 5)
    """
    real = isinstance(train_fraction, numbers.Real) and not isinstance(train_fraction, bool)
    if not real or not 0.0 < train_fraction < 1.0:
        raise ValueError(f"{where}: train_fraction must be in (0, 1), got {train_fraction!r}")
    gen = torch.Generator().manual_seed(int(seed))
    if groups is not None:
        g = np.asarray(groups).reshape(-1)
        if g.shape[0] != n:
            raise ValueError(f"{where}: groups must have N = {n} labels, got {g.shape[0]}")
        labels, inverse = np.unique(g, return_inverse=True)
        if len(labels) < 2:
            # one group cannot be on both sides; the sample-count message hid why
            raise ValueError(
                f"{where}: groups must hold at least 2 distinct groups (one to train on, one "
                f"to test on), got {len(labels)}"
            )
        order = torch.randperm(len(labels), generator=gen).numpy()
        sizes = np.bincount(inverse)[order]
        n_groups = int(np.searchsorted(np.cumsum(sizes), train_fraction * n) + 1)
        n_groups = min(n_groups, len(labels) - 1)  # at least one group to test on
        in_train = np.isin(inverse, order[:n_groups])
        perm = torch.as_tensor(np.r_[np.flatnonzero(in_train), np.flatnonzero(~in_train)])
        n_train = int(in_train.sum())
    else:
        perm = torch.randperm(n, generator=gen)
        n_train = int(round(train_fraction * n))
    if n_train < 2 or n - n_train < 2:
        raise ValueError(
            f"{where}: N = {n} with train_fraction = {train_fraction} leaves "
            f"{n_train} train / {n - n_train} test samples; need at least 2 of each"
        )
    return perm[:n_train], perm[n_train:]


def _flat_columns(values: np.ndarray) -> np.ndarray:
    """Columns constant up to rounding (relative 1e-9), whose R^2 is undefined (NaN).

    A column is flat when its spread (max - min) is at most 1e-9 of its own largest
    magnitude; a column of equal values (spread exactly 0, zeros included) always is.

    An absolute test on the sum of squares let the rounding of a mean of equal floats
    (about 1e-33 for 0.1) pass as variance, and such a column scored R^2 = 1. The tolerance
    is relative to the column alone, with no floor: a floor of 1 made every column of scale
    below 1e-9 "constant" (states in km * 1e-10 scored NaN, though R^2 and rank
    correlations do not depend on scale).

    Example:
        >>> _flat_columns(np.array([[0.1, 1e-10, 0.0], [0.1, 3e-10, 0.0]])).tolist()
        [True, False, True]
    """
    values = np.asarray(values, dtype=np.float64)
    return np.ptp(values, axis=0) <= 1e-9 * np.abs(values).max(axis=0)


#: A state column whose range on the test split is at most this share of its range on the
#: training split gets R^2 = NaN (see :func:`_undefined_r2`).
NEGLIGIBLE_TEST_SPREAD = 1e-3


def _undefined_r2(test: np.ndarray, train: np.ndarray) -> np.ndarray:
    """State columns whose test-split R^2 is undefined: constant on the test split.

    A column is constant when it is flat on the test split up to rounding
    (:func:`_flat_columns`), or when its test range (max - min) is at most
    :data:`NEGLIGIBLE_TEST_SPREAD` of its range on the training split. The second test
    caught object positions of a one-episode test split: constant but for physics jitter
    (std 1e-6 to 1e-8 on values about 0.5, 1e-5 of the training range, far above float
    rounding), where ``SS_tot`` was the jitter and R^2 came out around -1e11. Such an R^2
    measures the probe's error against the noise of a constant, not the latent: a probe off
    by 1% of the training range scores about -100 even at the 1e-3 bound. Relative to the
    training range, the test is unchanged by shifting or scaling the column (a state of
    scale 1e-14 that varies on both splits keeps its finite R^2), which a tolerance on the
    column's own magnitude is not (a large offset would hide, or fake, the jitter).

    Example:
        >>> train = np.array([[0.0, 0.0], [1.0, 1e-14]])
        >>> test = np.array([[0.5, 0.0], [0.5 + 1e-6, 2e-14]])
        >>> _undefined_r2(test, train).tolist()
        [True, False]
    """
    test = np.asarray(test, dtype=np.float64)
    train = np.asarray(train, dtype=np.float64)
    negligible = np.ptp(test, axis=0) <= NEGLIGIBLE_TEST_SPREAD * np.ptp(train, axis=0)
    return _flat_columns(test) | negligible


def linear_probe_r2(
    latents: Any,
    states: Any,
    train_fraction: float = 0.8,
    seed: int = 0,
    ridge: float = 1e-6,
    groups: Any | None = None,
) -> dict[str, Any]:
    """Test-set R^2 of a linear (ridge) regression from latents to ground-truth states.

    The samples are split at random (``seed``) into ``train_fraction`` for fitting and the
    rest for testing; with ``groups`` (e.g. episode ids) whole groups are split, so frames of
    one episode (one object layout) are never on both sides. The fit is closed-form ridge with an unpenalised intercept; ``R^2`` is
    ``1 - SS_res / SS_tot`` per state dimension on the test split (it can be negative).

    Args:
        latents: ``[N, D_latent]`` encodings.
        states: ``[N, D_state]`` ground-truth states.
        train_fraction: share of samples used for fitting, in ``(0, 1)``.
        seed: seed of the split.
        ridge: L2 penalty (relative to the mean feature variance), a finite number >= 0;
            0 gives least squares.
        groups: ``[N]`` group labels (None: split the samples). Groups are drawn in a
            random order into the training split until it holds ``train_fraction`` of the
            samples (at most all groups but one).

    Returns:
        ``{"r2": float (mean over state dims), "r2_per_dim": ndarray[D_state],
        "n_train": int, "n_test": int}``; a state dim constant on the test split (up to
        rounding, or with a range at most :data:`NEGLIGIBLE_TEST_SPREAD` of its training
        range) gets NaN, and the mean ``r2`` leaves it out.

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> s = rng.normal(size=(100, 3))
        >>> z = s @ rng.normal(size=(3, 8)) + 2.0  # an invertible linear encoding
        >>> round(linear_probe_r2(z, s)["r2"], 6)
        1.0
    """
    z, s = _paired(latents, states)
    # NaN or inf ended in a PyTorch internal assert inside lstsq
    ridge = check_number("ridge", ridge, 0.0, owner="linear_probe_r2")
    tr, te = probe_split(z.shape[0], train_fraction, seed, groups, where="linear_probe_r2")
    n_train = len(tr)
    n = z.shape[0]
    if n_train <= z.shape[1]:
        # D weights and an intercept fit any D + 1 points: the test R^2 then measures the
        # split's luck, not the latent.
        warnings.warn(
            f"linear_probe_r2: {n_train} training samples for a {z.shape[1]}-D latent: the "
            "probe can fit noise exactly and its R^2 is unreliable; give more samples than "
            "latent dimensions.",
            stacklevel=2,
        )
    mu_z, mu_s = z[tr].mean(0), s[tr].mean(0)
    # A latent column constant on the training split (up to rounding, relative to its own
    # scale) carries nothing to fit: zeroed, so the rounding of its mean is not fitted as a
    # signal. The penalty then follows the other columns' own scale: a floor of 1e-12 on it
    # outweighed the Gram matrix of latents of scale 1e-10 (R^2 0.7 for an exact linear map).
    varies = torch.as_tensor(~_flat_columns(z[tr].numpy()), dtype=z.dtype)
    x, y = (z[tr] - mu_z) * varies, s[tr] - mu_s
    gram = x.T @ x
    scale = float(torch.diagonal(gram).mean()) if gram.numel() else 1.0
    scale = scale if scale > 0 else 1.0  # every column constant: any scale gives w = 0
    gram = gram + ridge * scale * torch.eye(gram.shape[0], dtype=gram.dtype)
    w = torch.linalg.lstsq(gram, x.T @ y).solution
    pred = ((z[te] - mu_z) * varies) @ w + mu_s
    ss_res = (s[te] - pred).pow(2).sum(0)
    ss_tot = (s[te] - s[te].mean(0)).pow(2).sum(0)
    r2 = (1.0 - ss_res / ss_tot.clamp_min(1e-300)).numpy()
    r2[_undefined_r2(s[te].numpy(), s[tr].numpy())] = np.nan
    mean = float(np.nanmean(r2)) if np.isfinite(r2).any() else float("nan")
    return {"r2": mean, "r2_per_dim": r2, "n_train": int(n_train), "n_test": int(n - n_train)}


#: The hyper-parameters :func:`nonlinear_probe_r2` chooses among by grouped cross-validation.
NONLINEAR_PROBE_GRIDS = {
    "knn": {"n_neighbors": (5, 10, 20, 40)},
    "mlp": {"alpha": (1e-3, 1e-1, 1.0)},
}


def nonlinear_probe_r2(
    latents: Any,
    states: Any,
    kind: str = "knn",
    train_fraction: float = 0.8,
    seed: int = 0,
    groups: Any | None = None,
    cv: int = 3,
    hidden: tuple[int, ...] = (128, 128),
) -> dict[str, Any]:
    """Test-set R^2 of a small nonlinear regression from latents to ground-truth states.

    The counterpart of :func:`linear_probe_r2` with the same split (:func:`probe_split`): does
    the latent hold the state in a form a linear read-out misses? Latents and states are
    standardised on the training split; the hyper-parameter of :data:`NONLINEAR_PROBE_GRIDS`
    is chosen by ``cv``-fold cross-validation on the training split (grouped folds when
    ``groups`` is given), then the model is refit on the whole training split.

    - ``kind="knn"``: distance-weighted k-nearest-neighbour regression, k in 5-40;
    - ``kind="mlp"``: an MLP (``hidden`` ReLU layers, Adam, early stopping on 10 % of the
      training split, ``seed`` fixed), L2 ``alpha`` in 1e-3-1.

    Args:
        latents: ``[N, D_latent]`` encodings.
        states: ``[N, D_state]`` ground-truth states.
        kind: ``"knn"`` or ``"mlp"``.
        train_fraction: share of samples used for fitting, in ``(0, 1)``.
        seed: seed of the split and of the MLP.
        groups: ``[N]`` group labels (None: split the samples).
        cv: folds of the hyper-parameter search (>= 2).
        hidden: the MLP's hidden layer sizes.

    Returns:
        ``{"r2": float (mean over state dims), "r2_per_dim": ndarray[D_state], "n_train": int,
        "n_test": int, "params": dict (the chosen hyper-parameter)}``; a state dim constant
        on the test split gets NaN, as in :func:`linear_probe_r2`.

    Example:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> z = rng.uniform(-1, 1, size=(400, 2))
        >>> s = np.sin(3 * z[:, :1]) * np.cos(3 * z[:, 1:])  # not linear in z
        >>> linear_probe_r2(z, s)["r2"] < 0.2 < 0.8 < nonlinear_probe_r2(z, s, "knn")["r2"]
        True
    """
    from sklearn.model_selection import GridSearchCV, GroupKFold, KFold
    from sklearn.neighbors import KNeighborsRegressor
    from sklearn.neural_network import MLPRegressor

    z, s = _paired(latents, states)
    if kind not in NONLINEAR_PROBE_GRIDS:
        raise ValueError(
            f"nonlinear_probe_r2: kind must be one of {sorted(NONLINEAR_PROBE_GRIDS)}, got {kind!r}"
        )
    cv = check_int("cv", cv, 2, owner="nonlinear_probe_r2")
    tr, te = probe_split(z.shape[0], train_fraction, seed, groups, where="nonlinear_probe_r2")
    z, s = z.numpy(), s.numpy()
    mu_z, sd_z = z[tr].mean(0), z[tr].std(0)
    mu_s, sd_s = s[tr].mean(0), s[tr].std(0)
    # Flat columns (relative to their own scale, as for R^2) keep unit scale; an absolute
    # floor on the deviation left columns of scale 1e-14 unstandardised.
    sd_z = np.where(_flat_columns(z[tr]), 1.0, sd_z)
    sd_s = np.where(_flat_columns(s[tr]), 1.0, sd_s)
    x = (z - mu_z) / sd_z
    y = (s - mu_s) / sd_s
    if kind == "knn":
        model = KNeighborsRegressor(weights="distance")
    else:
        model = MLPRegressor(
            hidden_layer_sizes=tuple(int(h) for h in hidden),
            early_stopping=True,
            max_iter=500,
            random_state=int(seed),
        )
    grid = dict(NONLINEAR_PROBE_GRIDS[kind])
    if kind == "knn":  # k may not exceed a fold's training rows
        grid["n_neighbors"] = [k for k in grid["n_neighbors"] if k <= len(tr) // 2] or [1]
    g_tr = None if groups is None else np.asarray(groups).reshape(-1)[tr.numpy()]
    n_folds = cv if g_tr is None else min(cv, len(np.unique(g_tr)))
    if n_folds < 2:
        raise ValueError("nonlinear_probe_r2: the training split holds fewer than 2 groups")
    folds = (
        GroupKFold(n_folds)
        if g_tr is not None
        else KFold(n_folds, shuffle=True, random_state=int(seed))
    )
    search = GridSearchCV(model, grid, cv=folds, scoring="r2")
    y_fit = y[tr][:, 0] if y.shape[1] == 1 else y[tr]  # sklearn wants [N] for one target
    search.fit(x[tr], y_fit, groups=g_tr)
    pred = search.best_estimator_.predict(x[te]).reshape(len(te), -1)
    pred = pred * sd_s + mu_s
    ss_res = ((s[te] - pred) ** 2).sum(0)
    ss_tot = ((s[te] - s[te].mean(0)) ** 2).sum(0)
    r2 = 1.0 - ss_res / np.maximum(ss_tot, 1e-300)
    r2[_undefined_r2(s[te], s[tr])] = np.nan
    mean = float(np.nanmean(r2)) if np.isfinite(r2).any() else float("nan")
    params = {k: (v.item() if hasattr(v, "item") else v) for k, v in search.best_params_.items()}
    return {
        "r2": mean,
        "r2_per_dim": r2,
        "n_train": len(tr),
        "n_test": len(te),
        "params": params,
    }


# ----------------------------------------------------------------------------- grasp targets
#: Objects whose base lies below this height fell out of KukaGrasp's tray (the scripted
#: policy's threshold): they are neither the nearest object nor "under the gripper".
KUKA_TRAY_FLOOR = -0.3


def grasp_targets(
    ee_position: Any,
    object_positions: Any,
    radius: float = 0.03,
    tray_floor: float = KUKA_TRAY_FLOOR,
) -> dict[str, np.ndarray]:
    """Probe targets that matter for grasping, from KukaGrasp's privileged state.

    For each frame, from the end-effector position ``(x, y, z)`` and the base positions of
    the ``n`` objects:

    - ``ee_xy`` ``[N, 2]``: the end effector's xy;
    - ``gripper_height`` ``[N]``: its z (the grasp fires at z <= 0.1);
    - ``nearest_object_xy`` ``[N, 2]``: the xy of the object nearest the gripper *in xy*,
      minus the gripper's xy (where the policy must move to grasp it);
    - ``nearest_object_distance`` ``[N]``: that object's xy distance;
    - ``object_under_gripper`` ``[N]`` (0.0 / 1.0): whether any object lies within
      ``radius`` of the gripper in xy (then a straight descent can grasp it).

    Objects below ``tray_floor`` (fallen out of the tray) are ignored; a frame whose objects
    have all fallen gets NaN for the nearest object and 0 under the gripper.

    Args:
        ee_position: ``[N, >=3]`` (a frame dataset's ``state``, ``[x, y, z, angle]``, works
            as it is: only the first three columns are read).
        object_positions: ``[N, n, 3]`` or flattened ``[N, 3 n]``.
        radius: xy distance (m) under which an object counts as under the gripper.
        tray_floor: objects with base z below this are ignored.

    Returns:
        The targets above as float64 arrays.

    Raises:
        ValueError: shapes that are not ``[N, >=3]`` and ``[N, n, 3]`` / ``[N, 3 n]`` with the
            same ``N``, or a ``radius`` that is not a finite number > 0 (numpy scalars
            are numbers; bools are not).

    Example:
        >>> import numpy as np
        >>> ee = np.array([[0.5, 0.0, 0.3, 0.0]])
        >>> objs = np.array([[[0.52, 0.0, -0.15], [0.5, 0.2, -0.15]]])
        >>> t = grasp_targets(ee, objs)
        >>> t["nearest_object_xy"].round(3).tolist(), t["object_under_gripper"].tolist()
        ([[0.02, 0.0]], [1.0])
    """
    ee = _as_tensor(ee_position, "ee_position").numpy()
    obj = _as_tensor(object_positions, "object_positions").numpy()
    if ee.ndim != 2 or ee.shape[1] < 3:
        raise ValueError(
            f"grasp_targets: ee_position must be [N, >=3] (x, y, z first), got {list(ee.shape)}"
        )
    if obj.ndim == 2 and obj.shape[1] % 3 == 0 and obj.shape[1] > 0:
        obj = obj.reshape(len(obj), -1, 3)
    if obj.ndim != 3 or obj.shape[2] != 3 or obj.shape[1] < 1:
        raise ValueError(
            f"grasp_targets: object_positions must be [N, n, 3] or [N, 3 n], got "
            f"{list(_as_tensor(object_positions, 'object_positions').shape)}"
        )
    if obj.shape[0] != ee.shape[0]:
        raise ValueError(
            f"grasp_targets: ee_position has {ee.shape[0]} frames but object_positions "
            f"{obj.shape[0]}"
        )
    try:  # numpy scalars are numbers (a radius computed with numpy); bools are refused
        radius_ok = check_number("radius", radius, 0.0, owner="grasp_targets") > 0
    except ValueError:
        radius_ok = False
    if not radius_ok:
        raise ValueError(f"grasp_targets: radius must be a finite number > 0, got {radius!r}")
    radius = float(radius)
    rel = obj[:, :, :2] - ee[:, None, :2]
    dist = np.linalg.norm(rel, axis=-1)
    dist = np.where(obj[:, :, 2] >= tray_floor, dist, np.inf)
    nearest = dist.argmin(1)
    rows = np.arange(len(ee))
    near_xy = rel[rows, nearest]
    near_d = dist[rows, nearest]
    fallen = ~np.isfinite(near_d)
    near_xy[fallen] = np.nan
    near_d = np.where(fallen, np.nan, near_d)
    return {
        "ee_xy": ee[:, :2].copy(),
        "gripper_height": ee[:, 2].copy(),
        "nearest_object_xy": near_xy,
        "nearest_object_distance": near_d,
        "object_under_gripper": (dist.min(1) < radius).astype(np.float64),
    }
