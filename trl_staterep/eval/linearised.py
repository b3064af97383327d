"""Evaluation of write-up 000's linearised latent spaces on PointMassPush.

Everything ``recipes/linearised.py`` measures beyond :func:`progress_correlation`:

- :func:`distance_curves`: the distance of every frame of a trajectory to its goal (the
  write-up's "latent distance as reward" curves), for latents or raw observations;
- :func:`norm_statistics`: the spread of latent norms (the write-up's thin-shell argument:
  a thin shell has a small ``relative_spread``);
- :func:`locate_objects`: the mass and block positions seen in PointMassPush images, found
  from their colours, so decoded image plans can be scored in state space;
- :func:`object_spread`: how much of each object's colour an image shows and how compactly
  (a drawn disc, or a smear / faint flecks), to score decoded plans only where they draw it;
- :func:`plan_state_error` and :func:`contact_free_moves`: how far a plan's positions are
  from the expert path at the same progress, and how often the block moves while the mass
  does not touch it (a physically invalid plan);
- :func:`push_count`: how many separate pushes an expert trajectory makes (more than one:
  the expert walked round the block to push again), to split the progress correlation.

States are PointMassPush observations ``[..., 8]`` (mass x, y, vx, vy, block x, y, vx, vy);
only the positions (columns 0, 1, 4, 5) are used here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from trl_staterep.envs.point_mass import (
    ARENA_HALF_EXTENT,
    BLOCK_COLOR,
    BLOCK_HALF_EXTENT,
    MASS_COLOR,
    MASS_RADIUS,
)
from trl_staterep.validation import check_int, check_number

__all__ = [
    "CONTACT_DISTANCE",
    "contact_free_moves",
    "distance_curves",
    "locate_objects",
    "norm_statistics",
    "object_spread",
    "plan_state_error",
    "positions",
    "push_count",
    "resample_path",
]

#: Mass-to-block centre distance below which the disc can touch the (possibly rotated)
#: square: disc radius plus the square's half-diagonal.
CONTACT_DISTANCE = MASS_RADIUS + BLOCK_HALF_EXTENT * math.sqrt(2.0)


def _np(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    arr = np.asarray(x, dtype=np.float64)
    if arr.size and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or inf")
    return arr


def distance_curves(trajectories: Any, goal: Any | None = None) -> list[np.ndarray]:
    """L2 distance of every step of each trajectory to its goal.

    Args:
        trajectories: a list of ``[T_i, ...]`` arrays (latents, states or images; trailing
            dimensions are flattened), or one ``[T, ...]`` array.
        goal: one goal per trajectory (a list, or an array ``[N, ...]``); by default the
            trajectory's last step.

    Returns:
        One float array ``[T_i]`` per trajectory.

    Example:
        >>> z = np.stack([np.arange(4.0), np.zeros(4)], 1)  # a line towards (3, 0)
        >>> distance_curves([z])[0].tolist()
        [3.0, 2.0, 1.0, 0.0]
    """
    if isinstance(trajectories, (np.ndarray, torch.Tensor)):
        trajectories = [trajectories]
    if goal is not None:
        single = isinstance(goal, (np.ndarray, torch.Tensor)) and len(trajectories) == 1
        if single and np.asarray(goal).ndim == 1:
            goal = [goal]  # one goal [D] for one trajectory
        if len(goal) != len(trajectories):  # an IndexError, or an extra goal ignored
            raise ValueError(
                f"distance_curves: goal needs one entry per trajectory ({len(trajectories)}), "
                f"got {len(goal)}"
            )
    out = []
    for i, traj in enumerate(trajectories):
        t = _np(traj, f"trajectories[{i}]")
        if t.ndim < 1 or t.shape[0] < 1:
            raise ValueError(f"distance_curves: trajectories[{i}] must be [T, ...] with T >= 1")
        t = t.reshape(t.shape[0], -1)
        g = t[-1] if goal is None else _np(goal[i], f"goal[{i}]").reshape(-1)
        if g.shape[0] != t.shape[1]:
            raise ValueError(
                f"distance_curves: goal[{i}] has {g.shape[0]} values, the trajectory's steps "
                f"{t.shape[1]}"
            )
        out.append(np.linalg.norm(t - g[None], axis=1))
    return out


def norm_statistics(latents: Any) -> dict[str, float]:
    """How the latent norms are spread: a thin shell has a small relative spread.

    For ``d``-dimensional standard-normal codes the norms concentrate on a shell of radius
    about ``sqrt(d)`` with standard deviation about ``1/sqrt(2)``, so their relative spread
    is about ``1/sqrt(2d)``; ``gaussian_relative_spread`` gives that reference value.

    Args:
        latents: ``[N, d]`` codes (``N >= 2``).

    Returns:
        ``mean`` and ``std`` of the norms, ``relative_spread`` (std / mean),
        ``gaussian_relative_spread`` (the same for ``N(0, I_d)``, by its exact formula),
        ``skew`` and ``excess_kurtosis`` of the centred norms (0 and 0 for a normal
        distribution), ``dim``.

    Example:
        >>> z = np.random.default_rng(0).normal(size=(20000, 64))
        >>> s = norm_statistics(z)
        >>> abs(s["relative_spread"] - s["gaussian_relative_spread"]) < 0.005
        True
    """
    z = _np(latents, "latents")
    if z.ndim != 2 or z.shape[0] < 2:
        raise ValueError(f"norm_statistics: latents must be [N >= 2, d], got {list(z.shape)}")
    n = np.linalg.norm(z, axis=1)
    mean, std = float(n.mean()), float(n.std())
    c = n - mean
    skew = float((c**3).mean() / std**3) if std > 0 else float("nan")
    kurt = float((c**4).mean() / std**4 - 3.0) if std > 0 else float("nan")
    d = z.shape[1]
    # E|x| for x ~ N(0, I_d): sqrt(2) Gamma((d+1)/2) / Gamma(d/2); Var = d - E|x|^2.
    m = math.sqrt(2.0) * math.exp(math.lgamma((d + 1) / 2) - math.lgamma(d / 2))
    return {
        "dim": d,
        "mean": mean,
        "std": std,
        "relative_spread": std / mean if mean > 0 else float("nan"),
        "gaussian_relative_spread": math.sqrt(max(d - m * m, 0.0)) / m,
        "skew": skew,
        "excess_kurtosis": kurt,
    }


def positions(states: Any) -> np.ndarray:
    """Mass and block positions ``[..., 4]`` (mass x, y, block x, y) of 8-D states.

    Example:
        >>> positions(np.arange(8.0)).tolist()
        [0.0, 1.0, 4.0, 5.0]
    """
    s = _np(states, "states")
    if s.shape[-1] == 4:
        return s
    if s.shape[-1] != 8:
        raise ValueError(
            f"positions: states must be [..., 8] (PointMassPush observations) or [..., 4] "
            f"(positions), got {list(s.shape)}"
        )
    return s[..., [0, 1, 4, 5]]


def resample_path(path: Any, num: int) -> np.ndarray:
    """``num`` points of a path ``[T, D]`` at evenly spaced progress (linear in the index).

    Example:
        >>> resample_path(np.array([[0.0], [2.0]]), 3).ravel().tolist()
        [0.0, 1.0, 2.0]
    """
    p = _np(path, "path")
    if p.ndim != 2 or p.shape[0] < 1:
        raise ValueError(f"resample_path: path must be [T >= 1, D], got {list(p.shape)}")
    num = check_int("num", num, 1, owner="resample_path")
    src = np.linspace(0.0, 1.0, p.shape[0]) if p.shape[0] > 1 else np.zeros(1)
    dst = np.linspace(0.0, 1.0, num)
    return np.stack([np.interp(dst, src, p[:, k]) for k in range(p.shape[1])], 1)


def _rgb_on_arena(x: np.ndarray, owner: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Images ``[N, H, W, 3]`` uint8 or ``[N, 3, H, W]`` float in [0, 1] as float64 RGB
    ``[N, H, W, 3]`` in 0-255, and each column's x and each row's y in world units."""
    if x.ndim != 4:
        raise ValueError(f"{owner}: images must be [N, H, W, 3] or [N, 3, H, W], got {x.shape}")
    if x.dtype == np.uint8:
        rgb = x.astype(np.float64)
    else:
        if x.shape[1] != 3:
            raise ValueError(f"{owner}: float images must be [N, 3, H, W] in [0, 1]")
        rgb = np.moveaxis(x.astype(np.float64), 1, -1) * 255.0
    if rgb.shape[-1] != 3 or rgb.shape[1] != rgb.shape[2]:
        raise ValueError(f"{owner}: images must be square RGB, got {rgb.shape}")
    size = rgb.shape[1]
    px = 2.0 * ARENA_HALF_EXTENT / size
    centres = (np.arange(size) + 0.5) * px
    return rgb, centres - ARENA_HALF_EXTENT, ARENA_HALF_EXTENT - centres  # column -> x, row -> y


