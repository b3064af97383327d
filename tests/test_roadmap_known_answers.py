"""Known answers for the Latent Space Roadmap and its metrics that the mutation run asked for.

tools/mutation.py mutates trl_staterep/planning/roadmap.py and trl_staterep/eval/roadmap.py;
each test here pins a value, a boundary, a default or a message that a one-line change would
alter (results/mutation.md names the mutants). References are independent of the module:
networkx on the true state graph, hand-counted clusters, exact messages.
"""

from __future__ import annotations

import math
import warnings

import networkx as nx
import numpy as np
import pytest
import torch

from tests.test_roadmap import _blobs, _holdout, _perfect
from trl_staterep.envs.box_stacking import ACTIONS, STATES, enumerate_transitions
from trl_staterep.eval import (
    PlanExecution,
    cluster_homogeneity,
    edge_correctness,
    execute_plan,
    node_states,
    plan_moves,
    roadmap_cluster_metrics,
    roadmap_metrics,
    roadmap_path_scores,
    sample_start_goal_pairs,
    state_labels,
)
from trl_staterep.planning import LatentSpaceRoadmap, RoadmapPlan


def _msg(err: pytest.ExceptionInfo) -> str:
    return err.value.args[0]


# ----------------------------------------------------------------------------- state_labels
def test_state_labels_heights_indices_tensors_and_messages():
    assert state_labels([[0, 1, 3], [3, 1, 0]]).tolist() == [0, 11]
    idx = state_labels(np.array([11, 0], dtype=np.int8))
    assert idx.tolist() == [11, 0] and idx.dtype == np.int64
    assert state_labels(torch.tensor([[2, 1, 1]])).tolist() == [STATES.index((2, 1, 1))]
    with pytest.raises(ValueError) as err:
        state_labels(np.array([True, False]))
    assert (
        _msg(err) == "states must be integer column heights [N, 3] or indices [N], got dtype bool"
    )
    with pytest.raises(ValueError) as err:
        state_labels(np.zeros((2, 3)), "goal_states")
    assert _msg(err) == (
        "goal_states must be integer column heights [N, 3] or indices [N], got dtype float64"
    )
    with pytest.raises(ValueError) as err:
        state_labels([3, 12, -1, 11, 0, 13, 14, 15, 16], "s")
    assert _msg(err) == "s: state indices must be in [0, 12), got [12, -1, 13, 14, 15]"
    for bad in (np.zeros((2, 2), int), np.zeros((2, 3, 1), int)):
        with pytest.raises(ValueError) as err:
            state_labels(bad)
        assert _msg(err) == (
            f"states must be column heights [N, 3] or state indices [N], got shape {list(bad.shape)}"
        )
    with pytest.raises(ValueError) as err:
        state_labels([[0, 1, 3], [4, 0, 1]], "h")
    assert _msg(err) == "h[1] = (4, 0, 1) is not a box-stacking state (heights 0..3 summing to 4)"


# ----------------------------------------------------------------------------- clusters
def _three_blobs() -> LatentSpaceRoadmap:
    # Three clusters of 6 on a line, joined 0-1 and 1-2 (nodes sorted by HDBSCAN's labels).
    return LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0), (10, 0)]), [(0, 6), (7, 12)])


def test_node_states_majority_ties_go_to_the_lowest_state():
    lsr = _three_blobs()
    node = {int(lsr.labels[6 * i]): i for i in range(3)}  # node id -> blob
    states = np.empty(18, np.int64)
    per_blob = {0: [5] * 4 + [2] * 2, 1: [7, 7, 3, 3, 9, 9], 2: [1] * 6}  # blob 1: a 3-way tie
    for blob, lab in per_blob.items():
        states[6 * blob : 6 * blob + 6] = lab
    ns = node_states(lsr, states)
    assert ns.dtype == np.int64
    assert {blob: int(ns[n]) for n, blob in node.items()} == {0: 5, 1: 3, 2: 1}
    with pytest.raises(ValueError) as err:
        node_states(lsr, states[:-1])
    assert _msg(err) == "states must give one true state per roadmap encoding (18), got 17"


def test_cluster_homogeneity_skips_noise_and_unused_cluster_ids():
    # Cluster 0: 2 of 3 agree; cluster 2: 1 of 1; cluster id 1 unused; noise ignored.
    h = cluster_homogeneity([0, 0, 0, 2, -1, -1], [4, 4, 5, 7, 1, 2])
    assert h == pytest.approx((2 / 3 + 1.0) / 2)
    assert math.isnan(cluster_homogeneity([], np.zeros(0, int)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NaN without a mean-of-empty warning
        assert math.isnan(cluster_homogeneity([-1, -1], [0, 1]))
    assert cluster_homogeneity(np.array([[1], [1]]), [3, 3]) == 1.0  # clusters are flattened
    with pytest.raises(ValueError) as err:
        cluster_homogeneity([0, 0, 1], [0, 1])
    assert _msg(err) == "clusters and states must have the same length, got 3 and 2"


def test_cluster_metrics_values_and_silhouette_rules():
    from sklearn.metrics import homogeneity_completeness_v_measure, silhouette_score

    lsr = _three_blobs()
    states = np.repeat([0, 1, 1], 6)  # blobs 1 and 2 share a state
    m = roadmap_cluster_metrics(lsr, states)
    assert m["n_clusters"] == 3.0 and m["noise_fraction"] == 0.0 and m["homogeneity"] == 1.0
    h, c, v = homogeneity_completeness_v_measure(states, lsr.labels)
    assert (m["v_homogeneity"], m["v_completeness"], m["v_measure"]) == (h, c, v)
    assert c < 1.0
    assert m["silhouette"] == pytest.approx(silhouette_score(lsr.encodings, lsr.labels))
    # A sample of 5 of the 18 points, seeded: scikit-learn's own sampled score.
    sub = roadmap_cluster_metrics(lsr, states, silhouette_sample_size=5, seed=3)
    want = silhouette_score(lsr.encodings, lsr.labels, sample_size=5, random_state=3)
    assert sub["silhouette"] == pytest.approx(want) and sub["silhouette"] != m["silhouette"]
    # A sample larger than the clustered points uses them all.
    big = roadmap_cluster_metrics(lsr, states, silhouette_sample_size=1000)
    assert big["silhouette"] == pytest.approx(m["silhouette"])
    with pytest.raises(ValueError) as err:
        roadmap_cluster_metrics(lsr, states, silhouette_sample_size=1)
    assert _msg(err) == "silhouette_sample_size must be an int >= 2, got 1"


def test_silhouette_needs_two_clusters_and_fewer_clusters_than_points():
    two = LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0)], n=5), [(0, 5)])
    assert two.n_nodes == 2
    m = roadmap_cluster_metrics(two, np.repeat([0, 1], 5))
    assert m["silhouette"] == pytest.approx(silhouette_score_of(two))
    # HDBSCAN never returns a single cluster; labels set by hand (as load() does) can.
    one = _assembled(_blobs([(0, 0)], n=6), np.zeros(6, np.int64))
    assert one.n_nodes == 1 and math.isnan(
        roadmap_cluster_metrics(one, np.zeros(6, int))["silhouette"]
    )
    # As many clusters as clustered points: no silhouette either.
    pairs = _assembled(np.array([[0.0], [1.0], [9.0]]), np.array([0, 1, -1]))
    assert math.isnan(roadmap_cluster_metrics(pairs, np.zeros(3, int))["silhouette"])
    three = _assembled(np.array([[0.0], [0.1], [1.0], [9.0]]), np.array([0, 0, 1, -1]))
    assert np.isfinite(roadmap_cluster_metrics(three, np.zeros(4, int))["silhouette"])
    # All noise: no cluster, every clustered-point score NaN, noise fraction 1.
    noise = LatentSpaceRoadmap.build(np.arange(8, dtype=float)[:, None] ** 3, [(0, 1)])
    m = roadmap_cluster_metrics(noise, np.zeros(8, int))
    assert m["n_clusters"] == 0.0 and m["noise_fraction"] == 1.0
    for k in ("homogeneity", "v_homogeneity", "v_completeness", "v_measure", "silhouette"):
        assert math.isnan(m[k]), k


