"""Latent Space Roadmap (trl_staterep.planning.roadmap) and its metrics (trl_staterep.eval.roadmap).

Hand-built embeddings with known answers: one tight point cloud per true box-stacking state
(the perfect embedding), two states merged into one cloud, isolated noise points, and small
2-D graphs whose shortest paths can be listed by hand.
"""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from trl_staterep.data.box_stacking import sample_pairs
from trl_staterep.envs.box_stacking import (
    STATES,
    enumerate_directed_transitions,
    enumerate_transitions,
    move_between,
)
from trl_staterep.eval import (
    cluster_homogeneity,
    edge_correctness,
    execute_plan,
    node_states,
    roadmap_cluster_metrics,
    roadmap_metrics,
    sample_start_goal_pairs,
    state_labels,
)
from trl_staterep.planning import LatentSpaceRoadmap, RoadmapPlan

PER_STATE = 8
CENTRES = np.eye(12) * 4.0  # state k sits at 4 * e_k: all states equally far apart


def _cloud(labels: np.ndarray, seed: int, noise: float = 0.01) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return CENTRES[labels] + noise * rng.normal(size=(labels.size, 12))


def _perfect(seed: int = 0, directed: bool = False):
    """Encodings of PER_STATE observations per state, and the true transitions as pairs."""
    lab = np.repeat(np.arange(12), PER_STATE)
    z = _cloud(lab, seed)
    first = {s: PER_STATE * k for k, s in enumerate(STATES)}
    if directed:
        trans = [(a, m, b) for a, m, b in enumerate_directed_transitions()]
    else:
        trans = [(a, move_between(a, b), b) for a, b in enumerate_transitions()]
    # Different members of a state's cloud on each pair, so edges do not hinge on one point.
    pairs = [
        (first[a] + k % PER_STATE, first[b] + (k + 3) % PER_STATE)
        for k, (a, _, b) in enumerate(trans)
    ]
    moves = [m for _, m, _ in trans]
    return z, lab, np.array(pairs), np.array(moves)


def _holdout(n: int = 240, seed: int = 1):
    lab = np.arange(n) % 12
    return _cloud(lab, seed), np.array([STATES[i] for i in lab])


def _node_of_state(lsr: LatentSpaceRoadmap, k: int) -> int:
    return int(lsr.nearest_nodes(CENTRES[k])[0])


# ----------------------------------------------------------------------------- perfect case
def test_perfect_embedding_recovers_the_state_graph():
    z, lab, pairs, moves = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap")
    hz, hstates = _holdout()
    m = roadmap_metrics(lsr, lab, hz, hstates, n_pairs=300, seed=0)
    assert m["n_clusters"] == 12 and m["n_edges"] == 24
    assert m["homogeneity"] == 1.0 and m["noise_fraction"] == 0.0
    assert m["v_homogeneity"] == pytest.approx(1.0) and m["v_completeness"] == pytest.approx(1.0)
    assert m["silhouette"] > 0.99
    assert m["edge_correctness"] == 1.0
    assert m["paths_all_pct"] == 100.0 and m["paths_any_pct"] == 100.0
    assert m["no_path_pct"] == 0.0
    # Executed in the env, every plan ends in the goal state and every hop is a legal move.
    assert m["exec_first_pct"] == m["exec_all_pct"] == m["exec_any_pct"] == 100.0
    assert m["no_legal_move_pct"] == 0.0 and m["plans_with_no_legal_move_pct"] == 0.0
    # The roadmap is the state graph: its edges, read through the node states, are the 24.
    ns = node_states(lsr, lab)
    assert sorted(ns.tolist()) == list(range(12))
    edges = {tuple(sorted((STATES[ns[u]], STATES[ns[v]]))) for u, v in lsr.graph.edges}
    assert edges == set(enumerate_transitions())


def test_perfect_embedding_centroids_are_the_member_means():
    z, lab, pairs, moves = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves)
    for k in range(12):
        node = _node_of_state(lsr, k)
        np.testing.assert_allclose(lsr.centers[node], z[lab == k].mean(0))
        assert lsr.graph.nodes[node]["size"] == PER_STATE


