"""Representation metrics on encodings with ground-truth states, Latent Space Roadmap metrics,
and a state read-out that scores decoded box-stacking plans."""

from trl_staterep.eval.box_readout import (
    BoxStateReadout,
    box_plan_scores,
    load_box_readout,
    save_box_readout,
    train_box_readout,
)
from trl_staterep.eval.representation import (
    grasp_targets,
    ground_truth_correlation,
    knn_mse,
    linear_probe_r2,
    nonlinear_probe_r2,
    probe_split,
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
    "BoxStateReadout",
    "PlanExecution",
    "box_plan_scores",
    "cluster_homogeneity",
    "edge_correctness",
    "execute_plan",
    "grasp_targets",
    "ground_truth_correlation",
    "knn_mse",
    "linear_probe_r2",
    "load_box_readout",
    "node_states",
    "nonlinear_probe_r2",
    "plan_moves",
    "probe_split",
    "progress_correlation",
    "roadmap_cluster_metrics",
    "roadmap_metrics",
    "roadmap_path_scores",
    "sample_start_goal_pairs",
    "save_box_readout",
    "state_labels",
    "train_box_readout",
]