def locate_objects(images: Any, tolerance: float = 60.0) -> np.ndarray:
    """Mass and block centres ``[N, 4]`` (mass x, y, block x, y) read off PointMassPush images.

    Each object is the centroid of the pixels whose colour lies within ``tolerance`` (RGB
    distance, 0-255 scale) of its colour (gold mass, red block), weighted by closeness;
    pixel centres map back to world coordinates as the renderer maps them forward. An
    object with no matching pixel gets NaN.

    Args:
        images: uint8 ``[N, H, W, 3]`` / ``[H, W, 3]``, or float ``[N, 3, H, W]`` in [0, 1]
            (decoder outputs).
        tolerance: colour distance under which a pixel counts.

    Returns:
        float ``[N, 4]`` (``[4]`` for one image).

    Example:
        >>> from trl_staterep.envs.point_mass import render_state
        >>> img = render_state((1.0, -0.5), (-1.0, 1.0), 0.0, (2.0, 2.0), image_size=64)
        >>> np.round(locate_objects(img), 1).tolist()
        [1.0, -0.5, -1.0, 1.0]
    """
    tolerance = check_number("tolerance", tolerance, 0.0, owner="locate_objects")
    x = images.detach().cpu().numpy() if isinstance(images, torch.Tensor) else np.asarray(images)
    single = x.ndim == 3
    if single:
        x = x[None]
    rgb, xs, ys = _rgb_on_arena(x, "locate_objects")
    out = np.full((rgb.shape[0], 4), np.nan)
    for k, colour in enumerate((MASS_COLOR, BLOCK_COLOR)):
        dist = np.linalg.norm(rgb - np.asarray(colour, dtype=np.float64), axis=-1)
        w = np.clip(1.0 - dist / max(tolerance, 1e-9), 0.0, None)  # [N, H, W]
        total = w.sum((1, 2))
        ok = total > 0
        cx = (w.sum(1) * xs[None]).sum(1)
        cy = (w.sum(2) * ys[None]).sum(1)
        out[ok, 2 * k] = cx[ok] / total[ok]
        out[ok, 2 * k + 1] = cy[ok] / total[ok]
    return out[0] if single else out