def test_a_silhouette_sample_with_too_few_clusters_or_points_is_nan():
    # Audit 19: any sample size up to the number of clusters could crash inside scikit-learn
    # ("Number of labels is 2. Valid values are 2 to n_samples - 1"); the docstring's rule
    # (NaN unless 2 <= clusters < points) now holds for the points scored.
    from sklearn.metrics import silhouette_score

    lsr = _three_blobs()
    states = np.repeat([0, 1, 1], 6)
    for size in (2, 3):  # a sample of 2 or 3 points holds one cluster each, or one per point
        for seed in range(6):
            got = roadmap_cluster_metrics(lsr, states, silhouette_sample_size=size, seed=seed)
            rows = np.random.RandomState(seed).permutation(18)[:size]
            k = len(np.unique(lsr.labels[rows]))
            if 2 <= k < size:
                want = silhouette_score(lsr.encodings[rows], lsr.labels[rows])
                assert got["silhouette"] == pytest.approx(want)
            else:
                assert math.isnan(got["silhouette"]), (size, seed)
    # The sample is scikit-learn's own for any size it accepts.
    for size, seed in ((4, 0), (7, 2), (17, 1)):
        got = roadmap_cluster_metrics(lsr, states, silhouette_sample_size=size, seed=seed)
        want = silhouette_score(lsr.encodings, lsr.labels, sample_size=size, random_state=seed)
        assert got["silhouette"] == pytest.approx(want)


def _assembled(z: np.ndarray, labels: np.ndarray) -> LatentSpaceRoadmap:
    lsr = LatentSpaceRoadmap()
    lsr._assemble(z.astype(np.float64), labels.astype(np.int64), np.zeros((0, 2), np.int64), None)
    return lsr


def silhouette_score_of(lsr: LatentSpaceRoadmap) -> float:
    from sklearn.metrics import silhouette_score

    keep = lsr.labels >= 0
    return float(silhouette_score(lsr.encodings[keep], lsr.labels[keep]))


def test_noise_fraction_counts_the_noise_share():
    z, lab, pairs, moves = _perfect()
    far = np.concatenate([z, 100.0 * np.random.default_rng(7).normal(size=(4, 12))])
    lsr = LatentSpaceRoadmap.build(far, pairs, moves)
    m = roadmap_cluster_metrics(lsr, np.concatenate([lab, [0, 0, 0, 0]]))
    assert m["noise_fraction"] == pytest.approx(4 / 100)


# ----------------------------------------------------------------------------- edges
def test_edge_correctness_without_edges_and_node_state_checks():
    lonely = LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0)], n=5), np.zeros((0, 2), int))
    assert lonely.n_edges == 0 and math.isnan(edge_correctness(lonely, [0, 1]))
    lsr = _three_blobs()
    with pytest.raises(ValueError) as err:
        edge_correctness(lsr, [0, 1])
    assert _msg(err) == "node_state must hold one state per node (3), got 2"
    # A [K, 1] column is flattened; any int dtype is taken.
    ns = np.array([[STATES.index((3, 1, 0))], [STATES.index((2, 1, 1))], [STATES.index((1, 2, 1))]])
    left, mid, right = (int(lsr.nearest_nodes(p)[0]) for p in ((0, 0), (5, 0), (10, 0)))
    col = np.zeros((3, 1), np.int32)
    col[[left, mid, right]] = ns
    assert edge_correctness(lsr, col) == 1.0


@pytest.mark.parametrize(
    "bad, message",
    [
        (-1, "node_state: state indices must be in [0, 12), got [-1]"),
        (12, "node_state: state indices must be in [0, 12), got [12]"),
        (
            2.5,
            "node_state must hold integer state indices in [0, 12) (see node_states), "
            "got dtype float64",
        ),
        (
            True,
            "node_state must hold integer state indices in [0, 12) (see node_states), "
            "got dtype bool",
        ),
    ],
)
def test_node_state_values_are_checked(bad, message):
    # Audit 19: -1 indexed state 11 (a plausible, wrong score), 12 was a raw IndexError and
    # 2.5 was truncated to 2, in edge_correctness and roadmap_path_scores alike.
    lsr = _three_blobs()
    hz, hstates = lsr.encodings, np.array([STATES[0]] * len(lsr.encodings))
    good = np.array([0, 1, 2])
    assert np.isfinite(edge_correctness(lsr, torch.tensor(good)))  # a tensor is taken too
    ns = good.astype(type(bad)) if isinstance(bad, float) else good.copy()
    if isinstance(bad, bool):
        ns = np.array([True, False, True])
    else:
        ns[-1] = bad
    for call in (
        lambda: edge_correctness(lsr, ns),
        lambda: roadmap_path_scores(lsr, ns, hz, hstates, n_pairs=3, execute=False),
    ):
        with pytest.raises(ValueError) as err:
            call()
        assert _msg(err) == message


# ----------------------------------------------------------------------------- sampling
def test_sample_start_goal_pairs_is_numpy_default_rng_integers():
    got = sample_start_goal_pairs(10, 3, seed=0)
    assert got.tolist() == [[8, 6], [5, 2], [3, 0]] and got.dtype == np.int64
    want = np.random.default_rng(5).integers(7, size=(1000, 2))
    np.testing.assert_array_equal(sample_start_goal_pairs(7, seed=5), want)  # default 1000 pairs
    np.testing.assert_array_equal(
        sample_start_goal_pairs(7), np.random.default_rng(0).integers(7, size=(1000, 2))
    )
    assert sample_start_goal_pairs(1, 2).tolist() == [[0, 0], [0, 0]]
    for kwargs, text in (
        ({"n_obs": 0}, "n_obs must be an int >= 1, got 0"),
        ({"n_obs": 5, "n_pairs": 0}, "n_pairs must be an int >= 1, got 0"),
        ({"n_obs": 5, "seed": -1}, "seed must be an int >= 0, got -1"),
    ):
        with pytest.raises(ValueError) as err:
            sample_start_goal_pairs(**kwargs)
        assert _msg(err) == text


