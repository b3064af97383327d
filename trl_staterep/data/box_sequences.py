"""Box-stacking move sequences: expert-like BoxStacking-v0 trajectories for the linearised loss.

A sequence is a start state, a goal state and a *shortest* legal move sequence between them
(shortest paths on the 12-state graph of :mod:`trl_staterep.envs.box_stacking`), rendered
frame by frame from one or more of the renderer's views, so that a frame's progress is the
number of moves that remain. The state graph's diameter is 3, so a sequence has 2-4 frames;
``min_moves=2`` (the default) keeps the 84 ordered start/goal pairs whose sequences have at
least one frame strictly between the ends (3 or 4 frames), which the linearised loss's
windows need (:func:`~trl_staterep.data.window_indices`).

Nuisance (:class:`~trl_staterep.envs.box_render.Nuisance`): with ``nuisance="sequence"``
(the default) one scene is drawn per sequence and kept through it and across its views, as a
camera rig filming one episode would see it: the same wall, table and light, and a box
position offset per grid *cell*, so the boxes a move does not touch stay where they were.
``nuisance="frame"`` draws fresh nuisance for every image (as ``BoxStackingEnv.render`` does).
Each sequence also carries a separate image of its goal state per view, always with fresh
nuisance (from a stream of its own), to measure progress against a goal image that is not the
sequence's own last frame.

Example:
    >>> seqs = box_stacking_sequences(2, image_size=16, views=("front", "left"), seed=0)
    >>> [s.shape for s in seqs["states"]] == [f.shape[:1] + (3,) for f in seqs["frames"]["front"]]
    True
    >>> seqs["frames"]["left"][0].dtype, seqs["frames"]["left"][0].shape[1:]
    (torch.uint8, torch.Size([16, 16, 3]))
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import networkx as nx
import numpy as np
import torch

from trl_staterep.envs.box_render import VIEWS, Nuisance, validate_image_size, view_index
from trl_staterep.envs.box_stacking import (
    NUM_COLUMNS,
    NUM_LEVELS,
    STATES,
    State,
    apply_move,
    legal_moves,
    move_between,
    state_graph,
    validate_state,
)
from trl_staterep.validation import check_int

NUISANCE_MODES = ("sequence", "frame")

__all__ = [
    "NUISANCE_MODES",
    "box_stacking_sequences",
    "move_distance",
    "shortest_move_path",
    "start_goal_pairs",
]


def _neighbours(state: State) -> list[State]:
    return [apply_move(state, *m) for m in legal_moves(state)]


# Move counts between every two states on the env's state graph; every move can be undone,
# so the graph is undirected and _DIST[goal][start] is also _DIST[start][goal].
_DIST = dict(nx.all_pairs_shortest_path_length(state_graph()))


def move_distance(start: Sequence[int], goal: Sequence[int]) -> int:
    """The number of legal moves on a shortest sequence from ``start`` to ``goal``.

    Example:
        >>> move_distance((3, 1, 0), (2, 1, 1)), move_distance((3, 1, 0), (0, 1, 3))
        (1, 3)
    """
    s, g = validate_state(start, "start"), validate_state(goal, "goal")
    return _DIST[g][s]


def shortest_move_path(
    start: Sequence[int], goal: Sequence[int], rng: np.random.Generator | None = None
) -> list[State]:
    """A shortest legal move sequence from ``start`` to ``goal``, as the list of states.

    Each step goes to a neighbour one move closer to the goal; where several are (54 of the
    132 ordered pairs have more than one shortest path), ``rng`` picks one uniformly, else
    the first in :data:`~trl_staterep.envs.box_stacking.ACTIONS` order.

    Example:
        >>> shortest_move_path((3, 1, 0), (1, 1, 2))
        [(3, 1, 0), (2, 1, 1), (1, 1, 2)]
    """
    s, g = validate_state(start, "start"), validate_state(goal, "goal")
    dist = _DIST[g]
    path = [s]
    while path[-1] != g:
        here = path[-1]
        closer = [t for t in _neighbours(here) if dist[t] == dist[here] - 1]
        path.append(closer[int(rng.integers(len(closer)))] if rng is not None else closer[0])
    return path


def start_goal_pairs(min_moves: int = 2, max_moves: int | None = None) -> list[tuple[State, State]]:
    """The ordered ``(start, goal)`` pairs whose shortest sequence has ``min..max`` moves.

    Example:
        >>> len(start_goal_pairs(1)), len(start_goal_pairs(2)), len(start_goal_pairs(3))
        (132, 84, 30)
    """
    min_moves = check_int("min_moves", min_moves, 1, owner="start_goal_pairs")
    max_moves = check_int("max_moves", max_moves, 1, owner="start_goal_pairs", allow_none=True)
    hi = max_moves if max_moves is not None else len(STATES)
    pairs = [(s, g) for s, g in itertools.permutations(STATES, 2) if min_moves <= _DIST[g][s] <= hi]
    if not pairs:
        raise ValueError(
            f"start_goal_pairs: no start/goal pair is {min_moves}..{max_moves} moves apart (the "
            "state graph's longest shortest path is 3 moves); lower min_moves"
        )
    return pairs


def _cell_offsets(rng: np.random.Generator, noise: float) -> np.ndarray:
    return rng.uniform(-noise, noise, size=(NUM_COLUMNS, NUM_LEVELS, 2))


def _offsets_for(state: State, cells: np.ndarray) -> np.ndarray:
    # The renderer places box k at the k-th occupied cell in (column, level) order.
    return np.array([cells[c, lvl] for c, h in enumerate(state) for lvl in range(h)])


def box_stacking_sequences(
    n: int,
    *,
    image_size: int = 32,
    views: Sequence[str] = VIEWS,
    seed: int = 0,
    min_moves: int = 2,
    max_moves: int | None = None,
    nuisance: str = "sequence",
    position_noise: float = 0.17,
) -> dict[str, Any]:
    """``n`` rendered start-to-goal move sequences of BoxStacking-v0 (see the module docstring).

    Start/goal pairs are drawn uniformly (with replacement) from :func:`start_goal_pairs`,
    ties between shortest paths and all nuisance from ``numpy.random.default_rng(seed)``: the
    same arguments give the same sequences.

    Args:
        n: number of sequences (>= 1).
        image_size: side of the square images.
        views: renderer views to film each sequence from (distinct names of ``VIEWS``).
        seed: seed of the pairs, paths and nuisance.
        min_moves, max_moves: length range of the sequences in moves (2 keeps a frame between
            start and goal).
        nuisance: ``"sequence"`` (one scene per sequence) or ``"frame"`` (fresh per image).
        position_noise: box offset half-width as a fraction of a cell (renderer's range).

    Returns:
        ``{"frames": {view: [uint8 [T_i, H, W, 3]]}, "goal_frames": {view: [uint8 [H, W, 3]]}
        (a separate image of the goal state, always with fresh nuisance, as a goal image handed
        to a planner would be), "states": [int64 [T_i, 3]],
        "moves": [int64 [T_i - 1, 2]] (from_col, to_col), "remaining": [int64 [T_i]] (moves left),
        "start": int64 [n, 3], "goal": int64 [n, 3], "views": [...], "seed": seed}``.
    """
    from trl_staterep.envs.box_render import BoxStackingRenderer

    owner = "box_stacking_sequences"
    n = check_int("n", n, 1, owner=owner)
    seed = check_int("seed", seed, 0, owner=owner)
    image_size = validate_image_size(image_size)
    if isinstance(views, str):
        views = [views]
    views = [VIEWS[view_index(v)] for v in views]
    if not views or len(set(views)) != len(views):
        raise ValueError(f"{owner}: views must be distinct names from {list(VIEWS)}, got {views}")
    if nuisance not in NUISANCE_MODES:
        raise ValueError(f"{owner}: nuisance must be one of {NUISANCE_MODES}, got {nuisance!r}")
    pairs = start_goal_pairs(min_moves, max_moves)
    rng = np.random.default_rng(seed)
    # Goal images from a stream of their own: adding them leaves the sequences' images as they were.
    goal_rng = np.random.default_rng([seed, 1])
    renderer = BoxStackingRenderer(image_size, position_noise=position_noise)
    out: dict[str, Any] = {
        "frames": {v: [] for v in views},
        "goal_frames": {v: [] for v in views},
        "states": [],
        "moves": [],
        "remaining": [],
        "views": views,
        "seed": seed,
    }
    starts, goals = [], []
    try:
        for _ in range(n):
            start, goal = pairs[int(rng.integers(len(pairs)))]
            path = shortest_move_path(start, goal, rng)
            scene = renderer.sample_nuisance(rng)
            cells = _cell_offsets(rng, renderer.position_noise)
            for v in views:
                imgs = np.empty((len(path), image_size, image_size, 3), np.uint8)
                for t, s in enumerate(path):
                    if nuisance == "frame":
                        imgs[t] = renderer.render(s, v, rng)
                    else:
                        nz = Nuisance(**{**scene.__dict__, "offsets": _offsets_for(s, cells)})
                        imgs[t] = renderer.render(s, v, nuisance=nz)
                out["frames"][v].append(torch.from_numpy(imgs))
                out["goal_frames"][v].append(torch.from_numpy(renderer.render(goal, v, goal_rng)))
            out["states"].append(torch.tensor(path, dtype=torch.int64))
            out["moves"].append(
                torch.tensor(
                    [move_between(a, b) for a, b in itertools.pairwise(path)], dtype=torch.int64
                )
            )
            out["remaining"].append(torch.arange(len(path) - 1, -1, -1, dtype=torch.int64))
            starts.append(start)
            goals.append(goal)
    finally:
        renderer.close()
    out["start"] = torch.tensor(starts, dtype=torch.int64)
    out["goal"] = torch.tensor(goals, dtype=torch.int64)
    return out