def object_spread(images: Any, tolerance: float = 60.0) -> dict[str, np.ndarray]:
    """How much of the mass's and the block's colour each image shows, and how compactly.

    With the closeness weights of :func:`locate_objects` (1 at the exact colour, 0 at
    ``tolerance``), per image and object: ``weight``, their sum (about the object's area in
    pixels when it is drawn sharply), and ``spread``, their weighted RMS distance (world
    units) from the object's centroid. A rendered disc of radius ``MASS_RADIUS`` has a
    spread of about ``MASS_RADIUS / sqrt(2)`` (0.14); a smear or scattered flecks have a
    larger one, and a faint fleck a small weight. So a decoded frame *draws* an object when
    its weight is near a rendered one's and its spread is small, which
    :func:`locate_objects` alone (any matching pixel) cannot tell.

    Args:
        images: as for :func:`locate_objects`.
        tolerance: colour distance under which a pixel counts.

    Returns:
        ``weight`` and ``spread``, float ``[N, 2]`` (columns: mass, block; spread NaN where
        the weight is 0).

    Example:
        >>> from trl_staterep.envs.point_mass import render_state
        >>> img = render_state((1.0, -0.5), (-1.0, 1.0), 0.0, (2.0, 2.0), image_size=64)
        >>> s = object_spread(img[None])
        >>> bool(s["spread"][0, 0] < 0.2), bool(s["weight"][0, 0] > 5)
        (True, True)
    """
    tolerance = check_number("tolerance", tolerance, 0.0, owner="object_spread")
    x = images.detach().cpu().numpy() if isinstance(images, torch.Tensor) else np.asarray(images)
    rgb, xs, ys = _rgb_on_arena(x, "object_spread")
    xs, ys = xs[None, None, :], ys[None, :, None]
    weight = np.zeros((rgb.shape[0], 2))
    spread = np.full((rgb.shape[0], 2), np.nan)
    for k, colour in enumerate((MASS_COLOR, BLOCK_COLOR)):
        dist = np.linalg.norm(rgb - np.asarray(colour, dtype=np.float64), axis=-1)
        w = np.clip(1.0 - dist / max(tolerance, 1e-9), 0.0, None)  # [N, H, W]
        total = w.sum((1, 2))
        ok = total > 0
        safe = np.where(ok, total, 1.0)
        cx = (w * xs).sum((1, 2)) / safe
        cy = (w * ys).sum((1, 2)) / safe
        var = (w * ((xs - cx[:, None, None]) ** 2 + (ys - cy[:, None, None]) ** 2)).sum((1, 2))
        weight[:, k] = total
        spread[ok, k] = np.sqrt(var[ok] / safe[ok])
    return {"weight": weight, "spread": spread}