# ----------------------------------------------------------------------------- execution
def test_plan_moves_maps_indices_and_pairs_only():
    plan = RoadmapPlan(
        tuple(range(10)),
        (0, np.int64(5), -1, 6, True, (0, 2), (np.int64(2), np.int64(1)), [0, 1], (1, 1)),
    )
    got = plan_moves(plan)
    assert got == [ACTIONS[0], ACTIONS[5], None, None, None, (0, 2), (2, 1), None, None]
    assert all(type(x) is int for m in got if m is not None for x in m)


def test_execute_plan_known_outcomes():
    run = execute_plan(RoadmapPlan((0, 1, 2), ((0, 2), None)), (3, 1, 0), (2, 1, 1))
    assert run == PlanExecution(True, (2, 1, 1), 2, 1, 0)
    assert run.n_no_legal_move == 1
    # Every mapped move is stepped, even after an illegal one.
    run = execute_plan(RoadmapPlan((0, 1, 2), ((2, 0), (0, 2))), (3, 1, 0), (2, 1, 1))
    assert run == PlanExecution(True, (2, 1, 1), 2, 0, 1)
    # No hops: reached iff start == goal.
    assert execute_plan(RoadmapPlan((0,), ()), (3, 1, 0), (3, 1, 0)).reached
    assert not execute_plan(RoadmapPlan((0,), ()), (3, 1, 0), (2, 1, 1)).reached


# ----------------------------------------------------------------------------- path scores
def _state_graph() -> nx.Graph:
    g = nx.Graph()
    g.add_edges_from((STATES.index(a), STATES.index(b)) for a, b in enumerate_transitions())
    return g


def test_path_scores_match_networkx_on_the_state_graph():
    z, lab, pairs, moves = _perfect()
    lsr = LatentSpaceRoadmap.build(z, pairs, moves, inverse_action="swap")
    ns = node_states(lsr, lab)
    hz, hstates = _holdout(48)
    hlab = state_labels(hstates)
    n = 37  # not a divisor of 100: the percentages are counts * 100 / n
    out = roadmap_path_scores(lsr, ns, torch.tensor(hz), hstates, n_pairs=n, seed=4)
    idx = np.random.default_rng(4).integers(48, size=(n, 2))
    g = _state_graph()
    n_paths = sum(len(list(nx.all_shortest_paths(g, hlab[i], hlab[j]))) for i, j in idx)
    assert out["n_pairs"] == 37.0
    assert out["mean_paths"] == pytest.approx(n_paths / n)
    assert out["paths_all_pct"] == out["paths_any_pct"] == pytest.approx(100.0)
    assert (
        out["exec_first_pct"] == out["exec_all_pct"] == out["exec_any_pct"] == pytest.approx(100.0)
    )
    assert out["no_path_pct"] == 0.0 and out["no_legal_move_pct"] == 0.0
    # Without execution the executed-plan keys are absent.
    plain = roadmap_path_scores(lsr, ns, hz, hstates, n_pairs=n, seed=4, execute=False)
    assert set(plain) == {"n_pairs", "paths_all_pct", "paths_any_pct", "no_path_pct", "mean_paths"}
    with pytest.raises(ValueError) as err:
        roadmap_path_scores(lsr, ns, hz, hstates, n_pairs=n, execute="yes")
    assert _msg(err) == "execute must be a bool (True or False), got 'yes'"
    with pytest.raises(ValueError) as err:
        roadmap_path_scores(lsr, ns, hz[:, 0], hstates)
    assert _msg(err) == (
        "holdout_encodings must be [M, d] with one row per holdout state (48), got [48]"
    )
    with pytest.raises(ValueError) as err:
        roadmap_path_scores(lsr, ns, hz, [[4, 0, 0]])
    assert _msg(err).startswith("holdout_states[0] = (4, 0, 0)")


def test_path_scores_count_wrong_first_paths_unmapped_hops_and_missing_paths():
    # Three blobs joined 0-1, 1-2; a fourth blob cut off. States along a line of moves.
    z = _blobs([(0, 0), (5, 0), (10, 0), (30, 0)])
    s0, s1, s2, s3 = (STATES.index(s) for s in ((3, 1, 0), (2, 1, 1), (1, 2, 1), (0, 1, 3)))
    lsr = LatentSpaceRoadmap.build(z, [(0, 6), (7, 12)], [(0, 2), (0, 1)], inverse_action="swap")
    blob_state = {0: s0, 1: s1, 2: s2, 3: s3}
    ns = np.empty(4, np.int64)
    for blob, p in enumerate(((0, 0), (5, 0), (10, 0), (30, 0))):
        ns[int(lsr.nearest_nodes(p)[0])] = blob_state[blob]
    # Holdout: one code per blob, pairs drawn over 4 observations.
    hz = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [30.0, 0.0]])
    hstates = [STATES[blob_state[b]] for b in range(4)]
    n = 50
    out = roadmap_path_scores(lsr, ns, hz, hstates, n_pairs=n, seed=2)
    idx = np.random.default_rng(2).integers(4, size=(n, 2))
    cut = (idx == 3).any(1) & (idx[:, 0] != idx[:, 1])  # to or from the cut-off blob
    assert out["no_path_pct"] == pytest.approx(100.0 * cut.sum() / n)
    assert out["paths_all_pct"] == out["paths_any_pct"] == pytest.approx(100.0 * (~cut).sum() / n)
    assert out["mean_paths"] == pytest.approx((~cut).sum() / n)  # one path per connected pair
    assert out["exec_first_pct"] == pytest.approx(100.0 * (~cut).sum() / n)
    assert out["no_legal_move_pct"] == 0.0 and out["plans_with_no_legal_move_pct"] == 0.0

    # Node states that disagree with the holdout states: start right, goal wrong.
    wrong = ns.copy()
    wrong[int(lsr.nearest_nodes((10, 0))[0])] = s3
    out = roadmap_path_scores(lsr, wrong, hz, hstates, n_pairs=n, seed=2, execute=False)
    bad = ((idx == 2).any(1)) & ~cut  # any path that starts or ends in blob 2 reads wrong
    assert out["paths_any_pct"] == pytest.approx(100.0 * ((~cut) & ~bad).sum() / n)


