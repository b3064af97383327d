"""Frame datasets for the encoder stage of ``recipes/ppo_vae.py``.

Three behaviour policies fill a :class:`~trl_staterep.data.datasets.MemmapDataset` of uint8
HWC ``pixels`` (plus ``episode`` and ``step`` indices):

- ``random`` / ``expert``: :func:`trl_staterep.training.datasets.collect_frames` (uniform
  actions; PointMassPush's scripted pusher);
- ``scripted`` on KukaGrasp: :class:`~trl_staterep.envs.kuka_scripted.ScriptedGraspPolicy`
  (privileged object poses from ``info``), by :func:`collect_scripted_frames`;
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
import torch
from tensordict import TensorDict, TensorDictBase

from trl_staterep.data.datasets import MemmapDataset

__all__ = ["FrameSink", "collect_scripted_frames", "open_complete_dataset"]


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


def _check_metadata(path: Path, found: Mapping[str, Any], wanted: Mapping[str, Any]) -> None:
    diff = {k: (found.get(k), v) for k, v in wanted.items() if found.get(k) != v}
    if diff:
        fields = "; ".join(f"{k}: dataset has {a!r}, asked for {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"the frame dataset at {str(path)!r} was collected with other parameters ({fields}); "
            "choose another frames.path or delete it"
        )


def collect_scripted_frames(
    path: str | os.PathLike,
    n_frames: int,
    *,
    image_size: int = 48,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> MemmapDataset:
    """Roll out KukaGrasp with the scripted grasp policy and store every frame.

    Episode ``k`` is reset with seed ``seed + k``; frame ``t`` is the camera image before
    action ``t`` (the reset image included, the final one too). Rows: ``pixels`` uint8
    ``[H, W, 3]``, ``episode``, ``step`` and ``success`` (the episode's grasp outcome).

    Args:
        path: dataset folder (created, or opened and completed).
        n_frames: number of frames.
        image_size: camera image side.
        seed: seed of the first episode.
        env_kwargs: extra ``KukaGraspEnv`` arguments (``num_objects``, ``is_test``...).
        progress: show a tqdm bar.

    Returns:
        The complete dataset.

    Raises:
        ValueError: an existing dataset at ``path`` collected with other parameters.

    Example:
        >>> import tempfile
        >>> ds = collect_scripted_frames(tempfile.mkdtemp() + "/f", 25, image_size=16,
        ...     env_kwargs={"num_objects": 1}, progress=False)
        >>> len(ds), ds.data["pixels"].shape[1:]
        (25, torch.Size([16, 16, 3]))
    """
    import gymnasium as gym
    from tqdm.auto import tqdm

    import trl_staterep.envs  # noqa: F401  (registers the ids)
    from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy

    n_frames = _check_int("collect_scripted_frames: n_frames", n_frames, 1)
    image_size = _check_int("collect_scripted_frames: image_size", image_size, 8)
    seed = _check_int("collect_scripted_frames: seed", seed, 0)
    kwargs = dict(env_kwargs or {})
    params = {
        "kind": "frames",
        "env": "KukaGrasp",
        "policy": "scripted",
        "image_size": image_size,
        "seed": seed,
        "n_frames": n_frames,
        "env_kwargs": kwargs,
    }
    path = Path(path)
    if (path / "dataset.json").exists():
        ds = MemmapDataset(path)
        _check_metadata(path, ds.metadata, params)
        if ds.metadata.get("complete"):
            return ds
    else:
        ds = MemmapDataset(path, max_size=n_frames, metadata={**params, "episodes": 0})
    episode = int(ds.metadata.get("episodes", 0))
    env = gym.make("trl_staterep/KukaGrasp-v0", render_mode="rgb_array", image_size=image_size, **kwargs)
    policy = ScriptedGraspPolicy(
        dv=float(kwargs.get("dv", 0.06)),
        remove_height_hack=bool(kwargs.get("remove_height_hack", True)),
    )
    try:
        with tqdm(total=n_frames, initial=len(ds), desc="KukaGrasp frames (scripted)",
                  disable=not progress) as bar:
            while len(ds) < n_frames:
                obs, info = env.reset(seed=seed + episode)
                policy.reset()
                frames = [env.render()]
                done = False
                success = False
                while not done:
                    obs, reward, terminated, truncated, info = env.step(policy(obs, info))
                    frames.append(env.render())
                    done = terminated or truncated
                    success = success or reward > 0
                frames = frames[: n_frames - len(ds)]
                n = len(frames)
                td = TensorDict(
                    {
                        "pixels": torch.as_tensor(np.stack(frames)),
                        "episode": torch.full((n,), episode, dtype=torch.int64),
                        "step": torch.arange(n, dtype=torch.int64),
                        "success": torch.full((n,), bool(success)),
                    },
                    batch_size=[n],
                )
                episode += 1
                ds.metadata["episodes"] = episode
                ds.metadata["complete"] = len(ds) + n >= n_frames
                ds.extend(td)
                bar.update(n)
    finally:
        env.close()
    return ds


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
        >>> import tempfile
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
        frames = batch.get(self.key).reshape(-1, *batch.get(self.key).shape[batch.ndim:])
        frames = frames[:room].cpu()
        ds.metadata["complete"] = len(ds) + len(frames) >= ds.max_size
        ds.extend(TensorDict({"pixels": frames}, batch_size=[len(frames)]))