def plan_state_error(plan: Any, expert: Any) -> dict[str, float]:
    """Position error of a plan against the expert path at the same progress.

    Both paths are resampled to the plan's length at evenly spaced progress; the error of
    a point is the Euclidean distance of the mass (and of the block) to the expert's. Each
    object is scored on the plan points where it was found, so a decoder that draws the
    block but not the mass still gets a block error.

    Args:
        plan: ``[K, 8]`` states or ``[K, 4]`` positions (mass x, y, block x, y); NaN
            coordinates (an object not found in an image) leave that object's point out.
        expert: ``[T, 8]`` or ``[T, 4]``.

    Returns:
        ``mass`` and ``block`` (mean errors over the points where that object was found;
        NaN if nowhere), ``total`` (their mean), ``valid`` (the fraction of plan points with
        both objects), ``mass_valid`` and ``block_valid`` (the fraction with that object).

    Example:
        >>> expert = np.array([[0.0, 0, 0, 0], [2.0, 0, 0, 0]])
        >>> plan = np.array([[0.0, 0, 0, 0], [1.0, 0, 0, 0], [2.0, 0, 0, 1.0]])
        >>> {k: round(v, 3) for k, v in plan_state_error(plan, expert).items()}
        {'mass': 0.0, 'block': 0.333, 'total': 0.167, 'valid': 1.0, 'mass_valid': 1.0, 'block_valid': 1.0}
        >>> plan[0, :2] = np.nan  # the mass not found in the first image
        >>> {k: round(v, 3) for k, v in plan_state_error(plan, expert).items()}
        {'mass': 0.0, 'block': 0.333, 'total': 0.167, 'valid': 0.667, 'mass_valid': 0.667, 'block_valid': 1.0}
    """
    p = plan.detach().cpu().numpy() if isinstance(plan, torch.Tensor) else np.asarray(plan, float)
    p = p.astype(np.float64)
    e = positions(expert)
    if p.ndim != 2 or p.shape[-1] not in (4, 8) or e.ndim != 2:
        raise ValueError(
            f"plan_state_error: plan and expert must be [K, 8|4] and [T, 8|4], got "
            f"{list(p.shape)} and {list(e.shape)}"
        )
    p = p[:, [0, 1, 4, 5]] if p.shape[-1] == 8 else p
    ref = resample_path(e, p.shape[0])
    errors, found = [], []
    for cols in (slice(0, 2), slice(2, 4)):
        ok = ~np.isnan(p[:, cols]).any(1)
        found.append(ok)
        dist = np.linalg.norm(p[ok, cols] - ref[ok, cols], axis=1)
        errors.append(float(dist.mean()) if ok.any() else float("nan"))
    mass, block = errors
    return {
        "mass": mass,
        "block": block,
        "total": (mass + block) / 2,
        "valid": float((found[0] & found[1]).mean()),
        "mass_valid": float(found[0].mean()),
        "block_valid": float(found[1].mean()),
    }