def test_both_directions_of_a_move_make_one_undirected_edge():
    z, lab, pairs, moves = _perfect(directed=True)
    assert len(pairs) == 48
    lsr = LatentSpaceRoadmap.build(z, pairs, moves)
    assert lsr.n_edges == 24
    assert all(d["n_pairs"] == 2 for _, _, d in lsr.graph.edges(data=True))
    # Each direction carries its own observed move: no inverse rule needed.
    a, b = STATES.index((3, 1, 0)), STATES.index((2, 1, 1))
    u, v = _node_of_state(lsr, a), _node_of_state(lsr, b)
    assert lsr.hop_action(u, v) == (0, 2) and lsr.hop_action(v, u) == (2, 0)


def test_actions_seen_one_way_plan_the_other_way_only_with_swap():
    z, lab, pairs, moves = _perfect()
    # enumerate_transitions sorts each edge, so this pair runs a -> b with the move (2, 0).
    a, b = STATES.index((2, 1, 1)), STATES.index((3, 1, 0))
    plain = LatentSpaceRoadmap.build(z, pairs, moves)
    swap = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap")
    for lsr, back in ((plain, None), (swap, (0, 2))):
        [fwd] = lsr.plan(CENTRES[a], CENTRES[b])
        [rev] = lsr.plan(CENTRES[b], CENTRES[a])
        assert fwd.actions == ((2, 0),) and rev.actions == (back,)


def test_plans_built_from_a_pair_dataset_execute_to_the_goal():
    # The dataset's own rows (action flag, state1, state2, move), encoded perfectly.
    rows = sample_pairs("D_f", 400, 256, np.random.default_rng(0))
    l1, l2 = state_labels(rows["state1"]), state_labels(rows["state2"])
    z1, z2 = _cloud(l1, 2), _cloud(l2, 3)
    lsr = LatentSpaceRoadmap.from_pair_encodings(
        z1, z2, rows["action"], rows["move"], inverse_action="swap"
    )
    assert lsr.pairs.shape == (256, 2) and lsr.n_nodes == 12 and lsr.n_edges == 24
    truth = np.concatenate([rows["state1"], rows["state2"]])
    hz, hstates = _holdout()
    m = roadmap_metrics(lsr, truth, hz, hstates, n_pairs=200, seed=1)
    assert m["paths_all_pct"] == 100.0 and m["exec_all_pct"] == 100.0


# ----------------------------------------------------------------------------- merged states
def test_merged_pair_of_states_gives_11_clusters_and_fewer_correct_paths():
    a, b = STATES.index((0, 1, 3)), STATES.index((0, 2, 2))  # one move apart
    z, lab, pairs, moves = _perfect()
    z[lab == b] = _cloud(np.full(PER_STATE, a), 5)  # b's observations now look like a's
    lsr = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap")
    hz, hstates = _holdout()
    hlab = state_labels(hstates)
    hz[hlab == b] = _cloud(np.full(int((hlab == b).sum()), a), 6)
    m = roadmap_metrics(lsr, lab, hz, hstates, n_pairs=400, seed=0)

    assert m["n_clusters"] == 11
    # The merged cluster holds 8 + 8: its majority ratio is 1/2, the other ten are pure.
    assert m["homogeneity"] == pytest.approx((10 + 0.5) / 11)
    assert m["v_homogeneity"] < 1.0 and m["v_completeness"] == pytest.approx(1.0)
    # Edges: the 24 transitions with b renamed a; a-b becomes a loop (dropped), duplicates merge.
    merged = {
        tuple(
            sorted(
                (
                    a if STATES.index(s) == b else STATES.index(s),
                    a if STATES.index(t) == b else STATES.index(t),
                )
            )
        )
        for s, t in enumerate_transitions()
    }
    merged = {e for e in merged if e[0] != e[1]}
    assert m["n_edges"] == len(merged) < 24
    assert m["edge_correctness"] < 1.0
    # No plan can start or end in state b any more (its node reads as state a): a bound on
    # "% any" from the sampled pairs themselves.
    idx = sample_start_goal_pairs(len(hlab), 400, 0)
    without_b = 100.0 * np.mean((hlab[idx] != b).all(1))
    assert m["paths_all_pct"] <= m["paths_any_pct"] <= without_b < 100.0
    assert m["exec_any_pct"] < 100.0


