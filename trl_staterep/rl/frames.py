"""Frame datasets for the encoder stage of ``recipes/ppo_vae.py``.

Three behaviour policies fill a :class:`~trl_staterep.data.datasets.MemmapDataset` of uint8
HWC ``pixels`` (plus ``episode`` and ``step`` indices):

- ``random`` / ``expert`` / ``scripted``:
  :func:`trl_staterep.training.datasets.collect_frames` (uniform actions; PointMassPush's
  scripted pusher; KukaGrasp's grasp script on privileged object poses);
- ``ppo``: the frames a pixel-baseline PPO run sees while it trains (write-up 001's dataset,
  about 111k frames), by :class:`FrameSink` as ``train_ppo(on_batch=...)``.

Every writer flushes per episode/batch, so a killed collection resumes where it stopped.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tensordict import TensorDict, TensorDictBase

from trl_staterep.data.datasets import MemmapDataset

__all__ = ["FrameSink", "open_complete_dataset"]


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def open_complete_dataset(path: str | os.PathLike, min_frames: int = 1) -> MemmapDataset | None:
    """The dataset at ``path`` if it exists and is complete (``metadata.complete`` or at least
    ``min_frames`` rows), else None (missing, or a collection to resume)."""
    p = Path(path)
    if not (p / "dataset.json").exists() and not (p / "meta.json").exists():
        return None
    ds = MemmapDataset.open(p)
    if ds.metadata.get("complete") or len(ds) >= min_frames:
        return ds
    return None


class FrameSink:
    """Append the ``pixels`` of PPO batches to a dataset (``train_ppo(on_batch=sink)``).

    Frames are the observations the policy acted on (root ``pixels``), in collection order;
    writing stops silently once ``max_frames`` are stored, and the dataset is marked complete.

    Args:
        path: dataset folder (created, or opened to continue a resumed run).
        max_frames: capacity.
        key: the image key in the batches.
        metadata: JSON-serialisable facts stored beside the data.

    Example:
        >>> import tempfile, torch
        >>> sink = FrameSink(tempfile.mkdtemp() + "/f", max_frames=10)
        >>> sink(TensorDict({"pixels": torch.zeros(2, 4, 8, 8, 3, dtype=torch.uint8)}, [2, 4]))
        >>> len(sink.dataset)
        8
    """

    def __init__(
        self,
        path: str | os.PathLike,
        max_frames: int,
        key: str = "pixels",
        metadata: Mapping[str, Any] | None = None,
    ):
        max_frames = _check_int("FrameSink: max_frames", max_frames, 1)
        path = Path(path)
        if (path / "dataset.json").exists():
            self.dataset = MemmapDataset(path)
        else:
            meta = {"kind": "frames", "policy": "ppo", **dict(metadata or {}), "complete": False}
            self.dataset = MemmapDataset(path, max_size=max_frames, metadata=meta)
        self.key = key

    def __call__(self, batch: TensorDictBase) -> None:
        ds = self.dataset
        room = ds.max_size - len(ds)
        if room <= 0:
            return
        frames = batch.get(self.key).reshape(-1, *batch.get(self.key).shape[batch.ndim :])
        frames = frames[:room].cpu()
        ds.metadata["complete"] = len(ds) + len(frames) >= ds.max_size
        ds.extend(TensorDict({"pixels": frames}, batch_size=[len(frames)]))