def contact_free_moves(
    path: Any, move_tolerance: float = 0.02, contact_margin: float = 0.1
) -> dict[str, float]:
    """How often the block moves while the mass is not touching it (an invalid plan).

    A step ``t -> t+1`` *moves* the block when its centre shifts by more than
    ``move_tolerance``; it is *contact-free* when the mass-block centre distance exceeds
    :data:`CONTACT_DISTANCE` + ``contact_margin`` at both ends of the step (the margin
    forgives a block that slides a little after a push).

    Args:
        path: ``[K, 8]`` states or ``[K, 4]`` positions (NaN rows are skipped, with the steps
            touching them).
        move_tolerance: block displacement that counts as a move.
        contact_margin: extra distance allowed before a step counts as contact-free.

    Returns:
        ``moves`` (steps that move the block), ``invalid`` (those of them that are
        contact-free), ``invalid_fraction`` (invalid / moves, 0 when nothing moves) and
        ``steps`` (steps checked).

    Example:
        >>> far = np.array([[-2.0, 0, 0, 0], [-2.0, 0, 0.5, 0]])  # block jumps, mass far away
        >>> contact_free_moves(far)["invalid_fraction"]
        1.0
    """
    move_tolerance = check_number("move_tolerance", move_tolerance, 0.0, owner="contact_free_moves")
    contact_margin = check_number("contact_margin", contact_margin, 0.0, owner="contact_free_moves")
    p = path.detach().cpu().numpy() if isinstance(path, torch.Tensor) else np.asarray(path, float)
    if p.ndim != 2 or p.shape[-1] not in (4, 8):
        raise ValueError(f"contact_free_moves: path must be [K, 8] or [K, 4], got {list(p.shape)}")
    p = p[:, [0, 1, 4, 5]] if p.shape[-1] == 8 else p
    ok = ~np.isnan(p).any(1)
    step_ok = ok[:-1] & ok[1:]
    p = np.nan_to_num(p)
    gap = np.linalg.norm(p[:, :2] - p[:, 2:], axis=1)
    free = gap > CONTACT_DISTANCE + contact_margin
    moved = np.linalg.norm(np.diff(p[:, 2:], axis=0), axis=1) > move_tolerance
    moved &= step_ok
    invalid = moved & free[:-1] & free[1:]
    n_moves, n_invalid = int(moved.sum()), int(invalid.sum())
    return {
        "moves": n_moves,
        "invalid": n_invalid,
        "invalid_fraction": n_invalid / n_moves if n_moves else 0.0,
        "steps": int(step_ok.sum()),
    }


def push_count(states: Any, move_tolerance: float = 0.02) -> int:
    """Number of separate pushes along a trajectory: maximal runs of steps that move the block.

    A step moves the block when its centre shifts by more than ``move_tolerance`` (as in
    :func:`contact_free_moves`). One push is a straight approach-and-push; two or more mean
    the expert lost the block and walked round it to push again.

    Args:
        states: ``[T, 8]`` states or ``[T, 4]`` positions of one trajectory.
        move_tolerance: block displacement that counts as a move.

    Returns:
        The number of runs (0 when the block never moves).

    Example:
        >>> block_x = [0.0, 0.0, 0.1, 0.2, 0.2, 0.2, 0.3, 0.3]  # pushed, paused, pushed again
        >>> push_count(np.array([[5.0, 5.0, x, 0.0] for x in block_x]))
        2
    """
    move_tolerance = check_number("move_tolerance", move_tolerance, 0.0, owner="push_count")
    p = positions(states)
    if p.ndim != 2 or p.shape[0] < 1:
        raise ValueError(f"push_count: states must be [T >= 1, 8] or [T, 4], got {list(p.shape)}")
    moved = np.linalg.norm(np.diff(p[:, 2:], axis=0), axis=1) > move_tolerance
    return int(moved[0]) + int(np.sum(moved[1:] & ~moved[:-1])) if moved.size else 0