def test_path_scores_without_actions_count_every_hop_as_no_legal_move():
    z = _blobs([(0, 0), (5, 0)])
    lsr = LatentSpaceRoadmap.build(z, [(0, 6)])  # no actions
    s0, s1 = STATES.index((3, 1, 0)), STATES.index((2, 1, 1))
    ns = np.empty(2, np.int64)
    ns[int(lsr.nearest_nodes((0, 0))[0])], ns[int(lsr.nearest_nodes((5, 0))[0])] = s0, s1
    hz = np.array([[0.0, 0.0], [5.0, 0.0]])
    n = 40
    out = roadmap_path_scores(lsr, ns, hz, [STATES[s0], STATES[s1]], n_pairs=n, seed=1)
    idx = np.random.default_rng(1).integers(2, size=(n, 2))
    moving = idx[:, 0] != idx[:, 1]
    assert out["paths_all_pct"] == pytest.approx(100.0)
    assert out["exec_any_pct"] == pytest.approx(100.0 * (~moving).sum() / n)
    assert out["no_legal_move_pct"] == 100.0  # every executed hop is unmapped
    assert out["plans_with_no_legal_move_pct"] == pytest.approx(100.0 * moving.sum() / n)
    # Only same-node pairs: no hop at all, the hop shares are 0, not NaN.
    same = roadmap_path_scores(lsr, ns, hz[:1], [STATES[s0]], n_pairs=5)
    assert same["no_legal_move_pct"] == 0.0 and same["plans_with_no_legal_move_pct"] == 0.0


def test_roadmap_metrics_passes_its_options_on():
    lsr = _three_blobs()
    states = np.repeat(
        [STATES.index((3, 1, 0)), STATES.index((2, 1, 1)), STATES.index((1, 2, 1))], 6
    )
    hz = lsr.encodings
    m = roadmap_metrics(
        lsr, states, hz, states, n_pairs=9, seed=3, execute=False, silhouette_sample_size=4
    )
    assert m["n_pairs"] == 9.0 and "exec_all_pct" not in m
    assert m["n_edges"] == 2.0 and m["edge_correctness"] == 1.0
    want = roadmap_cluster_metrics(lsr, states, 4, 3)
    assert m["silhouette"] == want["silhouette"]
    scores = roadmap_path_scores(lsr, node_states(lsr, states), hz, states, 9, 3, False)
    assert all(m[k] == v for k, v in scores.items())
    assert "exec_all_pct" in roadmap_metrics(lsr, states, hz, states, n_pairs=3)
    assert roadmap_metrics(lsr, states, hz, states)["n_pairs"] == 1000.0


# ============================================================================= planning/roadmap.py
OWNER = "LatentSpaceRoadmap: "


def test_constructor_defaults_and_messages():
    lsr = LatentSpaceRoadmap()
    assert (lsr.min_cluster_size, lsr.min_samples, lsr.inverse_action) == (5, None, None)
    assert repr(lsr) == "LatentSpaceRoadmap(min_cluster_size=5, unfitted)"
    assert LatentSpaceRoadmap(2, 1, "swap").min_samples == 1
    for kwargs, text in (
        ({"min_cluster_size": 1}, "min_cluster_size must be an int >= 2, got 1"),
        ({"min_samples": 0}, "min_samples must be an int >= 1 or None, got 0"),
        ({"inverse_action": "x"}, "inverse_action must be one of (None, 'swap'), got 'x'"),
    ):
        with pytest.raises(ValueError) as err:
            LatentSpaceRoadmap(**kwargs)
        assert _msg(err) == OWNER + text
    with pytest.raises(RuntimeError) as err:
        _ = lsr.n_nodes
    assert _msg(err) == OWNER + "call fit() or build() before using the roadmap"
    for unfitted in (lambda: lsr.noise_mask, lambda: lsr.save("x.npz"), lambda: lsr.project_2d()):
        with pytest.raises(RuntimeError):
            unfitted()


def test_hdbscan_gets_min_cluster_size_and_min_samples():
    from sklearn.cluster import HDBSCAN

    rng = np.random.default_rng(0)
    z = np.concatenate(
        [rng.normal(size=(30, 2)), rng.normal(size=(12, 2)) + 6.0, rng.uniform(-8, 14, (15, 2))]
    )
    for mcs, ms in ((5, None), (5, 2), (8, None), (3, 9)):
        lsr = LatentSpaceRoadmap.build(z, [(0, 1)], min_cluster_size=mcs, min_samples=ms)
        want = HDBSCAN(min_cluster_size=mcs, min_samples=ms, copy=True).fit_predict(z)
        np.testing.assert_array_equal(lsr.labels, want)
    a = LatentSpaceRoadmap.build(z, [(0, 1)], min_cluster_size=5, min_samples=2).labels
    b = LatentSpaceRoadmap.build(z, [(0, 1)], min_cluster_size=5).labels
    assert not np.array_equal(a, b)  # the premise: min_samples changes this clustering


def test_build_input_messages_are_exact():
    z = np.zeros((10, 2))
    cases = [
        (
            (np.zeros(10), [(0, 1)], None),
            "encodings must have shape [N, d] with N >= 2 and d >= 1, got [10]",
        ),
        (
            (np.zeros((1, 2)), [], None),
            "encodings must have shape [N, d] with N >= 2 and d >= 1, got [1, 2]",
        ),
        (
            (np.zeros((3, 0)), [], None),
            "encodings must have shape [N, d] with N >= 2 and d >= 1, got [3, 0]",
        ),
        (
            (np.array([[True, False]] * 3), [], None),
            "encodings must be a real-valued [N, d] array, got dtype bool",
        ),
        (
            (np.array([["a", "b"]] * 3), [], None),
            "encodings must be a real-valued [N, d] array, got dtype <U1",
        ),
        (
            (z, [(0, 1, 2)], None),
            "pairs must be an int array of shape [P, 2] (indices (i, j) of action pairs into encodings), got shape [1, 3]",
        ),
        (
            (z, [0, 1], None),
            "pairs must be an int array of shape [P, 2] (indices (i, j) of action pairs into encodings), got shape [2]",
        ),
        ((z, [(True, False)], None), "pairs must hold integer indices, got dtype bool"),
        ((z, [(0.0, 1.0)], None), "pairs must hold integer indices, got dtype float64"),
        (
            (z, [(0, 1), (3, 10), (-1, 2)], None),
            "pairs must index encodings in [0, 10), got 2 pair(s) out of range, e.g. pairs[1] = [3, 10]",
        ),
        (
            (z, [(0, 1)], [[[0]]]),
            "actions must have shape [P] or [P, k] with P = len(pairs) = 1, got [1, 1, 1]",
        ),
        (
            (z, [(0, 1)], [1, 2]),
            "actions must have shape [P] or [P, k] with P = len(pairs) = 1, got [2]",
        ),
        ((z, [(0, 1)], [True]), "actions must be integers, got dtype bool"),
        ((z, [(0, 1)], [0.5]), "actions must be integers, got dtype float64"),
    ]
    for args, text in cases:
        with pytest.raises(ValueError) as err:
            LatentSpaceRoadmap.build(*args)
        assert _msg(err) == OWNER + text, args
    bad = np.zeros((10, 2))
    bad[[3, 7], 1] = [np.nan, np.inf]
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.build(bad, [])
    assert _msg(err) == OWNER + "encodings contains NaN or inf in 2 row(s), first rows [3, 7]"
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.build([[1.0, 2.0], [3.0]], [])
    assert _msg(err).startswith(OWNER + "encodings must be a numeric array (")
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.build(z, [(0, 1)], [1], inverse_action="swap")
    assert _msg(err) == OWNER + "inverse_action='swap' needs actions of shape [P, 2], got [1]"
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.build(z, [(0, 1)], [[1, 2, 3]], inverse_action="swap")
    assert _msg(err) == OWNER + "inverse_action='swap' needs actions of shape [P, 2], got [1, 3]"


