"""On-disk datasets: append-only memmap TensorDicts read through TorchRL replay buffers.

Frames, expert trajectories and weak-supervision pairs all live in one format: a
tensordict memmap folder (``TensorDict.memmap_``) plus the one sidecar, ``dataset.json``
(:func:`~trl_staterep.data.store.write_sidecar`), holding the number of valid rows and the
completeness marker. Rows are written in place, so a 100k-frame dataset never sits in
memory, and a killed collection resumes from the last flushed row.
"""

from __future__ import annotations

import numbers
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from trl_staterep.data.store import (
    SIDECAR,
    DatasetError,
    holds_only_memmap_remains,
    load_memmap,
    read_sidecar,
    write_sidecar,
)
from trl_staterep.validation import check_int

_META = SIDECAR
_DATA = "data"


class MemmapDataset:
    """An append-only dataset of TensorDict rows stored as memory-mapped files.

    The first :meth:`extend` fixes the schema (keys, per-row shapes and dtypes) and
    preallocates ``max_size`` rows on disk. :meth:`as_replay_buffer` wraps the valid rows in a
    ``TensorDictReplayBuffer`` over a ``TensorStorage`` whose tensors stay memory-mapped, so
    sampling reads only the sampled rows.

    A folder written by ``TensorDict.memmap_`` without ``dataset.json``, or whose sidecar
    counts no rows (a pair or trajectory dataset), opens too, with every row valid.

    ``metadata["complete"]`` is the completeness marker (the sidecar's ``complete``): set
    it before a write; unset, a dataset is complete when full. A complete dataset opens
    with ``metadata["complete"] = True``.

    Opening never writes. A ``.memmap`` file whose size differs from what ``meta.json``
    says, a ``dataset.json`` that is not readable or claims more rows than the data holds,
    are :class:`~trl_staterep.data.store.DatasetError` (a ``ValueError``) naming the file.
    A kill inside the first :meth:`extend` (data files half made, no row committed) opens
    as an empty dataset that the next :meth:`extend` writes again.

    Args:
        path: folder of the dataset (created if missing).
        max_size: capacity in rows; needed to create a dataset, ignored when opening one.
        metadata: JSON-serialisable facts kept beside the data (env, seed, image size...).

    Example:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> ds = MemmapDataset(tempfile.mkdtemp(), max_size=100)
        >>> ds.extend(TensorDict({"pixels": torch.zeros(10, 8, 8, 3, dtype=torch.uint8)}, [10]))
        >>> len(ds)
        10
        >>> ds.as_replay_buffer(batch_size=4).sample()["pixels"].shape
        torch.Size([4, 8, 8, 3])
    """

    def __init__(
        self,
        path: str | os.PathLike,
        max_size: int | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self._data: TensorDictBase | None = None
        self._len = 0
        self.metadata: dict[str, Any] = dict(metadata or {})
        self._read_only = False
        meta_file = self.path / _META
        sidecar = read_sidecar(self.path) if meta_file.exists() else None
        if sidecar is not None and "len" in sidecar.extra:
            self._open(meta_file, sidecar)
        elif (self.path / "meta.json").exists():
            # A plain tensordict memmap folder (pair and trajectory datasets keep their data
            # at the root): every row is valid, read-only use. Its sidecar's metadata (kind,
            # generation parameters) is shown; writing would replace that sidecar with one
            # that points at a data folder this layout does not have.
            self._data = load_memmap(self.path)
            if self._data.batch_dims == 0:
                # rows are indexed along the first batch dimension; without one there are none
                raise DatasetError(
                    f"MemmapDataset: {str(self.path)!r} is a tensordict memmap folder with batch "
                    "size [] (no rows); a dataset needs a batch dimension of rows, e.g. "
                    "TensorDict(..., batch_size=[n]).memmap_(path)"
                )
            self._len = self.max_size = self._data.shape[0]
            self._read_only = True
            if sidecar is not None:
                marker = {"complete": True} if sidecar.complete else {}
                self.metadata = {**sidecar.metadata, **marker, **self.metadata}
        else:
            # A bool is an int to Python: max_size=True made a 1-row folder that could be
            # neither extended nor reopened (its sidecar's max_size is not an int).
            if (
                not isinstance(max_size, numbers.Integral)
                or isinstance(max_size, bool)
                or max_size < 1
            ):
                raise ValueError(
                    f"MemmapDataset: creating a dataset at {str(self.path)!r} needs "
                    f"max_size, an int >= 1; got {max_size!r}"
                )
            if self.path.is_dir() and not holds_only_memmap_remains(self.path):
                raise ValueError(
                    f"MemmapDataset: {str(self.path)!r} is not empty and holds no dataset of "
                    "ours (nothing is written or removed there); point the path elsewhere or "
                    "empty the folder"
                )
            self.max_size = int(max_size)  # a numpy int is not JSON
            self.path.mkdir(parents=True, exist_ok=True)
            self._flush()

    def _open(self, meta_file: Path, sidecar) -> None:
        info = {**sidecar.extra, "metadata": sidecar.metadata}
        ok = all(type(info.get(k)) is int for k in ("len", "max_size")) and info["len"] >= 0
        if not ok:
            raise DatasetError(
                f"MemmapDataset: {str(meta_file)!r} must hold ints 'len' <= 'max_size' and a "
                f"'metadata' dict; it holds {info!r}"
            )
        if info["len"] > info["max_size"]:
            raise DatasetError(
                f"MemmapDataset: {str(meta_file)!r} claims {info['len']} rows, more than its "
                f"capacity of {info['max_size']} rows"
            )
        self._len = info["len"]
        self.max_size = info["max_size"]
        marker = {"complete": True} if sidecar.complete else {}
        self.metadata = {**info["metadata"], **marker, **self.metadata}
        data_dir = self.path / _DATA
        try:
            self._data = load_memmap(data_dir) if data_dir.exists() else None
        except DatasetError as err:
            if self._len:
                raise DatasetError(
                    f"MemmapDataset: {str(meta_file)!r} counts {self._len} rows but the data is "
                    f"unusable: {err}"
                ) from err
            # Killed inside the first extend: nothing was committed, so nothing is lost;
            # the next extend writes the data folder again.
            self._data = None
        if self._data is None and self._len:
            raise DatasetError(
                f"MemmapDataset: {str(meta_file)!r} counts {self._len} rows but "
                f"{str(data_dir)!r} is missing; delete the folder to rebuild it"
            )
        if self._data is not None and self._data.shape[0] != self.max_size:
            raise DatasetError(
                f"MemmapDataset: {str(meta_file)!r} says max_size={self.max_size} but "
                f"{str(data_dir)!r} holds {self._data.shape[0]} rows"
            )

    @classmethod
    def open(cls, path: str | os.PathLike) -> MemmapDataset:
        """Open an existing dataset folder; raise if there is none."""
        p = Path(path)
        if not (p / _META).exists() and not (p / "meta.json").exists():
            raise FileNotFoundError(
                f"MemmapDataset.open: no dataset at {str(p)!r} (expected {_META} or a "
                "tensordict memmap folder)"
            )
        return cls(p)

    def __len__(self) -> int:
        return self._len

    @property
    def data(self) -> TensorDictBase:
        """The valid rows, memory-mapped (no copy)."""
        if self._data is None:
            raise RuntimeError(f"MemmapDataset at {str(self.path)!r} is empty: extend it first")
        return self._data[: self._len]

    def _check_writable(self, what: str) -> None:
        if self._read_only:
            raise DatasetError(
                f"MemmapDataset: {what} on {str(self.path)!r}, a read-only dataset folder (its "
                "data at the root, as pair and trajectory datasets keep it); rebuild it with "
                "the function that wrote it"
            )

    def flush(self) -> None:
        """Write the row count, :attr:`metadata` and the marker (atomically) to ``dataset.json``."""
        self._check_writable("flush()")
        complete = self.metadata.get("complete", self._len == self.max_size)
        write_sidecar(
            self.path,
            complete=bool(complete),
            metadata=self.metadata,
            len=self._len,
            max_size=self.max_size,
        )

    _flush = flush  # the name older callers used

    def truncate(self, n_rows: int) -> None:
        """Keep the first ``n_rows`` rows (the later ones become free space) and flush.

        Dropping rows drops the completeness marker too: the dataset is then complete only
        when full again (a reopened complete dataset stayed marked complete, so a collector
        served the truncated rows as the whole dataset).

        Example:
            >>> import tempfile, torch
            >>> from tensordict import TensorDict
            >>> ds = MemmapDataset(tempfile.mkdtemp(), max_size=10)
            >>> ds.extend(TensorDict({"x": torch.arange(6)}, [6]))
            >>> ds.truncate(4)
            >>> ds.data["x"].tolist()
            [0, 1, 2, 3]
        """
        self._check_writable("truncate()")
        if type(n_rows) is not int or not 0 <= n_rows <= self._len:
            raise ValueError(
                f"MemmapDataset.truncate: n_rows must be an int in [0, {self._len}], got {n_rows!r}"
            )
        if n_rows < self._len:
            self.metadata.pop("complete", None)
        self._len = n_rows
        self.flush()

    def extend(self, rows: TensorDictBase) -> None:
        """Append rows (a TensorDict with one batch dimension) and flush the row count.

        Zero rows are a no-op (checked against the schema once there is one).

        Raises:
            ValueError: if the rows do not match the dataset's keys, shapes or dtypes, or
                if they would exceed ``max_size``.
        """
        self._check_writable("extend()")
        if not isinstance(rows, TensorDictBase) or rows.batch_dims != 1:
            # a batched env's rollout is [B, T]: flattening it is the caller's choice (it
            # decides the row order), so it is named rather than done here
            hint = (
                "; a batched env's rollout [B, T] goes in as rows.reshape(-1)"
                if isinstance(rows, TensorDictBase) and rows.batch_dims > 1
                else ""
            )
            raise ValueError(
                "MemmapDataset.extend: expected a TensorDict with exactly one batch "
                f"dimension, got {type(rows).__name__} with batch size "
                f"{getattr(rows, 'batch_size', None)}{hint}"
            )
        n = rows.shape[0]
        if n == 0:
            # nothing to write (e.g. a filtered collection that kept no frame); an empty first
            # extend fixes no schema: the first rows do
            if self._data is not None:
                self._check_schema(rows)
            return
        if self._len + n > self.max_size:
            raise ValueError(
                f"MemmapDataset.extend: {n} rows would exceed max_size={self.max_size} "
                f"(already {self._len})"
            )
        rows = rows.cpu()
        if self._data is None:
            if (self.path / _DATA).exists():
                if not holds_only_memmap_remains(self.path):
                    raise ValueError(
                        f"MemmapDataset: {str(self.path)!r} holds files that are not a dataset "
                        f"of ours (its '{_DATA}/' folder or others beside it); point the path "
                        "elsewhere or empty the folder"
                    )
                shutil.rmtree(self.path / _DATA)  # the remains of a first write that was killed
            self._data = rows[:1].expand(self.max_size).memmap_like(prefix=self.path / _DATA)
        else:
            self._check_schema(rows)
        self._data[self._len : self._len + n] = rows
        self._len += n
        self.flush()

    def _check_schema(self, rows: TensorDictBase) -> None:
        assert self._data is not None
        want = set(self._data.keys(True, True))
        got = set(rows.keys(True, True))
        if want != got:
            raise ValueError(
                f"MemmapDataset.extend: keys differ from the dataset's: missing "
                f"{sorted(map(str, want - got))}, unexpected {sorted(map(str, got - want))}"
            )
        for key in want:
            a, b = self._data.get(key), rows.get(key)
            if a.shape[1:] != b.shape[1:] or a.dtype != b.dtype:
                raise ValueError(
                    f"MemmapDataset.extend: key {key!r} expected per-row shape "
                    f"{tuple(a.shape[1:])} and dtype {a.dtype}, got {tuple(b.shape[1:])} "
                    f"and {b.dtype}"
                )

    def as_replay_buffer(
        self,
        batch_size: int,
        *,
        shuffle: bool = True,
        without_replacement: bool = True,
        transform=None,
        prefetch: int | None = None,
    ):
        """A ``TensorDictReplayBuffer`` reading the valid rows in place.

        Args:
            batch_size: rows per ``sample()``.
            shuffle: sample randomly; False reads rows in order (with ``without_replacement``).
            without_replacement: one epoch visits every row once (``SamplerWithoutReplacement``);
                False samples with replacement (``RandomSampler``).
            transform: a TorchRL transform applied on ``sample`` (e.g. an ``EncoderTransform``).
            prefetch: number of batches prefetched in a background thread.
        """
        from torchrl.data import TensorDictReplayBuffer, TensorStorage
        from torchrl.data.replay_buffers import RandomSampler, SamplerWithoutReplacement

        # torchrl does not check it: 0 divides by zero at sample(), -1 samples len - 1 rows
        batch_size = check_int("batch_size", batch_size, 1, owner="MemmapDataset.as_replay_buffer")
        sampler = (
            SamplerWithoutReplacement(shuffle=shuffle) if without_replacement else RandomSampler()
        )
        return TensorDictReplayBuffer(
            storage=TensorStorage(self.data),
            sampler=sampler,
            batch_size=batch_size,
            transform=transform,
            prefetch=prefetch,
        )


def window_indices(
    lengths: torch.Tensor,
    batch_size: int,
    num_intermediate: int,
    endpoint_window: int = 5,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """Sample start / goal / intermediate frame indices for the linearised loss.

    Follows write-up 000's Algorithm 1: a trajectory is drawn uniformly; the start frame
    ``t_i`` lies within ``endpoint_window`` frames of its beginning, the goal ``t_g`` within
    ``endpoint_window`` of its end, and ``num_intermediate`` frames ``t_n`` strictly between
    them (drawn with replacement), with progress ``c_n = (t_n - t_i) / (t_g - t_i)``.

    Args:
        lengths: number of valid frames per trajectory, shape ``[n]``; each must be >= 3.
        batch_size: number of windows B.
        num_intermediate: frames N per window.
        endpoint_window: how far (in frames) the endpoints may lie from the ends.
        generator: a seeded ``torch.Generator`` for reproducible draws.

    Returns:
        ``trajectory`` [B], ``start`` [B], ``goal`` [B], ``intermediate`` [B, N] (frame
        indices) and ``progress`` [B, N] (float32 in (0, 1)).
    """
    lengths = torch.as_tensor(lengths, dtype=torch.long)
    if lengths.ndim != 1 or lengths.numel() == 0:
        raise ValueError(f"window_indices: lengths must be a non-empty 1-D tensor, got {lengths}")
    if int(lengths.min()) < 3:
        raise ValueError(
            "window_indices: every trajectory needs >= 3 valid frames (start, one frame "
            f"between, goal); the shortest has {int(lengths.min())}"
        )
    batch_size = check_int("batch_size", batch_size, 1, owner="window_indices")
    num_intermediate = check_int("num_intermediate", num_intermediate, 1, owner="window_indices")
    endpoint_window = check_int("endpoint_window", endpoint_window, 0, owner="window_indices")
    traj = torch.randint(len(lengths), (batch_size,), generator=generator)
    last = lengths[traj] - 1
    # Keep the endpoints at least two frames apart so a frame lies strictly between them.
    max_start = torch.clamp(torch.minimum(torch.full_like(last, endpoint_window), last - 2), 0)
    start = (torch.rand(batch_size, generator=generator) * (max_start + 1)).long()
    lo_goal = torch.maximum(last - endpoint_window, start + 2)
    goal = lo_goal + (torch.rand(batch_size, generator=generator) * (last - lo_goal + 1)).long()
    span = goal - start - 1  # number of frames strictly between
    u = torch.rand(batch_size, num_intermediate, generator=generator)
    inter = start[:, None] + 1 + (u * span[:, None]).long()
    progress = (inter - start[:, None]).float() / (goal - start)[:, None].float()
    return {
        "trajectory": traj,
        "start": start,
        "goal": goal,
        "intermediate": inter,
        "progress": progress,
    }


class TrajectoryWindowSampler:
    """Draw linearised-VAE training windows from a padded trajectory TensorDict.

    The trajectories are a TensorDict (batch ``[n]`` or ``[n, T]``, e.g. from
    ``collect_expert_trajectories``) whose frame entry has shape ``[n, T, ...]`` and whose
    boolean ``mask`` ``[n, T]`` marks the valid frames of each trajectory (a prefix). Frames are gathered by advanced indexing, so a
    memory-mapped dataset only reads the frames it returns.

    Args:
        trajectories: a TensorDict as above, or a folder readable by :class:`MemmapDataset`.
        frame_key: the key of the frames (``"observation"`` for states, ``"pixels"``).
        num_intermediate: frames N between start and goal.
        endpoint_window: endpoints lie within this many frames of the trajectory's ends.
        mask_key: key of the validity mask ``[n, T]``.
        seed: seed of the sampler's generator.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> traj = TensorDict({"observation": torch.randn(4, 30, 8),
        ...                    "mask": torch.ones(4, 30, dtype=torch.bool)}, [4, 30])
        >>> batch = TrajectoryWindowSampler(traj, num_intermediate=6).sample(16)
        >>> batch["intermediate"].shape, batch["progress"].shape
        (torch.Size([16, 6, 8]), torch.Size([16, 6]))
    """

    def __init__(
        self,
        trajectories: TensorDictBase | str | os.PathLike,
        frame_key: str = "observation",
        num_intermediate: int = 8,
        endpoint_window: int = 5,
        mask_key: str = "mask",
        seed: int = 0,
    ) -> None:
        if not isinstance(trajectories, TensorDictBase):
            trajectories = MemmapDataset.open(trajectories).data
        for key in (frame_key, mask_key):
            if key not in trajectories.keys():
                raise KeyError(
                    f"TrajectoryWindowSampler: key {key!r} missing; trajectories have "
                    f"{sorted(trajectories.keys())}"
                )
        mask = trajectories.get(mask_key).bool()
        frames = trajectories.get(frame_key)
        if mask.ndim != 2 or frames.shape[:2] != mask.shape:
            raise ValueError(
                f"TrajectoryWindowSampler: {mask_key!r} must have shape [n, T] and "
                f"{frame_key!r} shape [n, T, ...]; got {tuple(mask.shape)} and "
                f"{tuple(frames.shape)}"
            )
        self.lengths = mask.sum(-1)
        valid_prefix = torch.arange(mask.shape[1])[None] < self.lengths[:, None]
        if not torch.equal(mask, valid_prefix):
            raise ValueError(
                f"TrajectoryWindowSampler: {mask_key!r} must mark a prefix of valid frames "
                "in every trajectory"
            )
        owner = "TrajectoryWindowSampler"
        self.frames = frames
        self.frame_key = frame_key
        self.num_intermediate = check_int("num_intermediate", num_intermediate, 1, owner=owner)
        self.endpoint_window = check_int("endpoint_window", endpoint_window, 0, owner=owner)
        self.generator = torch.Generator().manual_seed(seed)
        # Fail now, not at the first sample, on too-short trajectories.
        window_indices(
            self.lengths,
            1,
            self.num_intermediate,
            self.endpoint_window,
            torch.Generator().manual_seed(0),
        )

    def sample(self, batch_size: int) -> TensorDict:
        """Return a TensorDict ``[B]`` with ``start``, ``goal``, ``intermediate`` [B, N, ...],
        ``progress`` [B, N] and the frame indices under ``frame_index``."""
        idx = window_indices(
            self.lengths, batch_size, self.num_intermediate, self.endpoint_window, self.generator
        )
        traj = idx["trajectory"]
        frames = self.frames
        out = TensorDict(
            {
                "start": frames[traj, idx["start"]],
                "goal": frames[traj, idx["goal"]],
                "intermediate": frames[traj[:, None], idx["intermediate"]],
                "progress": idx["progress"],
                "frame_index": TensorDict(idx, [batch_size]),
            },
            [batch_size],
        )
        return out