# ----------------------------------------------------------------------------- noise
def test_noise_points_belong_to_no_node_and_make_no_edge():
    z, lab, pairs, moves = _perfect()
    rng = np.random.default_rng(7)
    far = 100.0 * rng.normal(size=(3, 12))  # isolated: each alone, far from everything
    zn = np.concatenate([z, far])
    n = z.shape[0]
    noisy_pairs = np.concatenate([pairs, [(n, 0), (n + 1, 50), (17, n + 2)]])
    noisy_moves = np.concatenate([moves, [(0, 1), (0, 1), (0, 1)]])
    lsr = LatentSpaceRoadmap.build(zn, noisy_pairs, noisy_moves)
    assert lsr.labels[n:].tolist() == [-1, -1, -1]
    assert lsr.noise_mask.sum() == 3 and (lsr.labels[:n] >= 0).all()
    assert lsr.n_nodes == 12 and lsr.n_edges == 24
    for k in range(12):  # the noise does not pull any centroid
        np.testing.assert_allclose(lsr.centers[_node_of_state(lsr, k)], z[lab == k].mean(0))
    states = np.concatenate([lab, [0, 0, 0]])
    m = roadmap_cluster_metrics(lsr, states)
    assert m["noise_fraction"] == pytest.approx(3 / zn.shape[0]) and m["homogeneity"] == 1.0
    # A noise point still plans: from its nearest node.
    assert int(lsr.nearest_nodes(far[0])[0]) in lsr.graph