def test_empty_pairs_and_actions_and_integer_encodings():
    z = _blobs([(0, 0), (5, 0)], n=5)
    for pairs in ([], np.zeros((0, 2), np.int64)):
        lsr = LatentSpaceRoadmap.build(z, pairs, [] if isinstance(pairs, list) else None)
        assert lsr.pairs.shape == (0, 2) and lsr.pairs.dtype == np.int64 and lsr.n_edges == 0
    ints = LatentSpaceRoadmap.build(np.repeat([[0], [50]], 5, axis=0), [(0, 9)], [np.int8(3)])
    assert ints.encodings.dtype == np.float64 and ints.actions.dtype == np.int64
    assert ints.hop_action(*sorted(ints.graph.nodes)) == 3 and type(ints.hop_action(0, 1)) is int
    t = LatentSpaceRoadmap.build(torch.tensor(z), torch.tensor([[0, 5]]), torch.tensor([[0, 2]]))
    assert t.n_edges == 1 and t.edge_actions(*(int(t.labels[i]) for i in (0, 5))) == {(0, 2): 1}


def test_edges_skip_noise_ends_and_self_loops_and_count_pairs_per_direction():
    z = np.concatenate([_blobs([(0, 0), (5, 0)], n=6), [[100.0, 100.0]]])  # 12 is noise
    pairs = [(0, 6), (7, 1), (2, 8), (0, 1), (12, 3), (4, 12)]
    acts = [(0, 1), (1, 0), (0, 1), (2, 2), (1, 1), (1, 2)]
    lsr = LatentSpaceRoadmap.build(z, pairs, acts)
    u, v = int(lsr.labels[0]), int(lsr.labels[6])
    assert lsr.labels[12] == -1 and lsr.n_edges == 1
    assert lsr.graph.edges[u, v]["n_pairs"] == 3
    assert lsr.graph.edges[u, v]["actions"] == {(u, v): {(0, 1): 2}, (v, u): {(1, 0): 1}}
    assert lsr.graph.nodes[u]["size"] == 6 and lsr.graph.nodes[v]["size"] == 6
    np.testing.assert_allclose(lsr.graph.nodes[u]["center"], z[:6].mean(0))
    assert lsr.noise_mask.tolist() == [False] * 12 + [True]
    assert repr(lsr) == (
        "LatentSpaceRoadmap(min_cluster_size=5, nodes=2, edges=1, encodings=13, noise=1)"
    )


def test_edge_and_hop_actions_per_direction_with_and_without_swap():
    z = _blobs([(0, 0), (5, 0)], n=6)
    pairs = [(0, 6), (1, 7), (8, 2), (9, 3), (10, 4)]
    acts = [(0, 1), (0, 2), (1, 0), (2, 0), (2, 0)]
    for inverse, forward, back in (
        (None, {(0, 1): 1, (0, 2): 1}, {(1, 0): 1, (2, 0): 2}),
        ("swap", {(0, 1): 2, (0, 2): 3}, {(1, 0): 2, (2, 0): 3}),
    ):
        lsr = LatentSpaceRoadmap.build(z, pairs, acts, inverse_action=inverse)
        u, v = int(lsr.labels[0]), int(lsr.labels[6])
        assert lsr.edge_actions(u, v) == forward and lsr.edge_actions(v, u) == back
        # Ties go to the smallest action; the most observed wins otherwise.
        assert lsr.hop_action(u, v) == ((0, 1) if inverse is None else (0, 2))
        assert lsr.hop_action(v, u) == (2, 0)
    only_fwd = LatentSpaceRoadmap.build(z, [(0, 6)], [(1, 2)])
    u, v = int(only_fwd.labels[0]), int(only_fwd.labels[6])
    assert only_fwd.edge_actions(v, u) == {} and only_fwd.hop_action(v, u) is None
    with pytest.raises(KeyError) as err:
        only_fwd.edge_actions(u, u)
    assert _msg(err) == OWNER + f"no edge between nodes {u} and {u}"


def test_nearest_nodes_ties_shapes_and_messages():
    lsr = _assembled(np.array([[-0.5], [0.5], [1.5], [2.5]]), np.array([0, 0, 1, 1]))
    np.testing.assert_allclose(lsr.centers, [[0.0], [2.0]])
    assert lsr.nearest_nodes([1.0]).tolist() == [0]  # a tie (exact here) goes to the lower id
    assert lsr.nearest_nodes(np.array([[1.2], [-5.0], [0.9]])).tolist() == [1, 0, 0]
    assert lsr.nearest_nodes(np.array([[0], [3]], np.int32)).tolist() == [0, 1]
    many = np.linspace(-1.0, 3.0, 9000)[:, None]  # more codes than one 4096 chunk
    want = (np.abs(many - 2.0) < np.abs(many - 0.0)).astype(int).ravel()
    np.testing.assert_array_equal(lsr.nearest_nodes(many), want)
    for bad, text in (
        (np.zeros(2), "codes must have shape [M, 1] or [1], got [1, 2]"),
        (np.zeros((1, 1, 1)), "codes must have shape [M, 1] or [1], got [1, 1, 1]"),
        (np.array([True]), "codes must be real numbers, got dtype bool"),
        (np.array([np.nan]), "codes contain NaN or inf"),
    ):
        with pytest.raises(ValueError) as err:
            lsr.nearest_nodes(bad)
        assert _msg(err) == OWNER + text
    empty = _assembled(np.zeros((3, 1)), np.array([-1, -1, -1]))
    with pytest.raises(ValueError) as err:
        empty.nearest_nodes([0.0])
    assert _msg(err) == OWNER + "the roadmap has no nodes (HDBSCAN found only noise)"


def test_paths_between_and_plan_messages_and_caching():
    lsr = _three_blobs()
    with pytest.raises(ValueError) as err:
        lsr.paths_between(0, 3)
    assert _msg(err) == OWNER + "goal must be a node id in [0, 3), got 3"
    with pytest.raises(ValueError) as err:
        lsr.paths_between(-1, 0)
    assert _msg(err) == OWNER + "start must be a node id in [0, 3), got -1"
    first = lsr.paths_between(0, 2)
    first.clear()  # the caller's list is a copy of the cached one
    assert len(lsr.paths_between(0, 2)) == 1
    assert len(lsr.paths_between(np.int64(0), np.int64(2))) == 1
    for args, name in (
        ((np.zeros((2, 2)), [0.0, 0.0]), "z_start"),
        (([0.0, 0.0], np.zeros((2, 2))), "z_goal"),
    ):
        with pytest.raises(ValueError) as err:
            lsr.plan(*args)
        assert _msg(err) == OWNER + f"{name} must be one code [d]; use plan_many for [M, d] codes"
    with pytest.raises(ValueError) as err:
        lsr.plan_many(np.zeros((2, 2)), np.zeros((3, 2)))
    assert _msg(err) == OWNER + "z_start and z_goal must hold as many codes, got 2 and 3"
    plan = lsr.plan([0.0, 0.0], [10.0, 0.0])[0]
    assert len(plan) == 2 and plan.actions == (None, None)


