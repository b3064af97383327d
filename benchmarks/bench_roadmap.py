"""Latent Space Roadmap: build + 1000 plans on 5000 encodings, against a plain O(N^2) version.

Both contenders run in this process on the same synthetic encodings, interleaved over
``--rounds`` rounds (best round reported), and must return the same plans:

- ``LatentSpaceRoadmap``: HDBSCAN, vectorised centroids and edge grouping, one batched
  nearest-node search, all shortest paths cached per node pair;
- ``naive``: the same HDBSCAN call, then centroids by a Python loop over all points per
  cluster (O(N K)), edges by a Python loop over the pairs with a linear search of the edge list
  (O(P E)), nearest node by a Python loop over the nodes for every query (O(M K)) and
  ``networkx.all_shortest_paths`` recomputed for every query.

Two regimes of write-up 002's sizes (2500 training pairs = 5000 encodings, 1598 action
pairs, 12-D; 1000 holdout start/goal pairs): ``structured`` (one cloud per true state: about
12 clusters, like VAE-A on D_f) and ``fragmented`` (each state split into 60 nuisance
sub-clouds: hundreds of clusters, like the beta-VAE rows).

Usage::

    python benchmarks/bench_roadmap.py [--n-pairs 2500] [--plans 1000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import networkx as nx
import numpy as np
from sklearn.cluster import HDBSCAN

from trl_staterep.data.box_stacking import default_n_action_pairs, sample_pairs
from trl_staterep.envs.box_stacking import STATES
from trl_staterep.eval.roadmap import state_labels
from trl_staterep.planning import LatentSpaceRoadmap


def encodings(labels: np.ndarray, regime: str, rng: np.random.Generator) -> np.ndarray:
    centres = np.eye(12) * 4.0
    z = centres[labels] + 0.05 * rng.normal(size=(labels.size, 12))
    if regime == "fragmented":
        nuisance = rng.normal(size=(60, 12)) * 1.5
        z = z + nuisance[rng.integers(60, size=labels.size)]
    return z


def synthetic(n_pairs: int, n_plans: int, regime: str, seed: int = 0):
    rng = np.random.default_rng(seed)
    rows = sample_pairs("D_f", n_pairs, default_n_action_pairs(n_pairs), rng)
    l1, l2 = state_labels(rows["state1"]), state_labels(rows["state2"])
    z = np.concatenate([encodings(l1, regime, rng), encodings(l2, regime, rng)])
    act = np.flatnonzero(rows["action"] == 1)
    pairs = np.stack([act, act + n_pairs], 1)
    moves = rows["move"][act]
    hold = encodings(rng.integers(len(STATES), size=2 * n_pairs), regime, rng)
    idx = rng.integers(hold.shape[0], size=(n_plans, 2))
    return z, pairs, moves, hold[idx[:, 0]], hold[idx[:, 1]]


def fast(z, pairs, moves, zs, zg):
    t0 = time.perf_counter()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap")
    t1 = time.perf_counter()
    plans = lsr.plan_many(zs, zg)
    t2 = time.perf_counter()
    # The build without HDBSCAN: what load() does with the stored labels (private, on purpose).
    twin = LatentSpaceRoadmap(inverse_action="swap")
    t3 = time.perf_counter()
    twin._assemble(lsr.encodings, lsr.labels, lsr.pairs, lsr.actions)
    graph_s = time.perf_counter() - t3
    out = [[(p.nodes, p.actions) for p in ps] for ps in plans]
    return out, t1 - t0, t2 - t1, graph_s, lsr


def naive(z, pairs, moves, zs, zg):
    t0 = time.perf_counter()
    labels = HDBSCAN(min_cluster_size=5, copy=True).fit_predict(z)
    t_graph = time.perf_counter()
    k = int(labels.max()) + 1
    centers = []
    for c in range(k):
        members = [z[i] for i in range(len(z)) if labels[i] == c]
        centers.append(np.mean(members, axis=0))
    edges: list[tuple[int, int]] = []
    acts: dict[tuple[int, int], list] = {}
    for (i, j), m in zip(pairs.tolist(), moves.tolist(), strict=True):
        u, v = int(labels[i]), int(labels[j])
        if u < 0 or v < 0 or u == v:
            continue
        if (u, v) not in edges and (v, u) not in edges:
            edges.append((u, v))
        acts.setdefault((u, v), []).append(tuple(m))
        acts.setdefault((v, u), []).append((m[1], m[0]))  # the swapped inverse move
    g = nx.Graph()
    g.add_nodes_from(range(k))
    g.add_edges_from(edges)
    t1 = time.perf_counter()

    def nearest(q):
        best, best_d = 0, np.inf
        for c in range(k):
            d = float(np.linalg.norm(q - centers[c]))
            if d < best_d:
                best, best_d = c, d
        return best

    def hop(u, v):
        counts = Counter(acts.get((u, v), []))
        if not counts:
            return None
        top = max(counts.values())
        return min(a for a, c in counts.items() if c == top)

    out = []
    for a, b in zip(zs, zg, strict=True):
        s, t = nearest(a), nearest(b)
        try:
            paths = sorted(nx.all_shortest_paths(g, s, t))
        except nx.NetworkXNoPath:
            paths = []
        hops = [tuple(hop(u, v) for u, v in zip(p[:-1], p[1:], strict=True)) for p in paths]
        out.append([(tuple(p), h) for p, h in zip(paths, hops, strict=True)])
    t2 = time.perf_counter()
    return out, t1 - t0, t2 - t1, t1 - t_graph


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--n-pairs", type=int, default=2500, help="training pairs (2 encodings each)"
    )
    parser.add_argument("--plans", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--regimes", nargs="+", default=["structured", "fragmented"])
    args = parser.parse_args()

    for regime in args.regimes:
        z, pairs, moves, zs, zg = synthetic(args.n_pairs, args.plans, regime)
        best_f = best_n = (np.inf,) * 4
        for _ in range(args.rounds):  # interleaved: both see the same machine load
            pf, bf, qf, gf, lsr = fast(z, pairs, moves, zs, zg)
            pn, bn, qn, gn = naive(z, pairs, moves, zs, zg)
            if pf != pn:
                raise SystemExit(f"{regime}: the two contenders returned different plans")
            best_f = min(best_f, (bf + qf, bf, qf, gf))
            best_n = min(best_n, (bn + qn, bn, qn, gn))
        tf, bf, qf, gf = best_f
        tn, bn, qn, gn = best_n
        n_paths = sum(len(p) for p in pf)
        print(
            f"{regime}: {z.shape[0]} encodings x {z.shape[1]}, {len(pairs)} action pairs, "
            f"{args.plans} plans ({n_paths} shortest paths) -> {lsr.n_nodes} nodes, "
            f"{lsr.n_edges} edges; best of {args.rounds} rounds"
        )
        print(
            f"  LatentSpaceRoadmap: build {bf:.3f} s (graph part {gf:.4f} s) + plans "
            f"{qf:.3f} s = {tf:.3f} s"
        )
        print(
            f"  naive O(N^2)      : build {bn:.3f} s (graph part {gn:.4f} s) + plans "
            f"{qn:.3f} s = {tn:.3f} s"
        )
        print(
            f"  ratio naive / ours: total {tn / tf:.1f}x, graph part {gn / gf:.1f}x, "
            f"plans {qn / qf:.1f}x, graph + plans {(gn + qn) / (gf + qf):.1f}x "
            "(the rest is the same HDBSCAN call)",
            flush=True,
        )


if __name__ == "__main__":
    main()