# ----------------------------------------------------------------------------- paths
def _blobs(points: list[tuple[float, float]], n: int = 6, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([np.asarray(p) + 0.02 * rng.normal(size=(n, 2)) for p in points])


def test_plan_returns_all_shortest_paths_and_only_those():
    #   B        A-B-D and A-C-D are the shortest (2 hops); A-E-F-D (3 hops) is not.
    # A   D
    #   C   E-F hang below
    pts = {"A": (0, 0), "B": (5, 5), "C": (5, -5), "D": (10, 0), "E": (0, -12), "F": (10, -12)}
    names = list(pts)
    z = _blobs(list(pts.values()))
    first = {k: 6 * i for i, k in enumerate(names)}
    links = [
        ("A", "B", (0, 1)),
        ("A", "C", (0, 2)),
        ("B", "D", (1, 0)),
        ("C", "D", (1, 2)),
        ("A", "E", (2, 0)),
        ("E", "F", (2, 1)),
        ("F", "D", (1, 0)),
    ]
    pairs = [(first[u], first[v] + 1) for u, v, _ in links]
    lsr = LatentSpaceRoadmap.build(z, pairs, [m for *_, m in links])
    node = {k: int(lsr.nearest_nodes(p)[0]) for k, p in pts.items()}
    plans = lsr.plan(pts["A"], pts["D"])
    got = {tuple(p.nodes): p.actions for p in plans}
    assert got == {
        (node["A"], node["B"], node["D"]): ((0, 1), (1, 0)),
        (node["A"], node["C"], node["D"]): ((0, 2), (1, 2)),
    }
    assert all(len(p) == 2 for p in plans)
    # Same node for start and goal: one path of no hops.
    (same,) = lsr.plan((0.1, 0.1), (-0.1, 0.0))
    assert same == RoadmapPlan((node["A"],), ())
    assert len(same) == 0 and bool(same)  # found, with no hops: not the falsy "no path"
    # plan_many gives the same answers as plan.
    many = lsr.plan_many(np.array([pts["A"], pts["E"]]), np.array([pts["D"], pts["F"]]))
    assert many[0] == plans and many[1] == lsr.plan(pts["E"], pts["F"])


def test_paths_equal_networkx_all_shortest_paths_on_every_node_pair():
    # A fragmented roadmap: 40 blobs joined by random pairs (cycles, dead ends, two parts).
    rng = np.random.default_rng(3)
    z = _blobs([tuple(p) for p in rng.uniform(0, 200, size=(40, 2))], n=5, seed=3)
    pairs = rng.integers(0, 200, size=(70, 2))
    lsr = LatentSpaceRoadmap.build(z, pairs)
    assert lsr.n_nodes == 40 and nx.number_connected_components(lsr.graph) > 1
    n_multi = 0
    for s in lsr.graph:
        for t in lsr.graph:
            try:
                want = sorted(tuple(p) for p in nx.all_shortest_paths(lsr.graph, s, t))
            except nx.NetworkXNoPath:
                want = []
            got = [p.nodes for p in lsr.paths_between(s, t)]
            assert got == want, (s, t)
            n_multi += len(want) > 1
    assert n_multi > 0  # the case "all shortest paths" is about did occur


def test_hop_action_is_the_most_observed_one():
    z = _blobs([(0, 0), (5, 0)])
    pairs = [(0, 6), (1, 7), (2, 8), (3, 9)]
    lsr = LatentSpaceRoadmap.build(z, pairs, [(0, 1), (0, 2), (0, 1), (1, 2)])
    u, v = (int(lsr.nearest_nodes(p)[0]) for p in ((0, 0), (5, 0)))
    assert lsr.edge_actions(u, v) == {(0, 1): 2, (0, 2): 1, (1, 2): 1}
    assert lsr.hop_action(u, v) == (0, 1)
    assert lsr.graph.edges[u, v]["n_pairs"] == 4


def test_disconnected_nodes_give_no_path_and_count_as_wrong():
    z = _blobs([(0, 0), (5, 0), (10, 0)])
    lsr = LatentSpaceRoadmap.build(z, [(0, 6)], [(0, 1)])  # the third blob is cut off
    assert lsr.plan((0, 0), (10, 0)) == []
    lab = np.repeat([0, 1, 2], 6)
    m = roadmap_metrics(lsr, lab, z, lab, n_pairs=100, seed=0)
    assert m["no_path_pct"] > 0 and m["paths_any_pct"] <= 100 - m["no_path_pct"]


# ----------------------------------------------------------------------------- execution
def test_execute_plan_counts_unmapped_and_illegal_hops():
    ok = execute_plan(RoadmapPlan((0, 1), ((0, 2),)), (3, 1, 0), (2, 1, 1))
    assert ok.reached and ok.final_state == (2, 1, 1) and ok.n_no_legal_move == 0
    # (2, 0) is illegal in (3, 1, 0): column 2 is empty; the env leaves the state unchanged.
    bad = execute_plan(RoadmapPlan((0, 1, 2), ((2, 0), None)), (3, 1, 0), (2, 1, 1))
    assert not bad.reached and bad.final_state == (3, 1, 0)
    assert (bad.n_illegal, bad.n_unmapped, bad.n_no_legal_move) == (1, 1, 2)
    # Action indices into ACTIONS are moves too: ACTIONS[1] = (0, 2).
    assert execute_plan(RoadmapPlan((0, 1), (1,)), (3, 1, 0), (2, 1, 1)).reached


def test_execute_plan_runs_in_the_registered_env():
    import gymnasium as gym

    import trl_staterep.envs  # noqa: F401  (registers the ids)

    env = gym.make("trl_staterep/BoxStacking-v0")
    plan = RoadmapPlan((0, 1, 2), ((0, 2), (0, 1)))
    try:
        for _ in range(2):  # the env is reset to the start state each time
            run = execute_plan(plan, (3, 1, 0), (1, 2, 1), env)
            assert run.reached and run.final_state == (1, 2, 1)
        # The goal reached half-way and walked past is a failure.
        assert not execute_plan(plan, (3, 1, 0), (2, 1, 1), env).reached
    finally:
        env.close()


def test_wrong_edge_actions_fail_in_the_env_but_not_in_the_path_scores():
    z, lab, pairs, moves = _perfect()
    wrong = np.tile([0, 1], (len(pairs), 1))  # every edge claims "column 0 onto column 1"
    lsr = LatentSpaceRoadmap.build(z, pairs, wrong, inverse_action="swap")
    hz, hstates = _holdout()
    m = roadmap_metrics(lsr, lab, hz, hstates, n_pairs=200, seed=0)
    assert m["paths_all_pct"] == 100.0
    assert m["exec_all_pct"] < 50.0 and m["no_legal_move_pct"] > 0.0


def test_without_actions_every_hop_is_unmapped():
    z, lab, pairs, _ = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs)
    hz, hstates = _holdout()
    m = roadmap_metrics(lsr, lab, hz, hstates, n_pairs=100, seed=0)
    assert m["paths_all_pct"] == 100.0 and m["no_legal_move_pct"] == 100.0
    # Only pairs that need no move (same start and goal state) reach the goal.
    idx = sample_start_goal_pairs(len(hstates), 100, 0)
    h = state_labels(hstates)
    assert m["exec_any_pct"] == pytest.approx(100.0 * np.mean(h[idx[:, 0]] == h[idx[:, 1]]))


