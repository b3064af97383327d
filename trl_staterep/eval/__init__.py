"""Representation metrics on encodings with ground-truth states."""

from trl_staterep.eval.representation import (
    ground_truth_correlation,
    knn_mse,
    linear_probe_r2,
    progress_correlation,
)

__all__ = ["ground_truth_correlation", "knn_mse", "linear_probe_r2", "progress_correlation"]