def test_a_long_chain_plans_without_recursion():
    # 1200 blobs in a chain: a path longer than Python's default recursion limit.
    n = 1200
    labels = np.repeat(np.arange(n), 2)
    z = np.repeat(np.arange(n, dtype=float) * 10.0, 2)[:, None]
    lsr = LatentSpaceRoadmap()
    pairs = np.stack([np.arange(0, 2 * n - 2, 2), np.arange(3, 2 * n, 2)], 1)
    lsr._assemble(z, labels, pairs, None)
    [plan] = lsr.paths_between(0, n - 1)
    assert plan.nodes == tuple(range(n))


def test_save_writes_plain_arrays_and_load_checks_the_format(tmp_path):
    import json

    lsr = LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0)], n=5), [(0, 5)], [(0, 1)], min_samples=3)
    out = lsr.save(str(tmp_path / "r.npz"))
    assert out == tmp_path / "r.npz" and not (tmp_path / "r.npz.tmp").exists()
    with np.load(out, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        assert meta == {
            "format": "trl_staterep.latent_space_roadmap",
            "version": 1,
            "min_cluster_size": 5,
            "min_samples": 3,
            "inverse_action": None,
            "allow_single_cluster": False,
            "has_actions": True,
        }
        np.testing.assert_array_equal(data["actions"], [[0, 1]])
        # a file written before allow_single_cluster existed loads with it off
        old = {k: data[k] for k in data.files}
        old["meta"] = np.array(
            json.dumps({k: v for k, v in meta.items() if k != "allow_single_cluster"})
        )
    np.savez(tmp_path / "old.npz", **old)
    assert LatentSpaceRoadmap.load(tmp_path / "old.npz").allow_single_cluster is False
    back = LatentSpaceRoadmap.load(out)
    assert back.min_samples == 3 and back.hop_action(int(lsr.labels[0]), int(lsr.labels[5])) == (
        0,
        1,
    )
    plain = LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0)], n=5), [(0, 5)])
    with np.load(plain.save(tmp_path / "p.npz")) as data:
        assert data["actions"].shape == (0,) and data["actions"].dtype == np.int64
    for meta, text in (
        ({"format": "other", "version": 1}, "format 'other', version 1"),
        (
            {"format": "trl_staterep.latent_space_roadmap", "version": 2},
            "format 'trl_staterep.latent_space_roadmap', version 2",
        ),
        ({}, "format None, version None"),
    ):
        f = tmp_path / "bad.npz"
        np.savez(f, meta=np.array(json.dumps(meta)))
        with pytest.raises(ValueError) as err:
            LatentSpaceRoadmap.load(f)
        assert _msg(err) == OWNER + f"{str(f)!r} is not a version-1 roadmap file ({text})"
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.load(tmp_path / "x.npz")
    assert _msg(err) == OWNER + f"{str(tmp_path / 'x.npz')!r} holds no roadmap (no 'meta')"


def test_project_2d_known_projections():
    one = LatentSpaceRoadmap.build(np.repeat([[0.0], [6.0]], 5, axis=0), [(0, 9)])
    xy = one.project_2d()
    np.testing.assert_allclose(xy, np.stack([np.repeat([-3.0, 3.0], 5), np.zeros(10)], 1))
    z2 = _blobs([(0, 0), (5, 1)], n=5)
    two = LatentSpaceRoadmap.build(z2, [(0, 5)])
    np.testing.assert_allclose(two.project_2d("pca"), z2 - z2.mean(0))
    z3 = (
        np.concatenate([z2, np.zeros((10, 1))], 1)
        @ np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    )
    three = LatentSpaceRoadmap.build(z3, [(0, 5)])
    p = three.project_2d("pca")
    # A rotation of 2-D data into 3-D: PCA recovers it up to a rotation/reflection.
    np.testing.assert_allclose(
        np.linalg.norm(p, axis=1), np.linalg.norm(z2 - z2.mean(0), axis=1), atol=1e-9
    )
    assert three.project_2d("tsne").shape == (10, 2)
    with pytest.raises(ValueError) as err:
        two.project_2d("umap")
    assert _msg(err) == OWNER + "method must be one of ('pca', 'tsne'), got 'umap'"


# ----------------------------------------------------------------------------- second round
def test_sample_start_goal_pairs_smallest_arguments():
    assert sample_start_goal_pairs(1, 1, seed=0).tolist() == [[0, 0]]
    assert sample_start_goal_pairs(3, 1, seed=7).tolist() == (
        np.random.default_rng(7).integers(3, size=(1, 2)).tolist()
    )


def test_a_path_with_an_illegal_hop_is_wrong_even_with_the_right_ends():
    # Two nodes whose states are two moves apart, joined by an edge (a bad roadmap).
    z = _blobs([(0, 0), (5, 0)])
    lsr = LatentSpaceRoadmap.build(z, [(0, 6)], [(0, 2)])
    a, b = STATES.index((3, 1, 0)), STATES.index((1, 2, 1))
    ns = np.empty(2, np.int64)
    ns[int(lsr.nearest_nodes((0, 0))[0])], ns[int(lsr.nearest_nodes((5, 0))[0])] = a, b
    hz = np.array([[0.0, 0.0], [5.0, 0.0]])
    out = roadmap_path_scores(
        lsr, ns, hz, [STATES[a], STATES[b]], n_pairs=30, seed=0, execute=False
    )
    idx = np.random.default_rng(0).integers(2, size=(30, 2))
    same = (idx[:, 0] == idx[:, 1]).sum()  # a one-node path is correct; the 2-node one is not
    assert 0 < same < 30 and out["paths_all_pct"] == pytest.approx(100.0 * same / 30)
    # Three nodes, the last hop illegal: a longer path is checked hop by hop.
    z3 = _blobs([(0, 0), (5, 0), (10, 0)])
    lsr3 = LatentSpaceRoadmap.build(z3, [(0, 6), (7, 12)])
    s0, s1, s2 = STATES.index((3, 1, 0)), STATES.index((2, 1, 1)), STATES.index((0, 1, 3))
    ns3 = np.empty(3, np.int64)
    for p, s in (((0, 0), s0), ((5, 0), s1), ((10, 0), s2)):
        ns3[int(lsr3.nearest_nodes(p)[0])] = s
    out = roadmap_path_scores(
        lsr3,
        ns3,
        np.array([[0.0, 0.0], [10.0, 0.0]]),
        [STATES[s0], STATES[s2]],
        n_pairs=20,
        seed=1,
        execute=False,
    )
    idx = np.random.default_rng(1).integers(2, size=(20, 2))
    assert out["paths_all_pct"] == pytest.approx(100.0 * (idx[:, 0] == idx[:, 1]).sum() / 20)


