"""Training data for the encoder stage: build (or open) a dataset, then serve loss-ready batches.

Every dataset choice of ``recipes/train_encoder.py`` is generated from our environments when
its folder does not exist yet, and opened (with its parameters checked) when it does:

==========================  ==============================================  ====================
name                        what                                            losses
==========================  ==============================================  ====================
``point_mass_frames``       PointMassPush frames, random or expert policy   vae / ae
``kuka_frames``             KukaGrasp 48x48 frames, random policy           vae / ae
``point_mass_trajectories`` PointMassPush expert trajectories (write-up     linearised
                            000), states or images
``box_stacking``            BoxStacking pairs D_f / D_l / D_r / D_m          vae (both images),
                            (write-up 002)                                  vae_a, contrastive
==========================  ==============================================  ====================

The builders return an :class:`EncoderData`: batches for one epoch at a time, already in
the form the loss reads (float CHW images in [0, 1], state vectors as they are), plus a few
fixed samples for the pictures and an evaluation set with ground-truth states. An epoch's
order depends only on ``(seed, epoch)``, so a resumed run sees the batches the uninterrupted
run would have seen.

Frame and pair batches come from TorchRL replay buffers over the memory-mapped storage
(``MemmapDataset.as_replay_buffer`` with ``SamplerWithoutReplacement``), converted by
TorchRL's ``ToTensorImage`` as a replay-buffer transform; only the sampled rows are read.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tqdm.auto import tqdm

from trl_staterep.data.datasets import MemmapDataset, TrajectoryWindowSampler

__all__ = [
    "DATASETS",
    "EncoderData",
    "FrameData",
    "PairData",
    "WindowData",
    "collect_frames",
    "epoch_generator",
    "make_training_data",
    "point_mass_trajectories",
    "box_stacking_pairs",
    "describe",
]

#: Dataset names understood by :func:`make_training_data`.
DATASETS = ("point_mass_frames", "kuka_frames", "point_mass_trajectories", "box_stacking")
#: Loss names understood by :func:`make_training_data` (``model.loss`` in the recipe).
LOSSES = ("vae", "linearised", "vae_a", "contrastive")

_MARKER = "trl_staterep_dataset.json"
_ENV_IDS = {
    "PointMassPush": "trl_staterep/PointMassPush-v0",
    "KukaGrasp": "trl_staterep/KukaGrasp-v0",
}


def epoch_generator(seed: int, epoch: int) -> torch.Generator:
    """A ``torch.Generator`` that depends only on ``(seed, epoch)``.

    Example:
        >>> a = torch.randperm(5, generator=epoch_generator(0, 3))
        >>> torch.equal(a, torch.randperm(5, generator=epoch_generator(0, 3)))
        True
    """
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}.")
    return int(value)


def _check_params(path: Path, found: Mapping[str, Any], wanted: Mapping[str, Any]) -> None:
    diff = {k: (found.get(k), v) for k, v in wanted.items() if found.get(k) != v}
    if diff:
        fields = "; ".join(f"{k}: on disk {a!r}, asked for {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"The dataset at {str(path)!r} was generated with other parameters ({fields}). "
            "Point the path elsewhere (the default path names these parameters) or delete it."
        )


def _fresh_tmp(path: Path) -> Path:
    # Generate beside the target and rename when complete: a killed generation leaves a
    # temporary folder (removed by the next attempt), never a half dataset at `path`.
    path.parent.mkdir(parents=True, exist_ok=True)
    for old in path.parent.glob(f".{path.name}.tmp-*"):
        shutil.rmtree(old, ignore_errors=True)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _images_to_float(x: torch.Tensor) -> torch.Tensor:
    from trl_staterep.transforms.image import to_float_chw

    return to_float_chw(x, check_range=False)


# ============================================================================ generation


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
    return {
        "pixels": image,
        "state": state.astype(np.float32),
        "object_positions": np.asarray(info["object_positions"], np.float32),
    }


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
    int64. Each episode is flushed as it ends, so a killed collection resumes from the last
    complete episode; asking for an existing dataset with other parameters is an error.

    Args:
        path: dataset folder (created, or opened and completed).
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
    import gymnasium as gym

    import trl_staterep.envs  # noqa: F401  (registers the ids)

    if env not in _ENV_IDS:
        raise ValueError(f"env must be one of {sorted(_ENV_IDS)}, got {env!r}.")
    if policy not in ("random", "expert", "scripted"):
        raise ValueError(f"policy must be 'random', 'expert' or 'scripted', got {policy!r}.")
    if policy == "expert" and env != "PointMassPush":
        raise ValueError(f"policy='expert' exists for PointMassPush only, not {env!r}.")
    if policy == "scripted" and env != "KukaGrasp":
        raise ValueError(f"policy='scripted' exists for KukaGrasp only, not {env!r}.")
    n_frames = _check_int("n_frames", n_frames, 1)
    image_size = _check_int("image_size", image_size, 8)
    seed = _check_int("seed", seed, 0)
    episode_steps = _check_int("episode_steps", episode_steps, 1)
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
    path = Path(path)
    if (path / "dataset.json").exists():
        ds = MemmapDataset(path)
        _check_params(path, ds.metadata, params)
        if ds.metadata.get("complete"):
            return ds
    else:
        ds = MemmapDataset(path, max_size=n_frames, metadata={**params, "episodes": 0})
    episode = int(ds.metadata.get("episodes", 0))
    kwargs = dict(env_kwargs or {})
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
    return ds


def point_mass_trajectories(
    path: str | os.PathLike,
    n_trajectories: int,
    *,
    image_size: int = 64,
    seed: int = 0,
    max_steps: int = 200,
    progress: bool = True,
) -> TensorDict:
    """Expert trajectories of PointMassPush (write-up 000), generated once and reused.

    A thin wrapper of :func:`trl_staterep.data.collect_expert_trajectories` that writes to a
    temporary folder and renames it when complete, and checks the parameters of an existing
    dataset.

    Args:
        path: dataset folder.
        n_trajectories: number of successful expert trajectories.
        image_size: side of the images.
        seed: seed of the first episode.
        max_steps: action limit per episode.
        progress: show tqdm bars.

    Returns:
        The memory-mapped trajectory TensorDict (batch ``[n]``).

    Example:
        >>> import tempfile
        >>> td = point_mass_trajectories(tempfile.mkdtemp() + "/t", 2, image_size=16,
        ...                              progress=False)
        >>> td["observation"].shape[0]
        2
    """
    from trl_staterep.data.expert import collect_expert_trajectories, load_expert_trajectories

    params = {
        "kind": "trajectories",
        "n_trajectories": _check_int("n_trajectories", n_trajectories, 1),
        "image_size": _check_int("image_size", image_size, 8),
        "seed": _check_int("seed", seed, 0),
        "max_steps": _check_int("max_steps", max_steps, 1),
    }
    path = Path(path)
    if path.exists():
        marker = path / _MARKER
        if marker.exists():
            _check_params(path, json.loads(marker.read_text()), params)
        td = load_expert_trajectories(path)
        if not marker.exists():  # made elsewhere: check what the data itself shows
            found = {"n_trajectories": td.shape[0], "image_size": td["pixels"].shape[-2]}
            _check_params(path, found, {k: params[k] for k in found})
        return td
    tmp = _fresh_tmp(path)
    collect_expert_trajectories(
        params["n_trajectories"],
        seed=params["seed"],
        image_size=params["image_size"],
        path=tmp,
        max_steps=params["max_steps"],
        progress=progress,
    )
    (tmp / _MARKER).write_text(json.dumps(params, indent=2, sort_keys=True))
    os.replace(tmp, path)
    return load_expert_trajectories(path)


def box_stacking_pairs(
    path: str | os.PathLike,
    variant: str,
    n_pairs: int,
    *,
    image_size: int = 64,
    seed: int = 0,
    split: str = "train",
    progress: bool = True,
) -> TensorDict:
    """BoxStacking pair dataset (write-up 002), rendered once and reused.

    Wraps :func:`trl_staterep.data.make_box_stacking_dataset` (temporary folder + rename) and
    checks an existing dataset's variant, split, size, seed and image size.

    Args:
        path: dataset folder.
        variant: ``"D_f"``, ``"D_l"``, ``"D_r"`` or ``"D_m"``.
        n_pairs: number of pairs.
        image_size: side of the images.
        seed: dataset seed.
        split: ``"train"`` or ``"holdout"``.
        progress: show a tqdm bar.

    Returns:
        The memory-mapped pair TensorDict (batch ``[n_pairs]``).

    Example:
        >>> import tempfile
        >>> td = box_stacking_pairs(tempfile.mkdtemp() + "/p", "D_f", 6, image_size=16,
        ...                         progress=False)
        >>> td["image1"].shape
        torch.Size([6, 16, 16, 3])
    """
    from trl_staterep.data.box_stacking import (
        box_stacking_dataset_info,
        load_box_stacking_dataset,
        make_box_stacking_dataset,
    )

    wanted = {
        "variant": variant,
        "n_pairs": _check_int("n_pairs", n_pairs, 1),
        "image_size": _check_int("image_size", image_size, 8),
        "seed": _check_int("seed", seed, 0),
        "split": split,
    }
    path = Path(path)
    if path.exists():
        _check_params(path, box_stacking_dataset_info(path), wanted)
        return load_box_stacking_dataset(path)
    tmp = _fresh_tmp(path)
    make_box_stacking_dataset(
        variant,
        wanted["n_pairs"],
        seed=wanted["seed"],
        image_size=wanted["image_size"],
        path=tmp,
        split=split,
        progress=progress,
    )
    os.replace(tmp, path)
    return load_box_stacking_dataset(path)


# ============================================================================ batches


class EncoderData:
    """Loss-ready batches, one epoch at a time, plus fixed samples for pictures and metrics.

    Subclasses set :attr:`kind` (``"frames"``, ``"windows"`` or ``"pairs"``), :attr:`keys`
    (the keys each batch holds) and :attr:`steps_per_epoch`, and implement :meth:`batches`,
    :meth:`preview` and :meth:`eval_set`.

    Attributes:
        kind: ``"frames"``, ``"windows"`` or ``"pairs"``.
        keys: entries of each batch.
        frame_key: the key of the observations (frames data; the loss's input key).
        seed: the seed that, with the epoch, fixes each epoch's batches.
        info: JSON-serialisable description (for the run summary).
    """

    kind: str = ""
    keys: tuple[str, ...] = ()
    frame_key: str = "pixels"
    seed: int = 0
    steps_per_epoch: int = 0
    info: dict[str, Any]

    def batches(self, epoch: int) -> Iterator[TensorDictBase]:
        """The batches of epoch ``epoch`` (0-based), the same for the same ``(seed, epoch)``."""
        raise NotImplementedError

    def __len__(self) -> int:
        return self.steps_per_epoch

    def preview(self) -> dict[str, Any]:
        """Fixed samples for the pictures.

        Returns:
            ``{"frames": [n, *obs] float, "path": {"start": [*obs], "goal": [*obs],
            "truth": [k, *obs] | None}}``.
        """
        raise NotImplementedError

    def eval_set(self, n: int = 512) -> dict[str, Any]:
        """Up to ``n`` fixed observations with ground truth for latent plots and metrics.

        Returns:
            ``{"frames": [m, *obs] float, "states": [m, D] float | None, "labels": [m] int |
            None, "label_name": str}`` (labels: a discrete ground truth, e.g. the box-stacking
            state index; ``states``: a continuous one).
        """
        raise NotImplementedError

    @property
    def observation(self) -> torch.Tensor:
        """One observation (float, loss-ready), e.g. to size an encoder."""
        return self.preview()["frames"][0]

    def input_fields(self) -> dict[str, int]:
        """The :class:`~trl_staterep.modules.EncoderConfig` input fields these observations need.

        Example:
            >>> data = FrameData(TensorDict({"pixels": torch.zeros(8, 16, 16, 3, dtype=torch.uint8)}, [8]),
            ...                  batch_size=4)
            >>> data.input_fields()
            {'image_size': 16, 'channels': 3}
        """
        x = self.observation
        if x.ndim == 3:
            if x.shape[-1] != x.shape[-2]:
                raise ValueError(f"images must be square, got {list(x.shape)} (CHW).")
            return {"image_size": int(x.shape[-1]), "channels": int(x.shape[0])}
        if x.ndim == 1:
            return {"input_dim": int(x.shape[0])}
        raise ValueError(
            f"observations must be images [C, H, W] or vectors [D], got {list(x.shape)}."
        )


def _rows(source: MemmapDataset | TensorDictBase) -> TensorDictBase:
    return source.data if isinstance(source, MemmapDataset) else source


def _is_image(x: torch.Tensor, batch_dims: int = 1) -> bool:
    return x.dtype == torch.uint8 and x.ndim - batch_dims == 3


def _replay_buffer(source, batch_size: int, image_keys: list[str], drop_last: bool):
    from torchrl.data import TensorDictReplayBuffer, TensorStorage
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    from torchrl.envs import ToTensorImage

    transform = ToTensorImage(in_keys=image_keys) if image_keys else None
    if isinstance(source, MemmapDataset) and not drop_last:
        return source.as_replay_buffer(batch_size, transform=transform)
    return TensorDictReplayBuffer(
        storage=TensorStorage(_rows(source)),
        sampler=SamplerWithoutReplacement(drop_last=drop_last),
        batch_size=batch_size,
        transform=transform,
    )


def _fixed_indices(n_rows: int, n: int, seed: int) -> torch.Tensor:
    # A fixed spread of rows (independent of the training order) for pictures and metrics.
    g = torch.Generator().manual_seed(int(seed) + 7919)
    return torch.randperm(n_rows, generator=g)[: min(n, n_rows)].sort().values


class FrameData(EncoderData):
    """Frames (images or vectors) for :class:`~trl_staterep.objectives.VAELoss`.

    Each epoch visits every row once in a random order (a replay buffer with
    ``SamplerWithoutReplacement``); uint8 HWC images become float CHW in [0, 1].

    Args:
        source: a :class:`MemmapDataset` or a TensorDict with one batch dimension.
        key: the observation entry (``"pixels"``, or e.g. ``"state"`` for vectors).
        batch_size: rows per batch.
        seed: with the epoch, fixes the order.
        state_key: ground truth for :meth:`eval_set` (``None``: none).
        drop_last: drop the last, smaller batch of each epoch.

    Example:
        >>> td = TensorDict({"pixels": torch.zeros(10, 16, 16, 3, dtype=torch.uint8)}, [10])
        >>> data = FrameData(td, batch_size=4)
        >>> [b["pixels"].shape[0] for b in data.batches(0)], data.steps_per_epoch
        ([4, 4, 2], 3)
    """

    kind = "frames"

    def __init__(
        self,
        source: MemmapDataset | TensorDictBase,
        key: str = "pixels",
        batch_size: int = 64,
        seed: int = 0,
        state_key: str | None = "state",
        drop_last: bool = False,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        rows = _rows(source)
        if key not in rows.keys():
            raise KeyError(
                f"FrameData: key {key!r} not in the dataset (keys: {sorted(rows.keys())})."
            )
        self.source = source
        self.frame_key = key
        self.keys = (key,)
        self.batch_size = _check_int("batch_size", batch_size, 1)
        self.seed = int(seed)
        self.state_key = state_key if (state_key and state_key in rows.keys()) else None
        self.drop_last = bool(drop_last)
        self.n_rows = rows.shape[0]
        if self.n_rows < (self.batch_size if drop_last else 1):
            raise ValueError(
                f"FrameData: {self.n_rows} rows cannot fill one batch of {self.batch_size} "
                "with drop_last=True."
            )
        self.image = _is_image(rows.get(key))
        div = (
            self.n_rows // self.batch_size
            if drop_last
            else math.ceil(self.n_rows / self.batch_size)
        )
        self.steps_per_epoch = div
        self.info = {"kind": "frames", "rows": self.n_rows, "key": key, **dict(info or {})}

    def batches(self, epoch: int) -> Iterator[TensorDictBase]:
        rb = _replay_buffer(
            self.source, self.batch_size, [self.frame_key] if self.image else [], self.drop_last
        )
        rb.set_rng(epoch_generator(self.seed, epoch))
        for _ in range(self.steps_per_epoch):
            yield rb.sample().select(*self.keys)

    def _get(self, idx: torch.Tensor) -> TensorDictBase:
        return _rows(self.source)[idx]

    def _frames(self, idx: torch.Tensor) -> torch.Tensor:
        x = self._get(idx).get(self.frame_key)
        x = torch.as_tensor(x)
        return _images_to_float(x) if self.image else x.float()

    def preview(self) -> dict[str, Any]:
        idx = _fixed_indices(self.n_rows, 8, self.seed)
        frames = self._frames(idx)
        # Interpolate between two frames far apart in the dataset (other episodes/states).
        ends = torch.tensor([0, self.n_rows - 1])
        ends_frames = self._frames(ends)
        return {
            "frames": frames,
            "path": {"start": ends_frames[0], "goal": ends_frames[1], "truth": None},
        }

    def eval_set(self, n: int = 512) -> dict[str, Any]:
        idx = _fixed_indices(self.n_rows, n, self.seed)
        rows = self._get(idx)
        states = (
            None if self.state_key is None else torch.as_tensor(rows.get(self.state_key)).float()
        )
        return {"frames": self._frames(idx), "states": states, "labels": None, "label_name": ""}


class PairData(EncoderData):
    """BoxStacking-style pairs for VAE-A / contrastive losses, or their images for a VAE.

    Args:
        source: a pair TensorDict (``image1``, ``image2``, ``action``, ``state1``, ``state2``...)
            or a :class:`MemmapDataset` over one.
        batch_size: pairs per batch; with ``as_frames`` the number of *images* per batch
            (``batch_size // 2`` pairs, both images of each).
        seed: with the epoch, fixes the order.
        as_frames: yield ``{"pixels": cat(image1, image2)}`` for a plain VAE.
        drop_last: drop the last, smaller batch of each epoch.

    Example:
        >>> td = TensorDict({"image1": torch.zeros(6, 16, 16, 3, dtype=torch.uint8),
        ...     "image2": torch.zeros(6, 16, 16, 3, dtype=torch.uint8),
        ...     "action": torch.tensor([1, 0, 1, 0, 1, 0])}, [6])
        >>> b = next(PairData(td, batch_size=4).batches(0))
        >>> b["image1"].shape, b["image1"].dtype
        (torch.Size([4, 3, 16, 16]), torch.float32)
    """

    kind = "pairs"

    def __init__(
        self,
        source: MemmapDataset | TensorDictBase,
        batch_size: int = 64,
        seed: int = 0,
        as_frames: bool = False,
        drop_last: bool = False,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        rows = _rows(source)
        missing = {"image1", "image2", "action"} - set(rows.keys())
        if missing:
            raise KeyError(
                f"PairData: the pairs lack {sorted(missing)} (keys: {sorted(rows.keys())})."
            )
        self.source = source
        self.as_frames = bool(as_frames)
        batch_size = _check_int("batch_size", batch_size, 2 if as_frames else 1)
        self.batch_size = batch_size
        self.pair_batch = batch_size // 2 if as_frames else batch_size
        self.seed = int(seed)
        self.drop_last = bool(drop_last)
        self.n_rows = rows.shape[0]
        self.image = _is_image(rows.get("image1"))
        self.kind = "frames" if as_frames else "pairs"
        self.frame_key = "pixels" if as_frames else "image1"
        self.keys = ("pixels",) if as_frames else ("image1", "image2", "action")
        n = self.n_rows
        self.steps_per_epoch = n // self.pair_batch if drop_last else math.ceil(n / self.pair_batch)
        if self.steps_per_epoch < 1:
            raise ValueError(f"PairData: {n} pairs cannot fill one batch of {self.pair_batch}.")
        self.info = {"kind": self.kind, "pairs": n, **dict(info or {})}

    def batches(self, epoch: int) -> Iterator[TensorDictBase]:
        images = ["image1", "image2"] if self.image else []
        rb = _replay_buffer(self.source, self.pair_batch, images, self.drop_last)
        rb.set_rng(epoch_generator(self.seed, epoch))
        for _ in range(self.steps_per_epoch):
            b = rb.sample()
            if self.as_frames:
                x = torch.cat([b.get("image1"), b.get("image2")], 0)
                yield TensorDict({"pixels": x}, batch_size=[x.shape[0]])
            else:
                yield b.select("image1", "image2", "action")

    def _images(self, key: str, idx: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(_rows(self.source).get(key)[idx])
        return _images_to_float(x) if self.image else x.float()

    def pair_batches(self, batch_size: int = 256) -> Iterator[TensorDictBase]:
        """Every pair once, in order, loss-ready (e.g. for ``estimate_margin``)."""
        for start in range(0, self.n_rows, batch_size):
            idx = torch.arange(start, min(start + batch_size, self.n_rows))
            yield TensorDict(
                {
                    "image1": self._images("image1", idx),
                    "image2": self._images("image2", idx),
                    "action": torch.as_tensor(_rows(self.source).get("action")[idx]),
                },
                batch_size=[len(idx)],
            )

    def preview(self) -> dict[str, Any]:
        idx = _fixed_indices(self.n_rows, 8, self.seed)
        frames = self._images("image1", idx)
        action = torch.as_tensor(_rows(self.source).get("action"))
        act = torch.nonzero(action == 1).flatten()
        k = int(act[0]) if len(act) else 0
        k_idx = torch.tensor([k])
        start, goal = self._images("image1", k_idx)[0], self._images("image2", k_idx)[0]
        return {"frames": frames, "path": {"start": start, "goal": goal, "truth": None}}

    def eval_set(self, n: int = 512) -> dict[str, Any]:
        idx = _fixed_indices(self.n_rows, n, self.seed)
        rows = _rows(self.source)
        labels = None
        states = None
        if "state1" in rows.keys():
            states = torch.as_tensor(rows.get("state1")[idx]).float()
            try:
                from trl_staterep.envs.box_stacking import state_index

                labels = torch.tensor([state_index(s.long().tolist()) for s in states])
            except (ImportError, ValueError, KeyError):
                labels = None
        return {
            "frames": self._images("image1", idx),
            "states": states,
            "labels": labels,
            "label_name": "box-stacking state" if labels is not None else "",
        }


class WindowData(EncoderData):
    """Start / goal / intermediate windows of expert trajectories for ``LinearisedVAELoss``.

    Windows are drawn by :class:`~trl_staterep.data.TrajectoryWindowSampler` (write-up 000's
    Algorithm 1), whose generator is reseeded from ``(seed, epoch)`` at each epoch. An
    epoch is ``steps_per_epoch`` batches; by default as many as make the intermediate
    frames add up to the number of valid frames.

    Args:
        trajectories: an expert-trajectory TensorDict (``collect_expert_trajectories``).
        frame_key: ``"observation"`` (8-D states) or ``"pixels"`` (images).
        batch_size: windows per batch.
        num_intermediate: frames N between start and goal.
        endpoint_window: endpoints lie within this many frames of the ends.
        steps_per_epoch: batches per epoch (``None``: see above).
        seed: with the epoch, fixes the windows.
        eval_trajectories: how many trajectories (from the last) :meth:`eval_set` uses.

    Example:
        >>> traj = TensorDict({"observation": torch.randn(4, 30, 8),
        ...                    "mask": torch.ones(4, 30, dtype=torch.bool)}, [4])
        >>> data = WindowData(traj, batch_size=8, num_intermediate=4)
        >>> b = next(data.batches(0))
        >>> b["intermediate"].shape, b["progress"].shape
        (torch.Size([8, 4, 8]), torch.Size([8, 4]))
    """

    kind = "windows"
    keys = ("start", "goal", "intermediate", "progress")

    def __init__(
        self,
        trajectories: TensorDictBase,
        frame_key: str = "observation",
        batch_size: int = 64,
        num_intermediate: int = 8,
        endpoint_window: int = 5,
        steps_per_epoch: int | None = None,
        seed: int = 0,
        eval_trajectories: int = 8,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        self.trajectories = trajectories
        self.frame_key = frame_key
        self.sampler = TrajectoryWindowSampler(
            trajectories, frame_key, num_intermediate, endpoint_window, seed=seed
        )
        self.batch_size = _check_int("batch_size", batch_size, 1)
        self.num_intermediate = _check_int("num_intermediate", num_intermediate, 1)
        self.seed = int(seed)
        self.image = _is_image(self.sampler.frames, batch_dims=2)
        n_frames = int(self.sampler.lengths.sum())
        if steps_per_epoch is None:
            steps_per_epoch = max(
                1, math.ceil(n_frames / (self.batch_size * self.num_intermediate))
            )
        self.steps_per_epoch = _check_int("steps_per_epoch", steps_per_epoch, 1)
        self.eval_trajectories = _check_int("eval_trajectories", eval_trajectories, 1)
        self.info = {
            "kind": "windows",
            "trajectories": int(self.sampler.lengths.numel()),
            "frames": n_frames,
            "frame_key": frame_key,
            "num_intermediate": self.num_intermediate,
            **dict(info or {}),
        }

    def _convert(self, x: torch.Tensor) -> torch.Tensor:
        return _images_to_float(torch.as_tensor(x)) if self.image else torch.as_tensor(x).float()

    def batches(self, epoch: int) -> Iterator[TensorDictBase]:
        self.sampler.generator = epoch_generator(self.seed, epoch)
        for _ in range(self.steps_per_epoch):
            b = self.sampler.sample(self.batch_size)
            yield TensorDict(
                {
                    "start": self._convert(b["start"]),
                    "goal": self._convert(b["goal"]),
                    "intermediate": self._convert(b["intermediate"]),
                    "progress": b["progress"],
                },
                batch_size=b.batch_size,
            )

    def trajectory(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Frames ``[L, *obs]`` (loss-ready) and states ``[L, 8]`` of trajectory ``i``."""
        length = int(self.sampler.lengths[i])
        frames = self._convert(self.sampler.frames[i, :length])
        states = torch.as_tensor(self.trajectories.get("observation")[i, :length]).float()
        return frames, states

    def preview(self, num: int = 8) -> dict[str, Any]:
        n = self.sampler.lengths.numel()
        i = n - 1  # the last trajectory: the same one every epoch
        frames, _ = self.trajectory(i)
        pick = torch.linspace(0, len(frames) - 1, num).round().long()
        return {
            "frames": frames[pick],
            "path": {"start": frames[0], "goal": frames[-1], "truth": frames[pick]},
        }

    def eval_set(self, n: int = 512) -> dict[str, Any]:
        total = self.sampler.lengths.numel()
        frames, states = [], []
        for i in range(max(0, total - self.eval_trajectories), total):
            f, s = self.trajectory(i)
            frames.append(f)
            states.append(s)
        frames_t, states_t = torch.cat(frames)[:n], torch.cat(states)[:n]
        return {"frames": frames_t, "states": states_t, "labels": None, "label_name": ""}


# ============================================================================ from a config


def _cfg_get(cfg: Mapping[str, Any], key: str, default: Any = None) -> Any:
    return cfg[key] if key in cfg and cfg[key] is not None else default


def make_training_data(
    cfg: Mapping[str, Any],
    *,
    loss: str,
    batch_size: int,
    seed: int = 0,
    progress: bool = True,
) -> EncoderData:
    """Build (or open) the dataset a data config names and wrap it for ``loss``.

    Args:
        cfg: a data config (``recipes/configs/train_encoder/data/*.yaml``): ``name`` (one of
            :data:`DATASETS`), ``path``, ``size`` (frames / trajectories / pairs),
            ``image_size``, ``seed`` and the dataset's own fields (``policy``, ``variant``,
            ``frame_key``, ``num_intermediate``...).
        loss: ``"vae"``, ``"linearised"``, ``"vae_a"`` or ``"contrastive"``: which batches.
        batch_size: rows (frames, windows or pairs) per batch.
        seed: seed of the batch order.
        progress: show tqdm bars while generating.

    Returns:
        An :class:`EncoderData`.

    Raises:
        ValueError: an unknown dataset or loss, a loss the dataset cannot feed, or an existing
            dataset generated with other parameters.

    Example:
        >>> import tempfile
        >>> cfg = {"name": "point_mass_frames", "path": tempfile.mkdtemp() + "/f", "size": 20,
        ...        "image_size": 16, "policy": "random", "episode_steps": 10, "seed": 0}
        >>> data = make_training_data(cfg, loss="vae", batch_size=8, progress=False)
        >>> data.kind, data.steps_per_epoch, data.input_fields()
        ('frames', 3, {'image_size': 16, 'channels': 3})
    """
    name = cfg.get("name")
    if name not in DATASETS:
        raise ValueError(f"data.name must be one of {list(DATASETS)}, got {name!r}.")
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {list(LOSSES)}, got {loss!r}.")
    if "path" not in cfg or not cfg["path"]:
        raise ValueError(f"data.path is required (the folder of the {name} dataset).")
    path = Path(str(cfg["path"]))
    size = _check_int("data.size", cfg.get("size"), 1)
    image_size = _check_int("data.image_size", cfg.get("image_size"), 8)
    data_seed = _check_int("data.seed", _cfg_get(cfg, "seed", 0), 0)
    info = {"name": name, "path": str(path)}

    if name in ("point_mass_frames", "kuka_frames"):
        if loss != "vae":
            raise ValueError(
                f"data={name} holds single frames, which feed model=vae/ae only; loss {loss!r} "
                + (
                    "needs trajectories: use data=point_mass_trajectories."
                    if loss == "linearised"
                    else "needs pairs: use data=box_stacking."
                )
            )
        env = "PointMassPush" if name == "point_mass_frames" else "KukaGrasp"
        ds = collect_frames(
            path,
            env,
            size,
            policy=_cfg_get(cfg, "policy", "random"),
            image_size=image_size,
            seed=data_seed,
            episode_steps=_cfg_get(cfg, "episode_steps", 100),
            env_kwargs=dict(_cfg_get(cfg, "env_kwargs", {})),
            progress=progress,
        )
        key = _cfg_get(cfg, "frame_key", "pixels")
        return FrameData(
            ds, key=key, batch_size=batch_size, seed=seed, info={**info, **ds.metadata}
        )

    if name == "point_mass_trajectories":
        if loss != "linearised":
            raise ValueError(
                f"data=point_mass_trajectories feeds model=linearised; for loss {loss!r} on expert "
                "frames use data=point_mass_frames data.policy=expert (the same episodes, as frames)."
            )
        td = point_mass_trajectories(
            path,
            size,
            image_size=image_size,
            seed=data_seed,
            max_steps=_cfg_get(cfg, "max_steps", 200),
            progress=progress,
        )
        return WindowData(
            td,
            frame_key=_cfg_get(cfg, "frame_key", "observation"),
            batch_size=batch_size,
            num_intermediate=_cfg_get(cfg, "num_intermediate", 8),
            endpoint_window=_cfg_get(cfg, "endpoint_window", 5),
            steps_per_epoch=_cfg_get(cfg, "steps_per_epoch", None),
            seed=seed,
            info=info,
        )

    # box_stacking
    if loss == "linearised":
        raise ValueError("model=linearised needs trajectories: use data=point_mass_trajectories.")
    variant = _cfg_get(cfg, "variant", "D_f")
    td = box_stacking_pairs(
        path,
        variant,
        size,
        image_size=image_size,
        seed=data_seed,
        split=_cfg_get(cfg, "split", "train"),
        progress=progress,
    )
    return PairData(
        td,
        batch_size=batch_size,
        seed=seed,
        as_frames=loss == "vae",
        info={**info, "variant": variant},
    )


def describe(data: EncoderData) -> dict[str, Any]:
    """JSON-serialisable facts about ``data`` for a run summary.

    Example:
        >>> td = TensorDict({"pixels": torch.zeros(8, 16, 16, 3, dtype=torch.uint8)}, [8])
        >>> describe(FrameData(td, batch_size=4))
        {'kind': 'frames', 'rows': 8, 'key': 'pixels', 'steps_per_epoch': 2}
    """
    out = {k: v for k, v in data.info.items() if isinstance(v, (str, int, float, bool, type(None)))}
    out["steps_per_epoch"] = data.steps_per_epoch
    return out