# ----------------------------------------------------------------------------- metrics
def test_homogeneity_known_values():
    assert cluster_homogeneity([0, 0, 1, 1, 1, 1], [0, 0, 1, 1, 2, 2]) == pytest.approx(0.75)
    assert cluster_homogeneity([-1, -1], [0, 1]) != cluster_homogeneity([-1, -1], [0, 1])  # NaN


def test_edge_correctness_counts_same_state_and_far_edges_as_wrong():
    z = _blobs([(0, 0), (5, 0), (10, 0)])
    lsr = LatentSpaceRoadmap.build(z, [(0, 6), (7, 12)])
    ns = np.zeros(3, np.int64)
    left, mid, right = (int(lsr.nearest_nodes(p)[0]) for p in ((0, 0), (5, 0), (10, 0)))
    ns[left], ns[mid], ns[right] = (
        STATES.index((3, 1, 0)),
        STATES.index((2, 1, 1)),
        STATES.index((2, 1, 1)),
    )
    assert edge_correctness(lsr, ns) == 0.5  # left-mid one move; mid-right same state
    ns[right] = STATES.index((0, 1, 3))
    assert edge_correctness(lsr, ns) == 0.5  # mid-right now two moves apart


# ----------------------------------------------------------------------------- persistence
def test_save_load_round_trip(tmp_path):
    z, lab, pairs, moves = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap", min_cluster_size=4)
    f = lsr.save(tmp_path / "lsr.npz")
    with np.load(f, allow_pickle=False) as data:  # plain arrays only
        assert set(data.files) == {"encodings", "labels", "pairs", "actions", "meta"}
    back = LatentSpaceRoadmap.load(f)
    assert (back.min_cluster_size, back.inverse_action) == (4, "swap")
    np.testing.assert_array_equal(back.labels, lsr.labels)
    np.testing.assert_allclose(back.centers, lsr.centers)
    assert sorted(back.graph.edges) == sorted(lsr.graph.edges)
    for u, v in lsr.graph.edges:
        assert back.edge_actions(u, v) == lsr.edge_actions(u, v)
    hz, _ = _holdout(24)
    assert back.plan_many(hz[:12], hz[12:]) == lsr.plan_many(hz[:12], hz[12:])
    # Without actions, too.
    plain = LatentSpaceRoadmap.build(z, pairs)
    assert LatentSpaceRoadmap.load(plain.save(tmp_path / "p.npz")).actions is None


def test_load_refuses_other_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="holds no roadmap"):
        LatentSpaceRoadmap.load(tmp_path / "x.npz")


def test_draw_writes_a_png(tmp_path):
    z, lab, pairs, moves = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves)
    [plan] = lsr.plan(CENTRES[0], CENTRES[1])
    fig = lsr.draw(tmp_path / "lsr.png", point_labels=lab, plan=plan, title="perfect")
    assert (tmp_path / "lsr.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig.axes[0].get_title() == "perfect"
    assert lsr.project_2d("tsne").shape == (z.shape[0], 2)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("encodings", "pairs", "actions", "match"),
    [
        (np.zeros(10), [(0, 1)], None, r"encodings must have shape \[N, d\]"),
        (np.full((10, 2), np.nan), [(0, 1)], None, "encodings contains NaN or inf"),
        (np.array([["a", "b"]] * 4), [(0, 1)], None, "real-valued"),
        (np.zeros((10, 2)), [(0, 10)], None, r"pairs must index encodings in \[0, 10\)"),
        (np.zeros((10, 2)), [(-1, 2)], None, "out of range"),
        (np.zeros((10, 2)), [(0, 1, 2)], None, r"pairs must be an int array of shape \[P, 2\]"),
        (np.zeros((10, 2)), [(0.0, 1.0)], None, "integer indices"),
        (np.zeros((10, 2)), [(0, 1)], [(0, 1), (1, 0)], r"P = len\(pairs\) = 1"),
        (np.zeros((10, 2)), [(0, 1)], [0.5], "actions must be integers"),
    ],
)
def test_bad_build_input_is_named(encodings, pairs, actions, match):
    with pytest.raises(ValueError, match=match):
        LatentSpaceRoadmap.build(encodings, pairs, actions)