def test_path_score_defaults_are_1000_pairs_seed_0_and_execution():
    lsr = _three_blobs()
    states = np.repeat(
        [STATES.index((3, 1, 0)), STATES.index((2, 1, 1)), STATES.index((1, 2, 1))], 6
    )
    ns = node_states(lsr, states)
    out = roadmap_path_scores(lsr, ns, lsr.encodings, states)
    assert out["n_pairs"] == 1000.0 and "exec_all_pct" in out
    assert out == roadmap_path_scores(lsr, ns, lsr.encodings, states, 1000, 0, True)


def test_execute_plan_steps_the_env_it_is_given():
    from trl_staterep.envs.box_stacking import BoxStackingEnv

    class Counting(BoxStackingEnv):
        steps = 0

        def step(self, action):
            type(self).steps += 1
            return super().step(action)

    env = Counting()
    run = execute_plan(RoadmapPlan((0, 1, 2), ((0, 2), (0, 1))), (3, 1, 0), (1, 2, 1), env)
    assert run.reached and Counting.steps == 2


def test_load_refuses_pickled_arrays(tmp_path):
    import json

    meta = {
        "format": "trl_staterep.latent_space_roadmap",
        "version": 1,
        "min_cluster_size": 5,
        "min_samples": None,
        "inverse_action": None,
        "has_actions": False,
    }
    z = _blobs([(0, 0), (5, 0)], n=5)
    f = tmp_path / "pickled.npz"
    np.savez(
        f,
        encodings=z,
        labels=np.repeat([0, 1], 5),
        pairs=np.zeros((0, 2), np.int64),
        actions=np.zeros(0, np.int64),
        meta=np.array([json.dumps(meta)], dtype=object),
    )
    with pytest.raises(ValueError, match="allow_pickle"):
        LatentSpaceRoadmap.load(f)


def test_from_pair_encodings_shapes_and_messages():
    z1 = np.repeat([[0.0], [5.0]], 6, axis=0)
    z2 = z1[::-1].copy()
    row = LatentSpaceRoadmap.from_pair_encodings(z1, z2, np.ones((1, 12), int))  # [1, N] flags
    assert row.pairs.shape == (12, 2) and row.n_edges == 1
    for args, text in (
        ((z1, np.zeros((12, 2)), np.ones(12, int)), "[12, 1], [12, 2] and [12]"),
        ((z1, z2, np.ones(11, int)), "[12, 1], [12, 1] and [11]"),
        ((z1[:, 0], z2[:, 0], np.ones(12, int)), "[12], [12] and [12]"),
    ):
        with pytest.raises(ValueError) as err:
            LatentSpaceRoadmap.from_pair_encodings(*args)
        assert _msg(err) == OWNER + f"z1 and z2 must both be [N, d] and action [N], got {text}"
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.from_pair_encodings(z1, z2, np.ones(12, int), np.zeros((5, 2), int))
    assert _msg(err) == OWNER + "moves must have N = 12 rows, got [5, 2]"
    for kwargs, name in (({"z2": [[0.0], [1.0, 2.0]]}, "z2"), ({"moves": [[0], [1, 2]]}, "moves")):
        args = {"z1": z1[:2], "z2": z2[:2], "action": np.ones(2, int), **kwargs}
        with pytest.raises(ValueError) as err:
            LatentSpaceRoadmap.from_pair_encodings(**args)
        assert _msg(err).startswith(OWNER + f"{name} must be a numeric array (")


def test_draw_shows_noise_as_grey_crosses_edges_nodes_and_the_plan_in_red(tmp_path):
    from matplotlib.collections import LineCollection, PathCollection
    from matplotlib.colors import to_rgba

    z = np.concatenate([_blobs([(0, 0), (5, 0), (10, 0)], n=6), [[5.0, 40.0]]])  # 18: noise
    lsr = LatentSpaceRoadmap.build(z, [(0, 6), (7, 12)])
    [plan] = lsr.plan((0, 0), (10, 0))
    fig = lsr.draw(tmp_path / "lsr.out", plan=plan)  # any name: the format is PNG
    assert (tmp_path / "lsr.out").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ax = fig.axes[0]
    xy = z - z.mean(0)  # 2-D codes: the PCA projection is the centring
    noise, members, nodes = [c for c in ax.collections if isinstance(c, PathCollection)]
    np.testing.assert_allclose(noise.get_offsets(), xy[18:])
    assert noise.get_label() == "noise"
    np.testing.assert_allclose(noise.get_facecolor()[0], to_rgba("0.7"))
    np.testing.assert_allclose(members.get_offsets(), xy[:18])
    node_xy = np.stack([xy[:18][lsr.labels[:18] == k].mean(0) for k in range(3)])
    np.testing.assert_allclose(nodes.get_offsets(), node_xy)
    [edges] = [c for c in ax.collections if isinstance(c, LineCollection)]
    segs = sorted(tuple(map(tuple, np.round(s, 9))) for s in edges.get_segments())
    want = sorted(tuple(map(tuple, np.round(node_xy[[u, v]], 9))) for u, v in lsr.graph.edges)
    assert segs == want
    np.testing.assert_allclose(edges.get_colors()[0][:3], to_rgba("k")[:3])  # black
    [line] = ax.lines
    np.testing.assert_allclose(np.stack(line.get_data(), 1), node_xy[list(plan.nodes)])
    assert line.get_color() == "r" and line.get_marker() == "o"
    assert ax.get_title() == "Latent Space Roadmap: 3 nodes, 2 edges"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("pca 1", "pca 2")
    # Colours by cluster by default, by the given labels otherwise.
    np.testing.assert_array_equal(members.get_array(), lsr.labels[:18])
    labelled = lsr.draw(point_labels=np.arange(19) % 4).axes[0]
    np.testing.assert_array_equal(labelled.collections[1].get_array(), (np.arange(19) % 4)[:18])
    with pytest.raises(ValueError) as err:
        lsr.draw(point_labels=[1, 2])
    assert _msg(err) == OWNER + "point_labels must have one entry per encoding (19), got 2"


def test_cluster_metrics_default_seed_is_0_codes_must_be_numbers_and_tsne_perplexity():
    from sklearn.manifold import TSNE

    lsr = _three_blobs()
    states = np.repeat([0, 1, 2], 6)
    assert roadmap_cluster_metrics(lsr, states, 5) == roadmap_cluster_metrics(lsr, states, 5, 0)
    with pytest.raises(ValueError) as err:
        lsr.nearest_nodes(np.array(["1.0", "2.0"]))
    assert _msg(err) == OWNER + "codes must be real numbers, got dtype <U3"
    # t-SNE's perplexity: (N - 1) / 3, within [2, 30]: 3 for 10 points, 2 for 7.
    for n, perplexity in ((10, 3.0), (7, 2.0)):
        z = np.random.default_rng(n).normal(size=(n, 3))
        small = LatentSpaceRoadmap()
        small._assemble(z, np.zeros(n, np.int64), np.zeros((0, 2), np.int64), None)
        want = TSNE(2, perplexity=perplexity, random_state=0, init="pca").fit_transform(z)
        np.testing.assert_allclose(small.project_2d("tsne"), want)


