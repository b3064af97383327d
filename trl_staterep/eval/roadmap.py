"""Latent Space Roadmap metrics on box stacking (write-up 002 section 3, appendix 5.2).

Definitions follow ``shared/reference/methods.md``. The ground truth is each observation's
true state, given as ``[N, 3]`` column heights (the datasets' ``state1`` / ``state2``) or as
``[N]`` indices into :data:`trl_staterep.envs.box_stacking.STATES`.

- A node's state is the majority true state of its members (ties: the lowest state index).
- Number of clusters (ideal 12); homogeneity = the mean over clusters of (members with the
  majority state / cluster size); also scikit-learn's V-measure homogeneity and completeness
  and the silhouette score. Noise points (in no cluster) are left out of all of them; the
  share of noise is reported beside them.
- Number of edges (ideal 24, undirected) and edge correctness = the fraction of edges whose
  two node states are one legal move apart (two nodes with the same state make a wrong edge).
- Path scores over ``n_pairs`` (1000) random ``(start, goal)`` observation pairs of the
  **holdout** set, drawn with ``numpy.random.default_rng(seed)``, independently and with
  replacement (a pair may repeat an observation or a state). A path is correct when its first
  node's state is the start's true state, its last node's state is the goal's and every hop
  is one legal move. "% all": pairs whose every shortest path is correct; "% any": pairs with
  at least one correct path. A pair with no path counts as wrong for both.
- Executed plans (not in the write-up): each path's hop actions are taken as BoxStacking
  ``(from_column, to_column)`` moves and run in :class:`BoxStackingEnv` from the start's true
  state; a plan succeeds when the env ends in the goal's true state exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trl_staterep.envs.box_stacking import ACTIONS, STATES, BoxStackingEnv, is_one_move_apart
from trl_staterep.planning.roadmap import LatentSpaceRoadmap, RoadmapPlan
from trl_staterep.validation import check_bool, check_int

__all__ = [
    "PlanExecution",
    "cluster_homogeneity",
    "edge_correctness",
    "execute_plan",
    "node_states",
    "plan_moves",
    "roadmap_cluster_metrics",
    "roadmap_metrics",
    "roadmap_path_scores",
    "sample_start_goal_pairs",
    "state_labels",
]

_N_STATES = len(STATES)
_STATE_INDEX = {s: i for i, s in enumerate(STATES)}
# ONE_MOVE[a, b]: states a and b (indices into STATES) are one legal move apart.
_ONE_MOVE = np.array([[is_one_move_apart(a, b) for b in STATES] for a in STATES])


def state_labels(states: Any, name: str = "states") -> np.ndarray:
    """True states as ``[N]`` indices into ``STATES``.

    Args:
        states: ``[N, 3]`` column heights or ``[N]`` state indices (numpy or torch).
        name: argument name for the error message.

    Raises:
        ValueError: if a row is not one of the 12 states (or an index outside ``0..11``).

    Example:
        >>> state_labels([[0, 1, 3], [3, 1, 0]]).tolist(), state_labels([4, 0]).tolist()
        ([0, 11], [4, 0])
    """
    if hasattr(states, "detach"):
        states = states.detach().cpu().numpy()
    arr = np.asarray(states)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"{name} must be integer column heights [N, 3] or indices [N], got dtype {arr.dtype}"
        )
    if arr.ndim == 1:
        bad = arr[(arr < 0) | (arr >= _N_STATES)]
        if bad.size:
            raise ValueError(
                f"{name}: state indices must be in [0, {_N_STATES}), got {bad[:5].tolist()}"
            )
        return arr.astype(np.int64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(
            f"{name} must be column heights [N, 3] or state indices [N], got shape "
            f"{list(arr.shape)}"
        )
    out = np.empty(arr.shape[0], np.int64)
    for i, row in enumerate(map(tuple, arr.tolist())):
        idx = _STATE_INDEX.get(row)
        if idx is None:
            raise ValueError(
                f"{name}[{i}] = {row} is not a box-stacking state (heights 0..3 summing to 4)"
            )
        out[i] = idx
    return out


def _labels_for(roadmap: LatentSpaceRoadmap, states: Any) -> np.ndarray:
    lab = state_labels(states)
    roadmap._require_fit()
    n = roadmap.labels.shape[0]
    if lab.shape[0] != n:
        raise ValueError(
            f"states must give one true state per roadmap encoding ({n}), got {lab.shape[0]}"
        )
    return lab


def _contingency(clusters: np.ndarray, lab: np.ndarray, k: int) -> np.ndarray:
    keep = clusters >= 0
    table = np.zeros((k, _N_STATES), np.int64)
    np.add.at(table, (clusters[keep], lab[keep]), 1)
    return table


def node_states(roadmap: LatentSpaceRoadmap, states: Any) -> np.ndarray:
    """The majority true state (index into ``STATES``) of each roadmap node.

    Args:
        roadmap: a fitted roadmap.
        states: the true state of each of the roadmap's encodings (``[N, 3]`` or ``[N]``).

    Returns:
        ``[K]`` int64; ties go to the lowest state index.
    """
    table = _contingency(roadmap.labels, _labels_for(roadmap, states), roadmap.n_nodes)
    return table.argmax(1).astype(np.int64)  # argmax returns the first maximum


def cluster_homogeneity(clusters: Any, states: Any) -> float:
    """The write-up's homogeneity: mean over clusters of majority count / cluster size.

    Args:
        clusters: ``[N]`` cluster labels, -1 for noise (left out).
        states: ``[N, 3]`` heights or ``[N]`` state indices.

    Returns:
        A value in ``[0, 1]``; NaN when there is no cluster.

    Example:
        >>> round(cluster_homogeneity([0, 0, 0, 1, 1, -1], [0, 0, 5, 3, 3, 7]), 4)
        0.8333
    """
    c = np.asarray(clusters).reshape(-1).astype(np.int64)
    lab = state_labels(states)
    if c.shape != lab.shape:
        raise ValueError(
            f"clusters and states must have the same length, got {c.size} and {lab.size}"
        )
    k = int(c.max()) + 1 if c.size else 0
    table = _contingency(c, lab, k)
    sizes = table.sum(1)
    used = sizes > 0
    if not used.any():
        return float("nan")
    return float((table.max(1)[used] / sizes[used]).mean())


def roadmap_cluster_metrics(
    roadmap: LatentSpaceRoadmap,
    states: Any,
    silhouette_sample_size: int | None = None,
    seed: int = 0,
) -> dict[str, float]:
    """Cluster count and quality of a roadmap against the true states of its encodings.

    Args:
        roadmap: a fitted roadmap.
        states: true state of each encoding the roadmap was built from.
        silhouette_sample_size: score the silhouette on this many random clustered points
            (drawn as scikit-learn's ``sample_size`` draws them); ``None`` uses them all.
        seed: seed of that sample.

    Returns:
        ``n_clusters``, ``noise_fraction``, ``homogeneity`` (majority ratio), ``v_homogeneity``,
        ``v_completeness``, ``v_measure`` (scikit-learn, on clustered points) and
        ``silhouette`` (Euclidean, on the clustered points scored: all, or the sample; NaN
        unless 2 <= clusters < points among them).
    """
    from sklearn.metrics import homogeneity_completeness_v_measure, silhouette_score
    from sklearn.utils import check_random_state

    lab = _labels_for(roadmap, states)
    clusters = roadmap.labels
    keep = clusters >= 0
    out = {
        "n_clusters": float(roadmap.n_nodes),
        "noise_fraction": float(1.0 - keep.mean()),
        "homogeneity": cluster_homogeneity(clusters, lab),
    }
    if keep.any():
        h, c, v = homogeneity_completeness_v_measure(lab[keep], clusters[keep])
    else:
        h = c = v = float("nan")
    out.update(v_homogeneity=float(h), v_completeness=float(c), v_measure=float(v))
    z, c = roadmap.encodings[keep], clusters[keep]
    if silhouette_sample_size is not None:
        size = check_int("silhouette_sample_size", silhouette_sample_size, 2)
        if size < len(c):
            # The sample scikit-learn's sample_size draws, drawn here so that a sample with
            # one cluster, or a cluster per point, gives NaN as it does for all the points
            # (scikit-learn raises on it: any size <= the number of clusters could).
            rows = check_random_state(seed).permutation(len(c))[:size]
            z, c = z[rows], c[rows]
    if 2 <= len(np.unique(c)) < len(c):
        out["silhouette"] = float(silhouette_score(z, c))
    else:
        out["silhouette"] = float("nan")
    return out


def edge_correctness(roadmap: LatentSpaceRoadmap, node_state: Any) -> float:
    """Fraction of roadmap edges whose two node states are one legal move apart.

    Args:
        roadmap: a fitted roadmap.
        node_state: ``[K]`` state index per node (see :func:`node_states`).

    Returns:
        A value in ``[0, 1]``; NaN for a roadmap without edges.
    """
    ns = _node_state(roadmap, node_state)
    edges = np.array(list(roadmap.graph.edges), np.int64).reshape(-1, 2)
    if edges.shape[0] == 0:
        return float("nan")
    return float(_ONE_MOVE[ns[edges[:, 0]], ns[edges[:, 1]]].mean())


def _node_state(roadmap: LatentSpaceRoadmap, node_state: Any) -> np.ndarray:
    if hasattr(node_state, "detach"):
        node_state = node_state.detach().cpu().numpy()
    ns = np.asarray(node_state).reshape(-1)
    if ns.shape[0] != roadmap.n_nodes:
        raise ValueError(
            f"node_state must hold one state per node ({roadmap.n_nodes}), got {ns.shape[0]}"
        )
    # Indexing would take -1 for state 11 (a plausible, wrong score), truncate 2.5 to 2 and
    # fail on 12 with a bare IndexError.
    if ns.size and (ns.dtype == np.bool_ or not np.issubdtype(ns.dtype, np.integer)):
        raise ValueError(
            f"node_state must hold integer state indices in [0, {_N_STATES}) (see "
            f"node_states), got dtype {ns.dtype}"
        )
    bad = ns[(ns < 0) | (ns >= _N_STATES)]
    if bad.size:
        raise ValueError(
            f"node_state: state indices must be in [0, {_N_STATES}), got {bad[:5].tolist()}"
        )
    return ns.astype(np.int64)


def sample_start_goal_pairs(n_obs: int, n_pairs: int = 1000, seed: int = 0) -> np.ndarray:
    """``[n_pairs, 2]`` random (start, goal) observation indices, fixed by ``seed``.

    Drawn with ``numpy.random.default_rng(seed).integers(n_obs, size=(n_pairs, 2))``:
    independent, with replacement.

    Example:
        >>> sample_start_goal_pairs(10, 3, seed=0).tolist()
        [[8, 6], [5, 2], [3, 0]]
    """
    n_obs = check_int("n_obs", n_obs, 1)
    n_pairs = check_int("n_pairs", n_pairs, 1)
    seed = check_int("seed", seed, 0)
    return np.random.default_rng(seed).integers(n_obs, size=(n_pairs, 2)).astype(np.int64)


def _path_correct(path: RoadmapPlan, ns: np.ndarray, s: int, g: int) -> bool:
    states = ns[list(path.nodes)]
    if states[0] != s or states[-1] != g:
        return False
    return bool(_ONE_MOVE[states[:-1], states[1:]].all()) if len(states) > 1 else True


# ----------------------------------------------------------------------------- execution
def plan_moves(plan: RoadmapPlan) -> list[tuple[int, int] | None]:
    """A plan's hop actions as ``(from_column, to_column)`` moves (``None`` where unmapped).

    A hop action maps when it is a pair of distinct columns in ``0..2`` or an int index into
    :data:`~trl_staterep.envs.box_stacking.ACTIONS`; anything else (``None``, other shapes or
    ranges) gives ``None``.

    Example:
        >>> plan_moves(RoadmapPlan((0, 3, 4, 7), ((0, 2), 5, None)))
        [(0, 2), (2, 1), None]
    """
    out: list[tuple[int, int] | None] = []
    for act in plan.actions:
        if isinstance(act, (int, np.integer)) and not isinstance(act, bool):
            out.append(ACTIONS[act] if 0 <= act < len(ACTIONS) else None)
        elif isinstance(act, tuple) and len(act) == 2 and tuple(act) in ACTIONS:
            out.append((int(act[0]), int(act[1])))
        else:
            out.append(None)
    return out


@dataclass(frozen=True)
class PlanExecution:
    """The outcome of running one plan in BoxStacking.

    Attributes:
        reached: the env ended the plan in the goal state exactly.
        final_state: the column heights after the last move.
        n_hops: hops in the plan.
        n_unmapped: hops whose action maps to no move (no action on the edge).
        n_illegal: hops whose move was illegal in the env's state at that point (the env left
            the state unchanged).
    """

    reached: bool
    final_state: tuple[int, int, int]
    n_hops: int
    n_unmapped: int
    n_illegal: int

    @property
    def n_no_legal_move(self) -> int:
        """Hops that did not map to a legal move (unmapped or illegal)."""
        return self.n_unmapped + self.n_illegal


def execute_plan(
    plan: RoadmapPlan,
    start_state: Sequence[int],
    goal_state: Sequence[int],
    env: BoxStackingEnv | None = None,
) -> PlanExecution:
    """Run a roadmap plan's moves in BoxStacking from ``start_state``.

    The env is set to the start through its own API,
    ``reset(options={"state": start, "goal_state": goal})``. Every mapped move is stepped,
    even after an illegal one (the env leaves the state unchanged) and even after the goal is
    passed (a plan that walks through the goal and on is wrong); unmapped hops are skipped.

    Args:
        plan: a :class:`RoadmapPlan` whose actions are ``(from_column, to_column)`` moves (or
            ``ACTIONS`` indices).
        start_state: true column heights of the start observation.
        goal_state: true column heights of the goal observation.
        env: a BoxStacking env to reuse: the class, or ``gym.make("trl_staterep/BoxStacking-v0")``
            (whose 50-step truncation a plan never needs to reach to be judged, since
            the final state is read after every step); ``None`` makes a state-only
            ``BoxStackingEnv`` (no rendering, no step limit).

    Example:
        >>> plan = RoadmapPlan((4, 1, 9), ((0, 2), (0, 1)))
        >>> execute_plan(plan, (3, 1, 0), (1, 2, 1))
        PlanExecution(reached=True, final_state=(1, 2, 1), n_hops=2, n_unmapped=0, n_illegal=0)
    """
    own = env is None
    env = BoxStackingEnv(max_steps=None) if own else env
    try:
        # Read states from info, not env attributes: gym.make's wrappers do not forward them.
        _, info = env.reset(options={"state": start_state, "goal_state": goal_state})
        goal = tuple(int(h) for h in info["goal_state"])
        final = tuple(int(h) for h in info["state"])
        unmapped = illegal = 0
        for move in plan_moves(plan):
            if move is None:
                unmapped += 1
                continue
            _, _, _, _, info = env.step(ACTIONS.index(move))
            illegal += not info["legal"]
            final = tuple(int(h) for h in info["state"])
        return PlanExecution(
            reached=final == goal,
            final_state=final,  # type: ignore[arg-type]
            n_hops=len(plan),
            n_unmapped=unmapped,
            n_illegal=illegal,
        )
    finally:
        if own:
            env.close()


# ----------------------------------------------------------------------------- path scores
def roadmap_path_scores(
    roadmap: LatentSpaceRoadmap,
    node_state: Any,
    holdout_encodings: Any,
    holdout_states: Any,
    n_pairs: int = 1000,
    seed: int = 0,
    execute: bool = True,
) -> dict[str, float]:
    """ "% all" / "% any" path scores, and executed-plan success, over holdout pairs.

    Args:
        roadmap: a fitted roadmap.
        node_state: ``[K]`` state index per node (:func:`node_states` on the training states).
        holdout_encodings: ``[M, d]`` encodings of the holdout observations.
        holdout_states: their true states (``[M, 3]`` or ``[M]``).
        n_pairs: random (start, goal) pairs (1000 in the write-up).
        seed: seed of :func:`sample_start_goal_pairs`.
        execute: also run every path in the env.

    Returns:
        In percent: ``paths_all_pct``, ``paths_any_pct``, ``no_path_pct`` (pairs whose nodes
        are not connected); ``mean_paths`` (shortest paths per pair). With ``execute``:
        ``exec_first_pct`` (the first path, in node-id order, reaches the goal),
        ``exec_all_pct``, ``exec_any_pct``, ``no_legal_move_pct`` (share of executed hops
        that map to no legal move) and ``plans_with_no_legal_move_pct`` (share of paths with
        at least one such hop). ``n_pairs`` as given.
    """
    ns = _node_state(roadmap, node_state)
    z = holdout_encodings
    lab = state_labels(holdout_states, "holdout_states")
    if hasattr(z, "detach"):
        z = z.detach().cpu().numpy()
    z = np.asarray(z)
    if z.ndim != 2 or z.shape[0] != lab.shape[0]:
        raise ValueError(
            f"holdout_encodings must be [M, d] with one row per holdout state ({lab.shape[0]}), "
            f"got {list(z.shape)}"
        )
    execute = check_bool("execute", execute)
    idx = sample_start_goal_pairs(lab.shape[0], n_pairs, seed)
    # A roadmap without nodes (HDBSCAN called every code noise) connects no pair.
    plans = roadmap.plan_many(z[idx[:, 0]], z[idx[:, 1]]) if roadmap.n_nodes else [[]] * len(idx)

    env = BoxStackingEnv(max_steps=None) if execute else None
    n_all = n_any = n_none = n_paths = 0
    ex_first = ex_all = ex_any = hops = bad_hops = paths_bad = executed = 0
    try:
        for (i, j), paths in zip(idx, plans, strict=True):
            s, g = int(lab[i]), int(lab[j])
            n_paths += len(paths)
            if not paths:
                n_none += 1
                continue
            ok = [_path_correct(p, ns, s, g) for p in paths]
            n_all += all(ok)
            n_any += any(ok)
            if execute:
                runs = [execute_plan(p, STATES[s], STATES[g], env) for p in paths]
                reached = [r.reached for r in runs]
                ex_first += reached[0]
                ex_all += all(reached)
                ex_any += any(reached)
                executed += len(runs)
                hops += sum(r.n_hops for r in runs)
                bad_hops += sum(r.n_no_legal_move for r in runs)
                paths_bad += sum(r.n_no_legal_move > 0 for r in runs)
    finally:
        if env is not None:
            env.close()
    pct = 100.0 / n_pairs
    out = {
        "n_pairs": float(n_pairs),
        "paths_all_pct": n_all * pct,
        "paths_any_pct": n_any * pct,
        "no_path_pct": n_none * pct,
        "mean_paths": n_paths / n_pairs,
    }
    if execute:
        out.update(
            exec_first_pct=ex_first * pct,
            exec_all_pct=ex_all * pct,
            exec_any_pct=ex_any * pct,
            no_legal_move_pct=100.0 * bad_hops / hops if hops else 0.0,
            plans_with_no_legal_move_pct=100.0 * paths_bad / executed if executed else 0.0,
        )
    return out


def roadmap_metrics(
    roadmap: LatentSpaceRoadmap,
    states: Any,
    holdout_encodings: Any,
    holdout_states: Any,
    n_pairs: int = 1000,
    seed: int = 0,
    execute: bool = True,
    silhouette_sample_size: int | None = None,
) -> dict[str, float]:
    """Every roadmap metric of write-up 002's table, plus the executed-plan figures.

    Args:
        roadmap: a roadmap built on the training encodings.
        states: true states of those encodings (``[N, 3]`` or ``[N]``).
        holdout_encodings: ``[M, d]`` encodings of the holdout observations.
        holdout_states: their true states.
        n_pairs: random holdout (start, goal) pairs for the path scores.
        seed: seed of those pairs (and of the silhouette sample).
        execute: run the plans in BoxStacking too.
        silhouette_sample_size: see :func:`roadmap_cluster_metrics`.

    Returns:
        :func:`roadmap_cluster_metrics` + ``n_edges``, ``edge_correctness`` +
        :func:`roadmap_path_scores`.

    Example:
        >>> from trl_staterep.envs.box_stacking import enumerate_transitions
        >>> rng = np.random.default_rng(0)
        >>> centre = np.eye(12) * 4.0                       # one point cloud per true state
        >>> lab = np.repeat(np.arange(12), 8)
        >>> z = centre[lab] + 0.01 * rng.normal(size=(96, 12))
        >>> idx = {s: 8 * k for k, s in enumerate(STATES)}  # first point of each state
        >>> pairs = [(idx[a], idx[b] + 1) for a, b in enumerate_transitions()]
        >>> lsr = LatentSpaceRoadmap.build(z, pairs)
        >>> m = roadmap_metrics(lsr, lab, z, lab, n_pairs=50, execute=False)
        >>> m["n_clusters"], m["n_edges"], m["edge_correctness"], m["paths_all_pct"]
        (12.0, 24.0, 1.0, 100.0)
    """
    out = roadmap_cluster_metrics(roadmap, states, silhouette_sample_size, seed)
    ns = node_states(roadmap, states)
    out["n_edges"] = float(roadmap.n_edges)
    out["edge_correctness"] = edge_correctness(roadmap, ns)
    out.update(
        roadmap_path_scores(roadmap, ns, holdout_encodings, holdout_states, n_pairs, seed, execute)
    )
    return out
