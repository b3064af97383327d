"""Everything on disk: storage, every collector of frames, trajectories or pairs, and the one
open-or-build.

- :mod:`~trl_staterep.data.store`: checked reads (a truncated file or a bad sidecar is an
  error naming the file; opening never writes), atomic sidecar writes, :func:`open_or_build`
  and :func:`dataset_status`; the one sidecar, ``dataset.json`` (:func:`write_sidecar`: the
  ``complete`` marker and the generation parameters), for every dataset.
- :class:`MemmapDataset`: append-only, resumable, read through a ``TensorDictReplayBuffer``.
- :class:`TrajectoryWindowSampler`: start/goal/intermediate windows for the linearised loss.
- :func:`collect_frames` / :class:`FrameSink`: frame datasets from random, scripted or expert
  rollouts, or from the batches of a PPO run (:mod:`~trl_staterep.data.frames`).
- :func:`collect_expert_trajectories` / :func:`point_mass_trajectories`: PointMassPush expert
  trajectories (write-up 000).
- :func:`make_box_stacking_dataset` / :func:`box_stacking_pairs`: D_f / D_l / D_r / D_m pairs
  (write-up 002).

The env-specific builders import pymunk / pybullet lazily (on first use).
"""

from trl_staterep.data.datasets import MemmapDataset, TrajectoryWindowSampler, window_indices
from trl_staterep.data.store import DatasetError, dataset_status, open_or_build
from trl_staterep.lazy import lazy_exports

_LAZY = {
    "collect_frames": "trl_staterep.data.frames",
    "FrameSink": "trl_staterep.data.frames",
    "open_complete_dataset": "trl_staterep.data.frames",
    "point_mass_trajectories": "trl_staterep.data.expert",
    "box_stacking_pairs": "trl_staterep.data.box_stacking",
    "collect_expert_trajectories": "trl_staterep.data.expert",
    "load_expert_trajectories": "trl_staterep.data.expert",
    "trajectory_frames": "trl_staterep.data.expert",
    "ScriptedPusher": "trl_staterep.data.expert",
    "make_box_stacking_dataset": "trl_staterep.data.box_stacking",
    "make_box_stacking_holdout": "trl_staterep.data.box_stacking",
    "load_box_stacking_dataset": "trl_staterep.data.box_stacking",
}


__getattr__ = lazy_exports(__name__, _LAZY)


__all__ = [
    "DatasetError",
    "MemmapDataset",
    "TrajectoryWindowSampler",
    "dataset_status",
    "open_or_build",
    "window_indices",
    *_LAZY,
]