def test_bad_arguments_and_queries_are_named():
    with pytest.raises(ValueError, match="min_cluster_size must be an int >= 2"):
        LatentSpaceRoadmap(min_cluster_size=1)
    with pytest.raises(ValueError, match="inverse_action must be one of"):
        LatentSpaceRoadmap(inverse_action="reverse")
    with pytest.raises(ValueError, match=r"inverse_action='swap' needs actions of shape \[P, 2\]"):
        LatentSpaceRoadmap.build(np.zeros((10, 2)), [(0, 1)], [3], inverse_action="swap")
    with pytest.raises(RuntimeError, match="call fit"):
        LatentSpaceRoadmap().plan([0.0], [0.0])
    with pytest.raises(ValueError, match=r"fit needs at least min_samples = 5 encodings.*got 3"):
        LatentSpaceRoadmap().fit(np.zeros((3, 2)), [(0, 1)])
    with pytest.raises(ValueError, match=r"min_samples = 4 encodings"):
        LatentSpaceRoadmap(min_cluster_size=2, min_samples=4).fit(np.zeros((3, 2)), [(0, 1)])
    z, lab, pairs, moves = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves)
    with pytest.raises(ValueError, match=r"codes must have shape \[M, 12\]"):
        lsr.plan(np.zeros(3), np.zeros(12))
    with pytest.raises(ValueError, match="NaN"):
        lsr.plan(np.full(12, np.nan), np.zeros(12))
    with pytest.raises(ValueError, match="use plan_many"):
        lsr.plan(np.zeros((2, 12)), np.zeros(12))
    with pytest.raises(ValueError, match="one true state per roadmap encoding"):
        roadmap_metrics(lsr, lab[:-1], z, lab)
    with pytest.raises(ValueError, match=r"states\[0\] = \(1, 1, 1\) is not a box-stacking state"):
        state_labels([(1, 1, 1)])
    with pytest.raises(ValueError, match="holdout_encodings must be"):
        roadmap_metrics(lsr, lab, z[:5], lab)
    with pytest.raises(ValueError, match="point_labels must have one entry per encoding"):
        lsr.draw(point_labels=lab[:3])


def test_all_noise_roadmap_has_no_nodes_and_refuses_to_plan():
    z = np.arange(8, dtype=float)[:, None] ** 3  # spread out: no five points dense together
    lsr = LatentSpaceRoadmap.build(z, [(0, 1)])
    assert lsr.n_nodes == 0 and lsr.n_edges == 0
    with pytest.raises(ValueError, match="the roadmap has no nodes"):
        lsr.plan([0.0], [1.0])


def test_a_roadmap_without_nodes_scores_no_path_for_every_pair():
    # Session 17 audit: a collapsed encoder (every code equal) gives HDBSCAN only noise;
    # roadmap_metrics raised from plan_many instead of scoring 0 % paths, 100 % no path.
    lab = np.repeat(np.arange(12), 8)
    z = np.zeros((96, 12))
    lsr = LatentSpaceRoadmap.build(z, [(0, 9)])
    assert lsr.n_nodes == 0
    for execute in (False, True):
        m = roadmap_metrics(lsr, lab, z, lab, n_pairs=10, execute=execute)
        assert (m["n_clusters"], m["n_edges"], m["noise_fraction"]) == (0, 0, 1.0)
        assert (m["paths_all_pct"], m["paths_any_pct"], m["no_path_pct"]) == (0, 0, 100)
        assert m["mean_paths"] == 0.0 and np.isnan(m["edge_correctness"])
        if execute:
            assert m["exec_first_pct"] == m["exec_all_pct"] == m["exec_any_pct"] == 0.0
            # no plan ran: no illegal hop was seen (the convention of a roadmap with nodes)
            assert m["no_legal_move_pct"] == m["plans_with_no_legal_move_pct"] == 0.0
        else:
            assert "exec_all_pct" not in m


