"""Frame datasets: every collector of single frames, from scripted, random or PPO behaviour.

Three behaviour policies fill a :class:`~trl_staterep.data.datasets.MemmapDataset` of uint8
HWC ``pixels`` (plus ``episode`` and ``step`` indices, and ground-truth states):

- ``random`` / ``expert`` / ``scripted``: :func:`collect_frames` (uniform actions;
  PointMassPush's scripted pusher; KukaGrasp's grasp script on privileged object poses);
- ``ppo``: the frames a pixel-baseline PPO run sees while it trains (write-up 001's dataset,
  about 111k frames), by :class:`FrameSink` as ``train_ppo(on_batch=...)``.

Every writer flushes per episode/batch, so a killed collection resumes where it stopped;
:class:`FrameSink` keeps only the frames of batches its PPO checkpoint counts, so a resumed
PPO collection neither repeats nor skips a batch.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tqdm.auto import tqdm

from trl_staterep.data.datasets import MemmapDataset
from trl_staterep.data.store import (
    SIDECAR,
    DatasetError,
    check_params,
    dataset_status,
    open_or_build,
)
from trl_staterep.validation import check_int

__all__ = ["FrameSink", "collect_frames", "open_complete_dataset"]

_ENV_IDS = {
    "PointMassPush": "trl_staterep/PointMassPush-v0",
    "KukaGrasp": "trl_staterep/KukaGrasp-v0",
}


def _frame_policy(name: str, env_name: str, env, seed: int, env_kwargs: Mapping[str, Any]):
    """A callable ``(obs, info) -> action`` for one episode."""
    if name == "random":
        env.action_space.seed(seed)
        return lambda obs, info: env.action_space.sample()
    if name == "expert":
        from trl_staterep.data.expert import ScriptedPusher

        pusher = ScriptedPusher()
        pusher.reset()
        return lambda obs, info: pusher(obs)
    if name == "scripted":
        from trl_staterep.envs.kuka_scripted import ScriptedGraspPolicy

        grasp = ScriptedGraspPolicy(
            dv=float(env_kwargs.get("dv", 0.06)),
            remove_height_hack=bool(env_kwargs.get("remove_height_hack", True)),
        )
        grasp.reset()
        return grasp
    raise ValueError(f"policy must be 'random', 'expert' or 'scripted', got {name!r}.")


def _frame_row(env_name: str, env, obs: Any, info: Mapping[str, Any], image: np.ndarray) -> dict:
    if env_name == "PointMassPush":
        return {"pixels": image, "state": np.asarray(obs["observation"], np.float32)}
    # KukaGrasp: privileged ground truth from `info` (end effector, object positions).
    state = np.concatenate(
        [np.asarray(info["ee_position"], np.float32), [np.float32(info["ee_angle"])]]
    )
    row = {
        "pixels": image,
        "state": state.astype(np.float32),
        "object_positions": np.asarray(info["object_positions"], np.float32),
    }
    if "object_ids" in info:  # env_kwargs={"object_mask": True}: which object each pixel shows
        row["object_ids"] = np.asarray(info["object_ids"], np.uint8)
    return row


def collect_frames(
    path: str | os.PathLike,
    env: str,
    n_frames: int,
    *,
    policy: str = "random",
    image_size: int = 64,
    seed: int = 0,
    episode_steps: int = 100,
    env_kwargs: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> MemmapDataset:
    """Roll out ``env`` and store every frame in an append-only :class:`MemmapDataset`.

    Episode ``k`` is reset with seed ``seed + k``; frame ``t`` is the image before action
    ``t`` (the reset image included), and an episode ends when the env terminates or
    truncates, the expert succeeds, or after ``episode_steps`` actions. Rows: ``pixels``
    uint8 ``[H, W, 3]``, ``state`` float32 (PointMassPush: the 8-D observation; KukaGrasp:
    end-effector xyz and angle), ``object_positions`` (KukaGrasp), ``episode`` and ``step``
    int64; KukaGrasp with ``env_kwargs={"object_mask": True}`` adds ``object_ids``, uint8
    ``[H, W]`` (0: no object, ``k``: the ``k``-th object; the env's ``info["object_ids"]``). Each episode is flushed as it ends, so a killed collection resumes from the last
    complete episode; asking for an existing dataset with other parameters is an error.

    Args:
        path: dataset folder (created, or opened and completed; a half-made or corrupt one is
            rebuilt with a message).
        env: ``"PointMassPush"`` or ``"KukaGrasp"``.
        n_frames: number of frames (rows).
        policy: ``"random"`` (uniform actions), ``"expert"`` (PointMassPush's scripted
            pusher) or ``"scripted"`` (KukaGrasp's grasp script on privileged object poses).
        image_size: side of the square images.
        seed: seed of the first episode.
        episode_steps: most actions per episode.
        env_kwargs: extra constructor arguments of the env.
        progress: show a tqdm bar.

    Returns:
        The complete dataset.

    Example:
        >>> import tempfile
        >>> ds = collect_frames(tempfile.mkdtemp() + "/f", "PointMassPush", 30, image_size=16,
        ...                     episode_steps=10, progress=False)
        >>> len(ds), ds.data["pixels"].shape[1:]
        (30, torch.Size([16, 16, 3]))
    """
    import trl_staterep.envs  # noqa: F401  (registers the ids)

    if env not in _ENV_IDS:
        raise ValueError(f"env must be one of {sorted(_ENV_IDS)}, got {env!r}.")
    if policy not in ("random", "expert", "scripted"):
        raise ValueError(f"policy must be 'random', 'expert' or 'scripted', got {policy!r}.")
    if policy == "expert" and env != "PointMassPush":
        raise ValueError(f"policy='expert' exists for PointMassPush only, not {env!r}.")
    if policy == "scripted" and env != "KukaGrasp":
        raise ValueError(f"policy='scripted' exists for KukaGrasp only, not {env!r}.")
    n_frames = check_int("n_frames", n_frames, 1, owner="collect_frames")
    image_size = check_int("image_size", image_size, 8, owner="collect_frames")
    seed = check_int("seed", seed, 0, owner="collect_frames")
    episode_steps = check_int("episode_steps", episode_steps, 1, owner="collect_frames")
    params = {
        "kind": "frames",
        "env": env,
        "policy": policy,
        "image_size": image_size,
        "seed": seed,
        "episode_steps": episode_steps,
        "n_frames": n_frames,
        "env_kwargs": dict(env_kwargs or {}),
    }
    kwargs = dict(env_kwargs or {})

    def build(folder: Path) -> None:
        if (folder / SIDECAR).exists():
            ds = MemmapDataset(folder)  # a killed collection: continue after its last episode
        else:
            ds = MemmapDataset(folder, max_size=n_frames, metadata={**params, "episodes": 0})
        _collect(ds, env, n_frames, policy, image_size, seed, episode_steps, kwargs, progress)

    return open_or_build(
        path, params, build=build, load=MemmapDataset.open, resumable=True, owner="collect_frames"
    )


def _collect(
    ds: MemmapDataset,
    env: str,
    n_frames: int,
    policy: str,
    image_size: int,
    seed: int,
    episode_steps: int,
    kwargs: dict[str, Any],
    progress: bool,
) -> None:
    import gymnasium as gym

    episode = int(ds.metadata.get("episodes", 0))
    gym_env = gym.make(_ENV_IDS[env], render_mode="rgb_array", image_size=image_size, **kwargs)
    try:
        with tqdm(
            total=n_frames, initial=len(ds), desc=f"{env} frames ({policy})", disable=not progress
        ) as bar:
            while len(ds) < n_frames:
                ep_seed = seed + episode
                obs, info = gym_env.reset(seed=ep_seed)
                act = _frame_policy(policy, env, gym_env, ep_seed, kwargs)
                rows = [_frame_row(env, gym_env, obs, info, gym_env.render())]
                for _ in range(episode_steps):
                    obs, _, terminated, truncated, info = gym_env.step(act(obs, info))
                    rows.append(_frame_row(env, gym_env, obs, info, gym_env.render()))
                    success = info.get("is_success", False)  # PointMassPush's expert stops there
                    done = terminated or truncated or (policy == "expert" and success)
                    if done or len(ds) + len(rows) >= n_frames:
                        break
                rows = rows[: n_frames - len(ds)]
                td = TensorDict(
                    {k: torch.as_tensor(np.stack([r[k] for r in rows])) for k in rows[0]},
                    batch_size=[len(rows)],
                )
                td["episode"] = torch.full((len(rows),), episode, dtype=torch.int64)
                td["step"] = torch.arange(len(rows), dtype=torch.int64)
                episode += 1
                ds.metadata["episodes"] = episode
                ds.metadata["complete"] = len(ds) + len(rows) >= n_frames
                ds.extend(td)  # writes the rows, then the row count and metadata
                bar.update(len(rows))
    finally:
        gym_env.close()


def open_complete_dataset(
    path: str | os.PathLike,
    min_frames: int = 1,
    params: Mapping[str, Any] | None = None,
) -> MemmapDataset | None:
    """The dataset at ``path`` if it exists and is complete (``metadata.complete`` or at least
    ``min_frames`` rows), else None (missing, or a collection to resume).

    With ``params`` (the generation parameters a caller is about to collect with), a dataset
    made with other ones, or a complete one with fewer than ``min_frames`` rows, is an error:
    it belongs to another run and must not be reused as this one's.

    Raises:
        ValueError: with ``params``, the dataset was generated with other parameters, or holds
            fewer than ``min_frames`` rows.

    Example:
        >>> import tempfile
        >>> open_complete_dataset(tempfile.mkdtemp()) is None
        True
    """
    status, found = dataset_status(path)
    if status not in ("complete", "partial"):
        return None
    if params is not None:
        check_params(path, found, params)  # the message train_encoder's datasets give
    try:
        ds = MemmapDataset.open(path)
    except DatasetError as err:
        print(f"open_complete_dataset: {err}", file=sys.stderr)
        return None  # the collector rebuilds it
    if params is not None and ds.metadata.get("complete") and len(ds) < min_frames:
        raise ValueError(
            f"The dataset at {str(path)!r} holds {len(ds)} frames, fewer than the {min_frames} "
            "asked for. Point the path elsewhere (the default path names these parameters) or "
            "delete it."
        )
    if ds.metadata.get("complete") or len(ds) >= min_frames:
        return ds
    return None


def _checkpoint_frames(checkpoint: Path) -> int:
    if not checkpoint.exists():
        return 0
    from trl_staterep.rl.ppo import load_ppo_checkpoint  # rl imports data, not the reverse

    return int(load_ppo_checkpoint(checkpoint)["frames"])


class FrameSink:
    """Append the ``pixels`` of PPO batches to a dataset (``train_ppo(on_batch=sink)``).

    Frames are the observations the policy acted on (root ``pixels``), in collection order;
    writing stops silently once ``max_frames`` are stored, and the dataset is marked complete.
    Call :meth:`finish` when the PPO run ends.

    ``train_ppo`` hands a batch to the sink before it updates on it, and checkpoints only
    every ``checkpoint_every`` batches, so a killed run leaves frames of batches its
    checkpoint does not count; the resumed run collects those batches again. With
    ``checkpoint`` (the run's ``ppo_last.pt``) the sink keeps only the frames the checkpoint
    counts (none when there is no checkpoint yet, i.e. the PPO run starts afresh).

    Args:
        path: dataset folder (created, or opened to continue a resumed run; a corrupt or
            half-made one is rebuilt with a message).
        max_frames: capacity.
        key: the image key in the batches.
        metadata: JSON-serialisable facts stored beside the data; an existing dataset must
            have been made with the same.
        checkpoint: the PPO checkpoint of the run feeding the sink, read with
            :func:`~trl_staterep.rl.ppo.load_ppo_checkpoint`; ``None`` keeps every stored row.

    Example:
        >>> import tempfile, torch
        >>> sink = FrameSink(tempfile.mkdtemp() + "/f", max_frames=10)
        >>> sink(TensorDict({"pixels": torch.zeros(2, 4, 8, 8, 3, dtype=torch.uint8)}, [2, 4]))
        >>> len(sink.dataset), sink.finish().metadata["complete"]
        (8, True)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        max_frames: int,
        key: str = "pixels",
        metadata: Mapping[str, Any] | None = None,
        *,
        checkpoint: str | os.PathLike | None = None,
    ):
        max_frames = check_int("max_frames", max_frames, 1, owner="FrameSink")
        path = Path(path)
        meta = {"kind": "frames", "policy": "ppo", **dict(metadata or {})}

        def build(folder: Path) -> None:
            if not (folder / SIDECAR).exists():
                MemmapDataset(folder, max_size=max_frames, metadata={**meta, "complete": False})

        self.dataset = open_or_build(
            path, meta, build=build, load=MemmapDataset.open, resumable=True, owner="FrameSink"
        )
        if self.dataset.max_size != max_frames:
            raise ValueError(
                f"FrameSink: the dataset at {str(path)!r} holds up to {self.dataset.max_size} "
                f"frames, asked for max_frames={max_frames}. Point the path elsewhere or "
                "delete it."
            )
        self.key = key
        if checkpoint is not None and not self.dataset.metadata.get("complete"):
            self._keep_checkpointed(Path(checkpoint))

    def _keep_checkpointed(self, checkpoint: Path) -> None:
        ds = self.dataset
        keep = min(_checkpoint_frames(checkpoint), ds.max_size)
        if len(ds) > keep:
            print(
                f"FrameSink: keeping the {keep} of {len(ds)} frames at {str(ds.path)!r} that "
                f"{str(checkpoint)!r} counts (the rest are from batches it never saw)",
                file=sys.stderr,
                flush=True,
            )
            ds.truncate(keep)
        elif len(ds) < keep:
            raise DatasetError(
                f"FrameSink: {str(checkpoint)!r} counts {keep} frames but {str(ds.path)!r} holds "
                f"only {len(ds)}; the dataset does not belong to this PPO run. Delete both (or "
                "neither) to start the collection again"
            )

    def __call__(self, batch: TensorDictBase) -> None:
        ds = self.dataset
        room = ds.max_size - len(ds)
        if room <= 0:
            return
        frames = batch.get(self.key).reshape(-1, *batch.get(self.key).shape[batch.ndim :])
        frames = frames[:room].cpu()
        ds.metadata["complete"] = len(ds) + len(frames) >= ds.max_size
        ds.extend(TensorDict({"pixels": frames}, batch_size=[len(frames)]))

    def finish(self) -> MemmapDataset:
        """Mark the dataset complete (the PPO run has ended), write it, and return it."""
        self.dataset.metadata["complete"] = True
        self.dataset.flush()
        return self.dataset
