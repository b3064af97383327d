"""Datasets: memmap frame/trajectory/pair datasets on TorchRL replay buffers.

- :class:`MemmapDataset`: append-only, resumable, read through a ``TensorDictReplayBuffer``.
- :class:`TrajectoryWindowSampler`: start/goal/intermediate windows for the linearised loss.
- :func:`collect_expert_trajectories`: PointMassPush expert trajectories (write-up 000).
- :func:`make_box_stacking_dataset`: D_f / D_l / D_r / D_m pairs (write-up 002).

The env-specific builders import pymunk / pybullet lazily (on first use).
"""

from trl_staterep.data.datasets import MemmapDataset, TrajectoryWindowSampler, window_indices

_LAZY = {
    "collect_expert_trajectories": "trl_staterep.data.expert",
    "load_expert_trajectories": "trl_staterep.data.expert",
    "trajectory_frames": "trl_staterep.data.expert",
    "ScriptedPusher": "trl_staterep.data.expert",
    "make_box_stacking_dataset": "trl_staterep.data.box_stacking",
    "make_box_stacking_holdout": "trl_staterep.data.box_stacking",
    "load_box_stacking_dataset": "trl_staterep.data.box_stacking",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'trl_staterep.data' has no attribute {name!r}")


__all__ = ["MemmapDataset", "TrajectoryWindowSampler", "window_indices", *_LAZY]