def test_allow_single_cluster_gives_one_state_a_node_and_survives_save(tmp_path):
    # Session 17 audit: tight codes of one state were all noise (HDBSCAN's default) and the
    # roadmap had no node; the option is HDBSCAN's own, off by default as in the write-up.
    z = np.random.default_rng(0).normal(scale=0.01, size=(30, 4))
    assert LatentSpaceRoadmap.build(z, [(0, 1)]).n_nodes == 0
    one = LatentSpaceRoadmap.build(z, [(0, 1)], allow_single_cluster=True)
    assert one.n_nodes == 1 and not one.noise_mask.all()
    back = LatentSpaceRoadmap.load(one.save(tmp_path / "one.npz"))
    assert back.allow_single_cluster is True and back.n_nodes == 1
    with pytest.raises(ValueError, match="allow_single_cluster"):
        LatentSpaceRoadmap(allow_single_cluster="yes")


@pytest.mark.parametrize("flags", [[2, 0, 2], [0.5, 1, 0], [-1, 1, 1]])
def test_action_flags_other_than_0_and_1_are_refused(flags):
    """An audit: flags of 2, 0.5 or -1 built a roadmap without edges, without a word."""
    z = np.random.default_rng(0).normal(size=(3, 2))
    with pytest.raises(ValueError, match="action flags must be 0 or 1"):
        LatentSpaceRoadmap.from_pair_encodings(z, z + 1, np.asarray(flags))


def test_draw_names_projection_and_refuses_a_plan_of_another_roadmap(tmp_path):
    """An audit: draw(projection='umap') named `method`; a plan with nodes this roadmap lacks
    gave a bare IndexError."""
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.normal(0, 0.05, (20, 2)), rng.normal(3, 0.05, (20, 2))])
    lsr = LatentSpaceRoadmap(min_cluster_size=5).fit(z, np.array([[0, 20]]))
    assert lsr.n_nodes == 2
    with pytest.raises(ValueError, match="draw: projection must be one of"):
        lsr.draw(projection="umap")
    with pytest.raises(ValueError, match="not nodes of this roadmap"):
        lsr.draw(plan=RoadmapPlan((0, 7), (None,)))


def test_load_names_a_file_that_is_not_a_roadmap(tmp_path):
    np.save(tmp_path / "codes.npy", np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"holds one array of shape \[4, 2\], not a roadmap"):
        LatentSpaceRoadmap.load(tmp_path / "codes.npy")
    (tmp_path / "notes.txt").write_text("not numpy")
    with pytest.raises(ValueError, match=r"notes\.txt' is not a roadmap file"):
        LatentSpaceRoadmap.load(tmp_path / "notes.txt")


def test_nearest_nodes_is_exact_for_codes_far_from_the_origin():
    # Audit 22: ||c||^2 - 2 z.c lost the gaps between nodes to rounding when the codes sit
    # far from the origin next to their spacing (3e3 away, 1e-5 apart: every query went to
    # the wrong node and the plan ran backwards).
    rng = np.random.default_rng(0)
    for offset, gap in ((0.0, 1.0), (1e8, 1.0), (1e4, 1e-4), (3e3, 1e-5)):
        means = np.array([[offset, 0.0], [offset + gap, 0.0], [offset + 2 * gap, 0.0]])
        z = np.repeat(means, 8, axis=0) + 0.01 * gap * rng.normal(size=(24, 2))
        lsr = LatentSpaceRoadmap.build(z, [(0, 8), (9, 16)])
        assert lsr.n_nodes == 3
        q = lsr.centers + 0.05 * gap
        brute = np.argmin(((q[:, None] - lsr.centers[None]) ** 2).sum(-1), 1)
        assert lsr.nearest_nodes(q).tolist() == brute.tolist() == [0, 1, 2]
