"""Training data for the encoder stage: build (or open) a dataset, then serve loss-ready batches.

Every dataset choice of ``recipes/train_encoder.py`` is generated from our environments when
its folder does not exist yet, and opened (with its parameters checked) when it does, by the
collectors of :mod:`trl_staterep.data` (which owns everything on disk; ``collect_frames``,
``point_mass_trajectories`` and ``box_stacking_pairs`` stay importable from here):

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
:func:`~trl_staterep.modules.to_float_chw` as a replay-buffer transform; only the sampled rows are read.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from trl_staterep.data.datasets import MemmapDataset, TrajectoryWindowSampler
from trl_staterep.lazy import lazy_exports
from trl_staterep.objectives.registry import loss_family, loss_family_names
from trl_staterep.validation import check_int

__all__ = [
    "DATASETS",
    "EncoderData",
    "FrameData",
    "PairData",
    "WindowData",
    "epoch_generator",
    "make_training_data",
    "describe",
]

# The collectors live in trl_staterep.data (which owns everything on disk); these names stay
# importable from here, loaded on first use so that importing training loads no simulator.
_FROM_DATA = {
    "collect_frames": "trl_staterep.data.frames",
    "point_mass_trajectories": "trl_staterep.data.expert",
    "box_stacking_pairs": "trl_staterep.data.box_stacking",
}


# LOSSES: the registered loss families (trl_staterep.objectives.registry), read when asked for.
__getattr__ = lazy_exports(__name__, _FROM_DATA, {"LOSSES": loss_family_names})


__all__ += list(_FROM_DATA)


#: Dataset names understood by :func:`make_training_data`.
DATASETS = ("point_mass_frames", "kuka_frames", "point_mass_trajectories", "box_stacking", "frames")
# LOSSES (module __getattr__): the loss names make_training_data understands, i.e. every
# registered loss family; each family's `data` says which batches it trains on.


def epoch_generator(seed: int, epoch: int) -> torch.Generator:
    """A ``torch.Generator`` that depends only on ``(seed, epoch)``.

    Example:
        >>> a = torch.randperm(5, generator=epoch_generator(0, 3))
        >>> torch.equal(a, torch.randperm(5, generator=epoch_generator(0, 3)))
        True
    """
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))


def _images_to_float(x: torch.Tensor) -> torch.Tensor:
    from trl_staterep.transforms.image import to_float_chw

    return to_float_chw(x, check_range=False)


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
            if x.shape[-1] in (1, 3, 4) and x.shape[0] == x.shape[1] and x.shape[0] > 4:
                raise ValueError(
                    f"images of shape {list(x.shape)} look like HWC: float images must be CHW "
                    "([C, H, W], e.g. x.permute(0, 3, 1, 2)); uint8 images may be HWC"
                )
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
    from torchrl.envs.transforms import UnaryTransform

    # The package's one image conversion (the values and strides ToTensorImage gives).
    transform = (
        UnaryTransform(in_keys=image_keys, out_keys=image_keys, fn=_images_to_float)
        if image_keys
        else None
    )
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
        self.batch_size = check_int("batch_size", batch_size, 1)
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
        batch_size = check_int("batch_size", batch_size, 2 if as_frames else 1)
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
        self.batch_size = check_int("batch_size", batch_size, 1)
        self.num_intermediate = check_int("num_intermediate", num_intermediate, 1)
        self.seed = int(seed)
        self.image = _is_image(self.sampler.frames, batch_dims=2)
        n_frames = int(self.sampler.lengths.sum())
        if steps_per_epoch is None:
            steps_per_epoch = max(
                1, math.ceil(n_frames / (self.batch_size * self.num_intermediate))
            )
        self.steps_per_epoch = check_int("steps_per_epoch", steps_per_epoch, 1)
        self.eval_trajectories = check_int("eval_trajectories", eval_trajectories, 1)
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


def _own_frames(
    cfg: Mapping[str, Any], path: Path, needs: str, loss: str, batch_size: int, seed: int
) -> FrameData:
    """``data=frames``: a frame dataset the user wrote (from any env), read as it is."""
    if needs != "frames":
        raise ValueError(
            f"data=frames holds single frames, which feed model=vae/ae only; loss {loss!r} "
            f"needs {needs}."
        )
    if not path.exists():
        raise FileNotFoundError(
            f"data=frames: no dataset at {str(path)!r}. Write your frames there first, e.g. "
            "MemmapDataset(path, max_size=N).extend(env.rollout(N)) (trl_staterep.data), or "
            "any TensorDict.memmap_(path) with a uint8 [N, H, W, C] (or float [N, C, H, W]) "
            "image entry."
        )
    ds = MemmapDataset.open(path)
    rows = ds.data
    size = _cfg_get(cfg, "size", None)
    if size is not None:
        size = check_int("data.size", size, 1)
        if size > rows.shape[0]:
            # It trained on the rows there were, and only summary.json's `rows` said so; a
            # dataset with fewer frames than asked is refused, as ppo_vae's frames stage does.
            raise ValueError(
                f"data=frames: data.size={size} asks for the first {size} rows, but the "
                f"dataset at {str(path)!r} holds {rows.shape[0]}: set data.size<="
                f"{rows.shape[0]}, or data.size=null for every row (preset=quick sets it to "
                "data.quick_size)."
            )
        rows = rows[:size]
    key = _cfg_get(cfg, "frame_key", "pixels")
    if key not in rows.keys():
        raise KeyError(
            f"data=frames: data.frame_key {key!r} is not in {str(path)!r} (its keys: "
            f"{sorted(rows.keys())})."
        )
    x = rows.get(key)
    if not (
        (x.dtype == torch.uint8 and x.ndim == 4) or (x.is_floating_point() and x.ndim in (2, 4))
    ):
        raise ValueError(
            f"data=frames: {key!r} must be uint8 images [N, H, W, C], float images "
            f"[N, C, H, W] in [0, 1], or float vectors [N, D]; got {x.dtype} of shape "
            f"{list(x.shape)}."
        )
    if x.is_floating_point():
        _check_float_rows(x, key, path, images=x.ndim == 4)
    state_key = _cfg_get(cfg, "state_key", "state")
    info = {"name": "frames", "path": str(path), **dict(ds.metadata)}
    return FrameData(
        rows, key=key, batch_size=batch_size, seed=seed, state_key=state_key, info=info
    )


def _check_float_rows(
    x: torch.Tensor, key: str, path: Any, *, images: bool, chunk: int = 4096
) -> None:
    """Refuse NaN / inf (and, for images, values outside [0, 1]) in float rows, naming the row.

    One pass before training: the loss checks each batch too, but a bad row met there stops
    a run partway through an epoch, and names neither the dataset nor the row.
    """
    for start in range(0, x.shape[0], chunk):
        block = x[start : start + chunk]
        bad = ~torch.isfinite(block).flatten(1).all(1)
        what = "NaN or inf values"
        if images and not bad.any():
            flat = block.flatten(1)
            bad = (flat < 0).any(1) | (flat > 1).any(1)
            what = "values outside [0, 1] (0-255 floats? divide by 255, or store uint8 HWC)"
        if bad.any():
            row = start + int(bad.nonzero()[0, 0])
            raise ValueError(
                f"data=frames: {key!r} in {str(path)!r} holds {what}, first in row {row}; "
                + (
                    "float images must be [N, C, H, W] in [0, 1]."
                    if images
                    else "float vectors [N, D] must be finite."
                )
            )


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
            :data:`DATASETS`; ``frames`` reads a dataset the user wrote at ``path``, with
            ``frame_key``, optional ``state_key`` and ``size``, the first rows, at most
            the dataset's), ``path``,
            ``size`` (frames / trajectories / pairs),
            ``image_size``, ``seed`` and the dataset's own fields (``policy``, ``variant``,
            ``frame_key``, ``num_intermediate``...).
        loss: a registered loss family (``"vae"``, ``"linearised"``, ``"vae_a"``,
            ``"contrastive"``...); its ``data`` (frames, windows or pairs) picks the batches.
        batch_size: rows (frames, windows or pairs) per batch.
        seed: seed of the batch order.
        progress: show tqdm bars while generating.

    Returns:
        An :class:`EncoderData`.

    Raises:
        ValueError: an unknown dataset or loss, a loss the dataset cannot feed, an existing
            dataset generated with other parameters, or (``frames``) a ``size`` above the
            dataset's rows.

    Example:
        >>> import tempfile
        >>> cfg = {"name": "point_mass_frames", "path": tempfile.mkdtemp() + "/f", "size": 20,
        ...        "image_size": 16, "policy": "random", "episode_steps": 10, "seed": 0}
        >>> data = make_training_data(cfg, loss="vae", batch_size=8, progress=False)
        >>> data.kind, data.steps_per_epoch, data.input_fields()
        ('frames', 3, {'image_size': 16, 'channels': 3})
    """
    from trl_staterep.data import box_stacking_pairs, collect_frames, point_mass_trajectories

    name = cfg.get("name")
    if name not in DATASETS:
        raise ValueError(f"data.name must be one of {list(DATASETS)}, got {name!r}.")
    needs = loss_family(loss, owner="loss").data
    if "path" not in cfg or not cfg["path"]:
        raise ValueError(f"data.path is required (the folder of the {name} dataset).")
    path = Path(str(cfg["path"]))
    if name == "frames":
        return _own_frames(cfg, path, needs, loss, batch_size, seed)
    size = check_int("data.size", cfg.get("size"), 1)
    image_size = check_int("data.image_size", cfg.get("image_size"), 8)
    data_seed = check_int("data.seed", _cfg_get(cfg, "seed", 0), 0)
    info = {"name": name, "path": str(path)}

    if name in ("point_mass_frames", "kuka_frames"):
        if needs != "frames":
            raise ValueError(
                f"data={name} holds single frames, which feed model=vae/ae only; loss {loss!r} "
                + (
                    "needs trajectories: use data=point_mass_trajectories."
                    if needs == "windows"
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
        if needs != "windows":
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
    if needs == "windows":
        raise ValueError(f"model={loss} needs trajectories: use data=point_mass_trajectories.")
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
        as_frames=needs == "frames",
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