def test_two_encodings_are_enough_to_build_and_noise_is_drawn_as_crosses():
    from matplotlib.markers import MarkerStyle

    two = LatentSpaceRoadmap.build(np.array([[0.0, 0.0], [1.0, 1.0]]), [(0, 1)], min_cluster_size=2)
    assert two.encodings.shape == (2, 2) and two.n_nodes == 0  # HDBSCAN: both noise
    z = np.concatenate([_blobs([(0, 0), (5, 0)], n=6), [[5.0, 40.0]]])
    noise = LatentSpaceRoadmap.build(z, [(0, 6)]).draw().axes[0].collections[0]
    want = MarkerStyle("x").get_path().transformed(MarkerStyle("x").get_transform())
    np.testing.assert_allclose(noise.get_paths()[0].vertices, want.vertices)


def test_draw_keeps_its_styling_noise_small_edges_thin():
    """Noise crosses (size 8) stay smaller than the nodes (18) and edges thin (0.6) under the plan."""
    from matplotlib.collections import LineCollection, PathCollection

    z = np.concatenate([_blobs([(0, 0), (5, 0)], n=6), [[5.0, 40.0]]])
    ax = LatentSpaceRoadmap.build(z, [(0, 6)]).draw().axes[0]
    noise, _, nodes = [c for c in ax.collections if isinstance(c, PathCollection)]
    [edges] = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert noise.get_sizes().tolist() == [8] and nodes.get_sizes().tolist() == [18]
    np.testing.assert_allclose(edges.get_linewidths(), [0.6])


# --------------------------------------------------------------- full planning run (session 8)
def test_an_unfitted_roadmap_holds_none_and_tensors_that_need_grad_are_read():
    """``__init__`` leaves every fitted attribute None; a grad-tracking tensor is detached."""
    lsr = LatentSpaceRoadmap()
    fitted = ("encodings", "labels", "centers", "pairs", "actions", "graph", "_center_sq")
    for name in (*fitted, "_adjacency"):
        assert getattr(lsr, name) is None, name
    # np.asarray on a tensor that requires grad raises RuntimeError: only the detach path reads it.
    z = torch.tensor(_blobs([(0, 0), (5, 0)], n=6), requires_grad=True)
    built = LatentSpaceRoadmap.build(z, [(0, 6)])
    np.testing.assert_array_equal(built.encodings, z.detach().numpy())
    assert built.n_nodes == 2 and built.nearest_nodes(z[:1]).tolist() == [built.labels[0]]


def test_inputs_numpy_cannot_read_are_refused_by_name():
    z = _blobs([(0, 0), (5, 0)], n=6)
    ragged = [[0, 1], [2]]  # np.asarray raises ValueError on ragged nested lists
    lsr = LatentSpaceRoadmap.build(z, [(0, 6)])
    cases = [
        ("pairs", lambda: LatentSpaceRoadmap.build(z, ragged)),
        ("actions", lambda: LatentSpaceRoadmap.build(z, [(0, 6), (1, 7)], ragged)),
        ("z1", lambda: LatentSpaceRoadmap.from_pair_encodings(ragged, z[:2], [1, 1])),
        ("action", lambda: LatentSpaceRoadmap.from_pair_encodings(z[:2], z[:2], ragged)),
        ("z", lambda: lsr.nearest_nodes([[0.0, 0.0], [1.0]])),
    ]
    for name, call in cases:
        with pytest.raises(ValueError) as err:
            call()
        assert _msg(err).startswith(f"{OWNER}{name} must be a numeric array ("), name


def test_non_finite_encodings_message_names_the_first_five_rows():
    z = np.zeros((9, 2))
    z[[1, 2, 3, 5, 7, 8], 0] = np.nan  # six bad rows: the message shows the first five
    with pytest.raises(ValueError) as err:
        LatentSpaceRoadmap.build(z, [(0, 4)])
    want = "encodings contains NaN or inf in 6 row(s), first rows [1, 2, 3, 5, 7]"
    assert _msg(err) == OWNER + want


def test_a_one_member_cluster_sits_on_its_member_in_centers_and_drawing():
    """Labels set by hand (as load() reads them) may make a one-member node: its centre is it."""
    lsr = _assembled(np.array([[0.0], [1.0], [7.0]]), np.array([0, 0, 1]))
    np.testing.assert_allclose(lsr.centers, [[0.5], [7.0]])  # means by hand
    nodes = lsr.draw().axes[0].collections[1]  # no noise: members, then nodes
    mean = 8.0 / 3.0  # a 1-D latent is drawn centred, on a zero second axis
    np.testing.assert_allclose(nodes.get_offsets(), [[0.5 - mean, 0.0], [7.0 - mean, 0.0]])


def test_nearest_nodes_are_integer_ids_that_index_the_centres():
    lsr = LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0)], n=6), [(0, 6)])
    ids = lsr.nearest_nodes([[0.1, 0.0], [4.9, 0.0]])
    assert ids.dtype == np.int64
    np.testing.assert_allclose(lsr.centers[ids], lsr.centers[[lsr.labels[0], lsr.labels[6]]])


def test_projections_get_the_seed_and_the_capped_perplexity(monkeypatch):
    """The seed reaches PCA and t-SNE (and draw passes its own on); perplexity is capped at 30."""
    import sklearn.decomposition
    import sklearn.manifold

    made = []

    def spy(real):
        def make(*args, **kwargs):
            made.append(real(*args, **kwargs))
            return made[-1]

        return make

    monkeypatch.setattr(sklearn.decomposition, "PCA", spy(sklearn.decomposition.PCA))
    monkeypatch.setattr(sklearn.manifold, "TSNE", spy(sklearn.manifold.TSNE))
    z = np.random.default_rng(0).normal(size=(100, 3))
    lsr = _assembled(z, np.zeros(100, np.int64))
    lsr.project_2d("pca", seed=7)
    lsr.project_2d("tsne", seed=7)
    lsr.draw(seed=5)
    lsr.draw()
    pca, tsne, drawn, default = (m.get_params() for m in made)
    assert (pca["n_components"], pca["random_state"]) == (2, 7)
    # (100 - 1) / 3 = 33 points of perplexity, capped at 30.
    got = (tsne["n_components"], tsne["perplexity"], tsne["random_state"], tsne["init"])
    assert got == (2, 30.0, 7, "pca")
    assert (drawn["random_state"], default["random_state"]) == (5, 0)


def test_fitting_raises_no_warning():
    """``copy=True`` is passed on purpose: without it scikit-learn 1.9's HDBSCAN warns (FutureWarning,
    its default changes in 1.10) on every fit."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lsr = LatentSpaceRoadmap.build(_blobs([(0, 0), (5, 0)], n=6), [(0, 6)])
    assert lsr.n_nodes == 2
