"""Representation metrics on encodings with ground-truth states, and Latent Space Roadmap metrics."""

from trl_staterep.eval.representation import (
    ground_truth_correlation,
    knn_mse,
    linear_probe_r2,
    progress_correlation,
)
from trl_staterep.eval.roadmap import (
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

__all__ = [
    "PlanExecution",
    "cluster_homogeneity",
    "edge_correctness",
    "execute_plan",
    "ground_truth_correlation",
    "knn_mse",
    "linear_probe_r2",
    "node_states",
    "plan_moves",
    "progress_correlation",
    "roadmap_cluster_metrics",
    "roadmap_metrics",
    "roadmap_path_scores",
    "sample_start_goal_pairs",
    "state_labels",
]
