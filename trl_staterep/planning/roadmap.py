"""The Latent Space Roadmap (write-up 002, appendix 5.2): a graph of clusters in latent space.

Building it takes three steps, as the write-up and ``shared/reference/methods.md`` define:

1. a reference graph: one vertex per encoded observation, an edge per *action pair*
   ``(i, j)`` (two observations one action apart);
2. HDBSCAN (``sklearn.cluster.HDBSCAN``, minimum cluster size 5 by default) clusters the
   encodings; each cluster is one roadmap node, represented by its centroid; noise points
   (HDBSCAN label -1) belong to no node;
3. two nodes are joined when some action pair has one end in each; the edge keeps the actions
   of the pairs that made it, per direction.

Planning encodes nothing itself: :meth:`LatentSpaceRoadmap.plan` takes a start and a goal code,
picks the nearest node of each and returns **all** shortest paths between them (the paths
``networkx.all_shortest_paths`` gives on :attr:`~LatentSpaceRoadmap.graph`, enumerated from a
cached breadth-first search per goal node), each with the action sequence read off its edges.

Choices made where the write-up is silent (all documented on the class):

- the centroid is the arithmetic mean of a cluster's members (not a medoid, and not HDBSCAN's
  probability-weighted ``centroids_``);
- "nearest node" means the smallest Euclidean distance to a node's centroid (ties go to the
  lower node id);
- edges are undirected (24 for box stacking's state graph) and unweighted: a shortest path has
  the fewest hops;
- a hop's action is the one observed most often on that edge in the hop's direction; with
  ``inverse_action="swap"`` an action ``(a, b)`` seen in the other direction counts as
  ``(b, a)`` (box stacking's ``(from_column, to_column)`` moves undo each other that way).
  Ties go to the smallest action; a hop with no usable action gets ``None``.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix

from trl_staterep.validation import check_bool, check_choice, check_int

__all__ = ["INVERSE_ACTIONS", "LatentSpaceRoadmap", "RoadmapPlan"]

#: Accepted ``inverse_action`` rules: ``None`` (actions are only used in the direction they were
#: observed) or ``"swap"`` (an action ``(a, b)`` from u to v is ``(b, a)`` from v to u).
INVERSE_ACTIONS: tuple[str | None, ...] = (None, "swap")

_FORMAT = "trl_staterep.latent_space_roadmap"
_VERSION = 1
_OWNER = "LatentSpaceRoadmap"

Action = Any  # an int, or a tuple of ints (e.g. a (from_column, to_column) move)


@dataclass(frozen=True)
class RoadmapPlan:
    """One shortest path through the roadmap.

    Attributes:
        nodes: node ids from the start node to the goal node (a single node when both codes
            fall nearest to the same node).
        actions: one action per hop (``len(nodes) - 1`` of them); ``None`` where the edge holds
            no action usable in that direction (no actions given, or only the opposite
            direction seen and no ``inverse_action``).
    """

    nodes: tuple[int, ...]
    actions: tuple[Action | None, ...]

    def __len__(self) -> int:
        """Number of hops."""
        return len(self.actions)

    def __bool__(self) -> bool:
        # A plan is found even with zero hops (start and goal at one node): ``if plan:``
        # must not read it as the ``None`` of no path.
        return True


# ----------------------------------------------------------------------------- validation
def _as_array(x: Any, name: str) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{_OWNER}: {name} must be a numeric array ({err})") from None


def _check_encodings(x: Any, name: str = "encodings") -> np.ndarray:
    arr = _as_array(x, name)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(
            f"{_OWNER}: {name} must be a real-valued [N, d] array, got dtype {arr.dtype}"
        )
    if arr.ndim != 2 or arr.shape[0] < 2 or arr.shape[1] < 1:
        raise ValueError(
            f"{_OWNER}: {name} must have shape [N, d] with N >= 2 and d >= 1, got {list(arr.shape)}"
        )
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr).all(1))
        raise ValueError(
            f"{_OWNER}: {name} contains NaN or inf in {bad.size} row(s), first rows "
            f"{bad[:5].tolist()}"
        )
    return arr


def _check_pairs(pairs: Any, n: int) -> np.ndarray:
    arr = _as_array(pairs, "pairs")
    if arr.size == 0:
        return np.zeros((0, 2), np.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(
            f"{_OWNER}: pairs must be an int array of shape [P, 2] (indices (i, j) of action "
            f"pairs into encodings), got shape {list(arr.shape)}"
        )
    if not np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_:
        raise ValueError(f"{_OWNER}: pairs must hold integer indices, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    bad = np.flatnonzero(((arr < 0) | (arr >= n)).any(1))
    if bad.size:
        raise ValueError(
            f"{_OWNER}: pairs must index encodings in [0, {n}), got {bad.size} pair(s) out of "
            f"range, e.g. pairs[{bad[0]}] = {arr[bad[0]].tolist()}"
        )
    return arr


def _check_actions(actions: Any, n_pairs: int) -> np.ndarray | None:
    if actions is None:
        return None
    arr = _as_array(actions, "actions")
    if arr.ndim not in (1, 2) or arr.shape[0] != n_pairs:
        raise ValueError(
            f"{_OWNER}: actions must have shape [P] or [P, k] with P = len(pairs) = {n_pairs}, "
            f"got {list(arr.shape)}"
        )
    if n_pairs and (not np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_):
        raise ValueError(f"{_OWNER}: actions must be integers, got dtype {arr.dtype}")
    return arr.astype(np.int64)


# ----------------------------------------------------------------------------- roadmap
class LatentSpaceRoadmap:
    """Latent Space Roadmap over HDBSCAN clusters of encodings, planned with networkx.

    Args:
        min_cluster_size: HDBSCAN's minimum cluster size (5 in the write-up).
        min_samples: HDBSCAN's ``min_samples``; ``None`` uses ``min_cluster_size`` (the
            HDBSCAN default the write-up ran with).
        inverse_action: how to use an action seen from v to u when planning a hop from u to v:
            ``None`` (not at all) or ``"swap"`` (``(a, b)`` becomes ``(b, a)``; needs actions
            of shape ``[P, 2]``, as box stacking's ``(from_column, to_column)`` moves).
        allow_single_cluster: HDBSCAN's option of the same name. Off (the write-up's
            setting), encodings of a single state form no cluster at all, only noise; on,
            they form one node.

    After :meth:`fit` (or :meth:`build`), the roadmap has ``encodings`` ``[N, d]``, ``labels``
    ``[N]`` (cluster per encoding, -1 for noise), ``centers`` ``[K, d]`` (node ``k`` is cluster
    ``k``), ``pairs`` ``[P, 2]``, ``actions`` (``None``, ``[P]`` or ``[P, k]``) and ``graph`` (a
    ``networkx.Graph``; node attributes ``center`` and ``size``; edge attributes ``n_pairs``
    and ``actions``, a dict ``{(u, v): Counter(action -> count)}`` per observed direction).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> means = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
        >>> z = np.repeat(means, 6, axis=0) + 0.05 * rng.normal(size=(18, 2))
        >>> pairs = [(0, 6), (7, 12)]            # cluster 0 -> 1 and 1 -> 2
        >>> moves = [(0, 1), (1, 2)]             # the action behind each pair
        >>> lsr = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap")
        >>> lsr.n_nodes, lsr.n_edges
        (3, 2)
        >>> [p.actions for p in lsr.plan([0.1, 0.0], [19.0, 0.0])]
        [((0, 1), (1, 2))]
        >>> [p.actions for p in lsr.plan([19.0, 0.0], [0.1, 0.0])]
        [((2, 1), (1, 0))]
    """

    def __init__(
        self,
        min_cluster_size: int = 5,
        min_samples: int | None = None,
        inverse_action: str | None = None,
        allow_single_cluster: bool = False,
    ) -> None:
        self.allow_single_cluster = check_bool(
            "allow_single_cluster", allow_single_cluster, owner=_OWNER
        )
        self.min_cluster_size = check_int("min_cluster_size", min_cluster_size, 2, owner=_OWNER)
        self.min_samples = check_int("min_samples", min_samples, 1, owner=_OWNER, allow_none=True)
        self.inverse_action = check_choice(
            "inverse_action", inverse_action, INVERSE_ACTIONS, owner=_OWNER
        )
        self.encodings: np.ndarray | None = None
        self.labels: np.ndarray | None = None
        self.centers: np.ndarray | None = None
        self.pairs: np.ndarray | None = None
        self.actions: np.ndarray | None = None
        self.graph: nx.Graph | None = None
        self._center_mean: np.ndarray | None = None
        self._centred: np.ndarray | None = None
        self._center_sq: np.ndarray | None = None
        self._path_cache: dict[tuple[int, int], list[RoadmapPlan]] = {}
        self._hops_cache: dict[int, np.ndarray] = {}
        self._hop_cache: dict[tuple[int, int], Action | None] = {}
        self._adjacency = None
        self._neighbours: list[list[int]] = []

    # ------------------------------------------------------------------ building
    @classmethod
    def build(
        cls, encodings: Any, pairs: Any, actions: Any | None = None, **kwargs: Any
    ) -> LatentSpaceRoadmap:
        """``LatentSpaceRoadmap(**kwargs).fit(encodings, pairs, actions)``."""
        return cls(**kwargs).fit(encodings, pairs, actions)

    @classmethod
    def from_pair_encodings(
        cls,
        z1: Any,
        z2: Any,
        action: Any,
        moves: Any | None = None,
        **kwargs: Any,
    ) -> LatentSpaceRoadmap:
        """Build from the encodings of a pair dataset (D_f / D_l / D_r / D_m rows).

        The encodings of all ``image1`` then all ``image2`` are clustered together; row ``r``
        with ``action[r] = 1`` becomes the action pair ``(r, N + r)``, carrying ``moves[r]``.

        Args:
            z1: ``[N, d]`` encodings of ``image1``.
            z2: ``[N, d]`` encodings of ``image2``.
            action: ``[N]`` flags, 1 for an action pair.
            moves: ``[N, k]`` or ``[N]`` actions per row (the dataset's ``move``), or ``None``.
            **kwargs: constructor arguments (``min_cluster_size``, ``inverse_action``...).

        Example:
            >>> z1 = np.repeat([[0.0], [5.0]], 6, axis=0)
            >>> z2 = z1[::-1].copy()
            >>> lsr = LatentSpaceRoadmap.from_pair_encodings(z1, z2, np.ones(12, int))
            >>> lsr.encodings.shape, lsr.n_nodes, lsr.n_edges
            ((24, 1), 2, 1)
        """
        a = _as_array(z1, "z1")
        b = _as_array(z2, "z2")
        flags = _as_array(action, "action").reshape(-1)
        if a.shape != b.shape or a.ndim != 2 or flags.shape[0] != a.shape[0]:
            raise ValueError(
                f"{_OWNER}: z1 and z2 must both be [N, d] and action [N], got "
                f"{list(a.shape)}, {list(b.shape)} and {list(flags.shape)}"
            )
        binary = np.isin(flags, (0, 1))
        if not binary.all():  # 2, 0.5 or -1 made no edge, without a word
            bad = flags[~binary][:5].tolist()
            raise ValueError(f"{_OWNER}: action flags must be 0 or 1, got values such as {bad}")
        rows = np.flatnonzero(flags == 1)
        n = a.shape[0]
        pairs = np.stack([rows, rows + n], axis=1)
        acts = None
        if moves is not None:
            m = _as_array(moves, "moves")
            if m.shape[0] != n:
                raise ValueError(f"{_OWNER}: moves must have N = {n} rows, got {list(m.shape)}")
            acts = m[rows]
        return cls(**kwargs).fit(np.concatenate([a, b], 0), pairs, acts)

    def fit(self, encodings: Any, pairs: Any, actions: Any | None = None) -> LatentSpaceRoadmap:
        """Cluster ``encodings`` with HDBSCAN and join clusters along the action pairs.

        Args:
            encodings: ``[N, d]`` finite codes (numpy or torch).
            pairs: ``[P, 2]`` indices ``(i, j)`` into ``encodings`` of the action pairs
                (observation ``j`` one action after ``i``).
            actions: ``None`` or the ``[P]`` / ``[P, k]`` integer action of each pair.

        Returns:
            ``self``.

        Raises:
            ValueError: on a wrong shape, NaN/inf encodings, pairs out of range, actions
                whose length differs from the pairs', or fewer encodings than HDBSCAN's
                ``min_samples``.
        """
        from sklearn.cluster import HDBSCAN

        z = _check_encodings(encodings)
        p = _check_pairs(pairs, z.shape[0])
        a = _check_actions(actions, p.shape[0])
        if self.inverse_action == "swap" and a is not None and (a.ndim != 2 or a.shape[1] != 2):
            raise ValueError(
                f"{_OWNER}: inverse_action='swap' needs actions of shape [P, 2], got "
                f"{list(a.shape)}"
            )
        need = self.min_samples if self.min_samples is not None else self.min_cluster_size
        if z.shape[0] < need:
            # HDBSCAN's own error names neither the roadmap nor the setting to change.
            raise ValueError(
                f"{_OWNER}: fit needs at least min_samples = {need} encodings "
                f"(min_samples, or min_cluster_size when min_samples is None), got "
                f"{z.shape[0]}; lower min_samples / min_cluster_size or pass more encodings"
            )
        hdb = HDBSCAN(
            min_cluster_size=self.min_cluster_size,
            min_samples=self.min_samples,
            allow_single_cluster=self.allow_single_cluster,
            copy=True,
        )
        labels = hdb.fit_predict(z).astype(np.int64)
        self._assemble(z, labels, p, a)
        return self

    def _assemble(
        self, z: np.ndarray, labels: np.ndarray, pairs: np.ndarray, actions: np.ndarray | None
    ) -> None:
        k = int(labels.max()) + 1 if labels.size else 0
        self.encodings, self.labels, self.pairs, self.actions = z, labels, pairs, actions
        members = labels >= 0
        sizes = np.bincount(labels[members], minlength=k)
        sums = np.zeros((k, z.shape[1]))
        np.add.at(sums, labels[members], z[members])
        self.centers = sums / np.maximum(sizes, 1)[:, None]
        # codes are compared to centres taken about their mean: ||c||^2 - 2 z.c far from the
        # origin loses the gaps between nodes to rounding (latents at 1e4 spaced 1e-4 apart)
        # (any shift gives the same argmin; the mean keeps the numbers small. No nodes: zeros)
        self._center_mean = self.centers.sum(0) / max(len(self.centers), 1)
        self._centred = self.centers - self._center_mean
        self._center_sq = (self._centred**2).sum(1)
        self._path_cache = {}

        g = nx.Graph()
        for node in range(k):
            g.add_node(node, center=self.centers[node], size=int(sizes[node]))
        ends = labels[pairs] if pairs.size else np.zeros((0, 2), np.int64)
        keep = np.flatnonzero((ends >= 0).all(1) & (ends[:, 0] != ends[:, 1]))
        for idx in keep:
            u, v = int(ends[idx, 0]), int(ends[idx, 1])
            if g.has_edge(u, v):
                data = g.edges[u, v]
                data["n_pairs"] += 1
            else:
                g.add_edge(u, v, n_pairs=1, actions={})
                data = g.edges[u, v]
            if actions is not None:
                data["actions"].setdefault((u, v), Counter())[self._action(actions[idx])] += 1
        self.graph = g
        self._hops_cache, self._hop_cache = {}, {}
        edge_ends = np.array(list(g.edges), np.int64).reshape(-1, 2)
        both = np.concatenate([edge_ends, edge_ends[:, ::-1]])
        self._adjacency = csr_matrix((np.ones(len(both)), (both[:, 0], both[:, 1])), shape=(k, k))
        self._adjacency.sort_indices()
        ptr, idx = self._adjacency.indptr, self._adjacency.indices.tolist()
        self._neighbours = [idx[ptr[u] : ptr[u + 1]] for u in range(k)]

    @staticmethod
    def _action(row: np.ndarray) -> Action:
        return int(row) if row.ndim == 0 else tuple(int(x) for x in row)

    # ------------------------------------------------------------------ queries
    def _require_fit(self) -> nx.Graph:
        if self.graph is None:
            raise RuntimeError(f"{_OWNER}: call fit() or build() before using the roadmap")
        return self.graph

    @property
    def n_nodes(self) -> int:
        """Number of roadmap nodes (clusters)."""
        return self._require_fit().number_of_nodes()

    @property
    def n_edges(self) -> int:
        """Number of (undirected) roadmap edges."""
        return self._require_fit().number_of_edges()

    @property
    def noise_mask(self) -> np.ndarray:
        """``[N]`` bool, True for the encodings HDBSCAN left as noise (in no node)."""
        self._require_fit()
        return self.labels < 0

    def edge_actions(self, u: int, v: int) -> Counter:
        """Counts of the actions usable to go from node ``u`` to node ``v``.

        Actions observed from ``u`` to ``v`` count as they are; with ``inverse_action="swap"``
        those observed from ``v`` to ``u`` count swapped. An empty ``Counter`` when the edge
        holds no usable action.

        Raises:
            KeyError: if ``u`` and ``v`` are not joined by an edge.
        """
        g = self._require_fit()
        if not g.has_edge(u, v):
            raise KeyError(f"{_OWNER}: no edge between nodes {u} and {v}")
        stored = g.edges[u, v]["actions"]
        counts = Counter(stored.get((u, v), {}))
        if self.inverse_action == "swap":
            for act, c in stored.get((v, u), {}).items():
                counts[(act[1], act[0])] += c
        return counts

    def hop_action(self, u: int, v: int) -> Action | None:
        """The most often observed action from ``u`` to ``v`` (ties: the smallest), or None."""
        key = (int(u), int(v))
        if key not in self._hop_cache:
            counts = self.edge_actions(u, v)
            best = max(counts.values(), default=0)
            self._hop_cache[key] = min((a for a, c in counts.items() if c == best), default=None)
        return self._hop_cache[key]

    def nearest_nodes(self, z: Any) -> np.ndarray:
        """Node id nearest (Euclidean, to the centroid) to each code of ``z`` ``[M, d]`` or ``[d]``.

        Raises:
            ValueError: if the roadmap has no node, or ``z`` is not finite or of the wrong width.
        """
        self._require_fit()
        if self.n_nodes == 0:
            raise ValueError(f"{_OWNER}: the roadmap has no nodes (HDBSCAN found only noise)")
        arr = _as_array(z, "z")
        if arr.ndim == 1:
            arr = arr[None]
        d = self.centers.shape[1]
        if arr.ndim != 2 or arr.shape[1] != d:
            raise ValueError(
                f"{_OWNER}: codes must have shape [M, {d}] or [{d}], got {list(arr.shape)}"
            )
        if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
            raise ValueError(f"{_OWNER}: codes must be real numbers, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if not np.isfinite(arr).all():
            raise ValueError(f"{_OWNER}: codes contain NaN or inf")
        out = np.empty(arr.shape[0], np.int64)
        # ||z - c||^2 = ||z||^2 - 2 z.c + ||c||^2; ||z||^2 does not change the argmin. Both
        # are taken about the centres' mean (see fit). Chunks bound the [M, K] matrix.
        arr = arr - self._center_mean
        for s in range(0, arr.shape[0], 4096):
            block = arr[s : s + 4096]
            out[s : s + 4096] = np.argmin(self._center_sq[None] - 2.0 * block @ self._centred.T, 1)
        return out

    def paths_between(self, start: int, goal: int) -> list[RoadmapPlan]:
        """All shortest paths (fewest hops) from node ``start`` to node ``goal``.

        The paths are those of ``networkx.all_shortest_paths(self.graph, start, goal)``, in
        sorted order (``tests/test_roadmap.py`` checks this on every node pair of a
        fragmented roadmap). They are enumerated from one breadth-first search per goal node
        (``scipy.sparse.csgraph``, cached), which walks only the nodes one hop closer to the
        goal, instead of networkx's full search from the start on every query: 1000 plans on a
        roadmap of hundreds of nodes take a fraction of a second (``benchmarks/bench_roadmap.py``).

        Returns:
            An empty list when no path joins them. Results are cached per node pair.
        """
        g = self._require_fit()
        for name, node in (("start", start), ("goal", goal)):
            if not g.has_node(node):
                raise ValueError(
                    f"{_OWNER}: {name} must be a node id in [0, {self.n_nodes}), got {node!r}"
                )
        key = (int(start), int(goal))
        if key not in self._path_cache:
            self._path_cache[key] = [
                RoadmapPlan(
                    p, tuple(self.hop_action(u, v) for u, v in zip(p[:-1], p[1:], strict=True))
                )
                for p in self._shortest_paths(*key)
            ]
        return list(self._path_cache[key])

    def _hops_to(self, goal: int) -> np.ndarray:
        if goal not in self._hops_cache:
            from scipy.sparse.csgraph import shortest_path

            d = shortest_path(self._adjacency, unweighted=True, indices=goal)
            self._hops_cache[goal] = np.where(np.isfinite(d), d, -1).astype(np.int64)
        return self._hops_cache[goal]

    def _shortest_paths(self, start: int, goal: int) -> list[tuple[int, ...]]:
        hops = self._hops_to(goal)
        if hops[start] < 0:
            return []
        # Python lists: per-node numpy indexing costs more than the few neighbours it reads.
        hops, nbrs = hops.tolist(), self._neighbours
        out: list[tuple[int, ...]] = []
        # Depth-first over the nodes one hop closer to the goal; neighbours are pushed in
        # reverse so paths come out in sorted order. A stack, not recursion: paths in a
        # fragmented roadmap can be longer than Python's recursion limit.
        stack: list[tuple[int, ...]] = [(start,)]
        while stack:
            path = stack.pop()
            u = path[-1]
            if u == goal:
                out.append(path)
                continue
            closer = hops[u] - 1
            stack.extend(path + (n,) for n in reversed(nbrs[u]) if hops[n] == closer)
        return out

    def plan(self, z_start: Any, z_goal: Any) -> list[RoadmapPlan]:
        """All shortest paths from the node nearest ``z_start`` to the node nearest ``z_goal``.

        Args:
            z_start: ``[d]`` start code.
            z_goal: ``[d]`` goal code.

        Returns:
            The paths in lexicographic order of their node ids; empty if the nodes are in
            different connected components.
        """
        ends = []
        for name, z in (("z_start", z_start), ("z_goal", z_goal)):
            node = self.nearest_nodes(z)
            if node.size != 1:
                raise ValueError(
                    f"{_OWNER}: {name} must be one code [d]; use plan_many for [M, d] codes"
                )
            ends.append(int(node[0]))
        return self.paths_between(*ends)

    def plan_many(self, z_start: Any, z_goal: Any) -> list[list[RoadmapPlan]]:
        """:meth:`plan` for ``[M, d]`` start and goal codes (one nearest-node search each).

        Example:
            >>> z = np.repeat([[0.0], [5.0]], 5, axis=0)
            >>> lsr = LatentSpaceRoadmap.build(z, [(0, 9)])
            >>> [len(p[0]) for p in lsr.plan_many([[0.0], [0.0]], [[5.0], [0.0]])]
            [1, 0]
        """
        s = self.nearest_nodes(z_start)
        g = self.nearest_nodes(z_goal)
        if s.shape != g.shape:
            raise ValueError(
                f"{_OWNER}: z_start and z_goal must hold as many codes, got {s.size} and {g.size}"
            )
        return [self.paths_between(int(a), int(b)) for a, b in zip(s, g, strict=True)]

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the roadmap to ``path`` (an ``.npz`` of plain arrays, no pickles).

        The file keeps the encodings, HDBSCAN's labels, the pairs and their actions, so
        :meth:`load` rebuilds the same graph without clustering again. Written to a temporary
        file first and moved into place, so an interrupted save leaves no half file.
        """
        self._require_fit()
        path = Path(path)
        meta = {
            "format": _FORMAT,
            "version": _VERSION,
            "min_cluster_size": self.min_cluster_size,
            "min_samples": self.min_samples,
            "inverse_action": self.inverse_action,
            "allow_single_cluster": self.allow_single_cluster,
            "has_actions": self.actions is not None,
        }
        arrays = {
            "encodings": self.encodings,
            "labels": self.labels,
            "pairs": self.pairs,
            "actions": self.actions if self.actions is not None else np.zeros(0, np.int64),
            "meta": np.array(json.dumps(meta)),
        }
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> LatentSpaceRoadmap:
        """Read a roadmap written by :meth:`save`.

        Example:
            >>> import tempfile
            >>> z = np.repeat([[0.0], [5.0]], 5, axis=0)
            >>> lsr = LatentSpaceRoadmap.build(z, [(0, 9)], [3])
            >>> f = lsr.save(Path(tempfile.mkdtemp()) / "lsr.npz")
            >>> back = LatentSpaceRoadmap.load(f)
            >>> back.n_edges, back.hop_action(0, 1)
            (1, 3)
        """
        try:
            loaded = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:  # not numpy's, or pickled objects
            raise ValueError(
                f"{_OWNER}: {str(path)!r} is not a roadmap file (the .npz that save() writes): {err}"
            ) from None
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ValueError(
                f"{_OWNER}: {str(path)!r} holds one array of shape {list(np.shape(loaded))}, not "
                "a roadmap (the .npz that save() writes)"
            )
        with loaded as data:
            try:
                meta = json.loads(str(data["meta"]))
            except KeyError:
                raise ValueError(f"{_OWNER}: {str(path)!r} holds no roadmap (no 'meta')") from None
            if meta.get("format") != _FORMAT or meta.get("version") != _VERSION:
                raise ValueError(
                    f"{_OWNER}: {str(path)!r} is not a version-{_VERSION} roadmap file "
                    f"(format {meta.get('format')!r}, version {meta.get('version')!r})"
                )
            lsr = cls(
                meta["min_cluster_size"],
                meta["min_samples"],
                meta["inverse_action"],
                # files of before the option have it off
                bool(meta.get("allow_single_cluster", False)),
            )
            actions = data["actions"] if meta["has_actions"] else None
            lsr._assemble(data["encodings"], data["labels"], data["pairs"], actions)
        return lsr

    # ------------------------------------------------------------------ drawing
    def project_2d(self, method: str = "pca", seed: int = 0) -> np.ndarray:
        """The encodings in 2-D: ``"pca"`` (scikit-learn) or ``"tsne"`` (slower).

        Returns:
            ``[N, 2]`` coordinates (a 1-D latent gets a zero second axis).
        """
        self._require_fit()
        check_choice("method", method, ("pca", "tsne"), owner=_OWNER)
        z = self.encodings
        if z.shape[1] == 1:
            return np.concatenate([z - z.mean(), np.zeros_like(z)], 1)
        if z.shape[1] == 2 and method == "pca":
            return z - z.mean(0)
        if method == "pca":
            from sklearn.decomposition import PCA

            return PCA(2, random_state=seed).fit_transform(z)
        from sklearn.manifold import TSNE

        perplexity = min(30.0, max(2.0, (z.shape[0] - 1) / 3))
        return TSNE(2, perplexity=perplexity, random_state=seed, init="pca").fit_transform(z)

    def draw(
        self,
        path: str | os.PathLike | None = None,
        *,
        point_labels: Sequence[int] | np.ndarray | None = None,
        plan: RoadmapPlan | None = None,
        projection: str = "pca",
        title: str = "",
        seed: int = 0,
    ):
        """Draw the encodings, the nodes and the edges over a 2-D projection.

        A node sits at the mean 2-D position of its members (for PCA that is the projected
        centroid; t-SNE cannot project new points). Noise points are grey crosses.

        Args:
            path: PNG file to write, or ``None`` to only return the figure.
            point_labels: ``[N]`` integer colour per encoding (e.g. the true state index);
                ``None`` colours by cluster.
            plan: a plan to draw in red over the graph.
            projection: ``"pca"`` or ``"tsne"``.
            title: figure title.
            seed: seed of the projection.

        Returns:
            The ``matplotlib.figure.Figure`` (built without pyplot: no display or global
            backend change needed; PNGs go through the Agg canvas).

        Example:
            >>> z = np.repeat([[0.0, 0.0], [5.0, 1.0]], 5, axis=0)
            >>> fig = LatentSpaceRoadmap.build(z, [(0, 9)]).draw()
            >>> len(fig.axes)
            1
        """
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure

        g = self._require_fit()
        check_choice("projection", projection, ("pca", "tsne"), owner=f"{_OWNER}.draw")
        k_nodes = self.n_nodes
        if plan is not None and any(not 0 <= int(n) < k_nodes for n in plan.nodes):
            raise ValueError(
                f"{_OWNER}.draw: the plan's nodes {list(plan.nodes)} are not nodes of this "
                f"roadmap (0 to {k_nodes - 1}): a plan of another roadmap?"
            )
        xy = self.project_2d(projection, seed)
        if point_labels is None:
            colours = self.labels
        else:
            colours = np.asarray(point_labels).reshape(-1)
            if colours.shape[0] != xy.shape[0]:
                raise ValueError(
                    f"{_OWNER}: point_labels must have one entry per encoding ({xy.shape[0]}), "
                    f"got {colours.shape[0]}"
                )
        k = self.n_nodes
        node_xy = np.zeros((k, 2))
        members = self.labels >= 0
        if k:
            sums = np.zeros((k, 2))
            np.add.at(sums, self.labels[members], xy[members])
            node_xy = sums / np.maximum(np.bincount(self.labels[members], minlength=k), 1)[:, None]

        fig = Figure(figsize=(6.0, 5.2))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        noise = ~members
        if noise.any():
            ax.scatter(xy[noise, 0], xy[noise, 1], c="0.7", marker="x", s=8, label="noise")
        ax.scatter(xy[members, 0], xy[members, 1], c=colours[members], cmap="tab20", s=6, alpha=0.5)
        if g.number_of_edges():
            segs = [(node_xy[u], node_xy[v]) for u, v in g.edges]
            ax.add_collection(LineCollection(segs, colors="k", linewidths=0.6, alpha=0.6))
        if k:
            ax.scatter(node_xy[:, 0], node_xy[:, 1], c="k", s=18, zorder=3)
        if plan is not None and len(plan.nodes):
            pts = node_xy[list(plan.nodes)]
            ax.plot(pts[:, 0], pts[:, 1], "r-o", lw=2, ms=5, zorder=4)
        ax.set_title(
            title or f"Latent Space Roadmap: {k} nodes, {g.number_of_edges()} edges", fontsize=10
        )
        ax.set_xlabel(f"{projection} 1")
        ax.set_ylabel(f"{projection} 2")
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, format="png", dpi=120)
        return fig

    def __repr__(self) -> str:
        if self.graph is None:
            return f"{_OWNER}(min_cluster_size={self.min_cluster_size}, unfitted)"
        return (
            f"{_OWNER}(min_cluster_size={self.min_cluster_size}, nodes={self.n_nodes}, "
            f"edges={self.n_edges}, encodings={self.encodings.shape[0]}, "
            f"noise={int(self.noise_mask.sum())})"
        )
