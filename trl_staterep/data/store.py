"""Everything that touches a dataset folder: checked reads, atomic writes, one open-or-build.

Every dataset on disk is a tensordict memmap folder (``TensorDict.memmap_``: one ``meta.json``
with the shapes and dtypes, one ``<key>.memmap`` file per entry) plus a JSON sidecar of ours
that carries ``"complete"``, the one completeness marker (``dataset.json`` of a
:class:`~trl_staterep.data.MemmapDataset`, ``box_stacking.json`` of a pair dataset, and
``trl_staterep_dataset.json`` of a trajectory dataset, written as its folder is renamed into
place). :func:`dataset_status` reads it; :func:`open_or_build` is the one "open it if
complete, else resume or build it" used by every collector.

Reads never write: :func:`load_memmap` checks every file's size against ``meta.json``
before mapping it (``torch.from_file`` would otherwise silently grow a truncated file back
with zeros), and a sidecar that is empty or not JSON is a :class:`DatasetError` naming the
file, not a raw ``JSONDecodeError``. Every sidecar write is atomic (temporary file, fsync,
``os.replace``), so a kill leaves the previous version or the new one.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from tensordict import TensorDict

__all__ = [
    "DatasetError",
    "check_params",
    "dataset_status",
    "load_memmap",
    "open_or_build",
    "read_json",
    "write_json_atomic",
]

#: Sidecars that mark a folder as one of our datasets, with where they keep ``complete``.
SIDECARS = ("dataset.json", "box_stacking.json", "trl_staterep_dataset.json")
_TD_META = "meta.json"

T = TypeVar("T")


class DatasetError(ValueError):
    """A dataset folder that is corrupt or half-made (the message names the file)."""


def write_json_atomic(path: str | os.PathLike, payload: Any) -> None:
    """Write ``payload`` as indented, key-sorted JSON so that a kill leaves old or new, never half.

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "x.json"
        >>> write_json_atomic(p, {"b": 1, "a": 2})
        >>> read_json(p)
        {'a': 2, 'b': 1}
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(json.dumps(payload, indent=2, sort_keys=True))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: str | os.PathLike, owner: str = "dataset") -> Any:
    """The JSON in ``path``; an empty or unparsable file is a :class:`DatasetError` naming it.

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "meta.json"
        >>> _ = p.write_text("")
        >>> read_json(p)
        Traceback (most recent call last):
        ...
        trl_staterep.data.store.DatasetError: dataset: ... is empty or not JSON (...); the write that made it was interrupted: delete the folder to rebuild it
    """
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(
            f"{owner}: {str(path)!r} is empty or not JSON ({err}); the write that made it was "
            "interrupted: delete the folder to rebuild it"
        ) from err


def _expected_files(folder: Path) -> list[tuple[Path, int]]:
    """``(file, size in bytes)`` of every memmap a tensordict ``meta.json`` folder promises."""
    meta = read_json(folder / _TD_META, owner="tensordict memmap")
    if not isinstance(meta, dict):
        raise DatasetError(f"{str(folder / _TD_META)!r} is not a tensordict memmap description")
    out = []
    for key, entry in meta.items():
        if not isinstance(entry, dict):
            continue
        if "shape" in entry and "dtype" in entry:
            dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."), None)
            if not isinstance(dtype, torch.dtype):
                raise DatasetError(
                    f"{str(folder / _TD_META)!r}: entry {key!r} has unknown dtype {entry['dtype']!r}"
                )
            numel = math.prod(int(s) for s in entry["shape"])
            itemsize = torch.empty((), dtype=dtype).element_size()
            out.append((folder / f"{key}.memmap", numel * itemsize))
        elif (folder / key / _TD_META).exists() or (folder / key).is_dir():
            out.extend(_expected_files(folder / key))  # a nested TensorDict
    return out


def load_memmap(path: str | os.PathLike) -> TensorDict:
    """``TensorDict.load_memmap(path)`` after checking that every file has the size it should.

    Never writes: a truncated, missing or oversized ``.memmap`` file, or a missing or
    unreadable ``meta.json``, is a :class:`DatasetError` naming the file.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = TensorDict({"x": torch.arange(4)}, [4]).memmap_(d)
        >>> load_memmap(d)["x"].tolist()
        [0, 1, 2, 3]
    """
    path = Path(path)
    if not (path / _TD_META).is_file():
        raise DatasetError(
            f"dataset: {str(path / _TD_META)!r} is missing (the data was never written to the "
            "end); delete the folder to rebuild it"
        )
    for file, size in _expected_files(path):
        if not file.is_file():
            raise DatasetError(f"dataset: {str(file)!r} is missing ({size} bytes expected)")
        found = file.stat().st_size
        if found != size:
            raise DatasetError(
                f"dataset: {str(file)!r} holds {found} bytes, its meta.json says {size} "
                "(a truncated or foreign file); delete the folder to rebuild it"
            )
    return TensorDict.load_memmap(path)


def check_params(path: str | os.PathLike, found: Mapping[str, Any], wanted: Mapping[str, Any]):
    """Raise if a dataset on disk was generated with other parameters than ``wanted``.

    Example:
        >>> check_params("d", {"seed": 0, "n": 4}, {"seed": 0})
        >>> check_params("d", {"seed": 0}, {"seed": 1})
        Traceback (most recent call last):
        ...
        ValueError: The dataset at 'd' was generated with other parameters (seed: on disk 0, asked for 1). Point the path elsewhere (the default path names these parameters) or delete it.
    """
    diff = {k: (found.get(k), v) for k, v in wanted.items() if found.get(k) != v}
    if diff:
        fields = "; ".join(f"{k}: on disk {a!r}, asked for {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"The dataset at {str(path)!r} was generated with other parameters ({fields}). "
            "Point the path elsewhere (the default path names these parameters) or delete it."
        )


def dataset_status(path: str | os.PathLike) -> tuple[str, dict[str, Any]]:
    """``(status, params)`` of a dataset folder, reading its sidecar and nothing else.

    ``status`` is ``"missing"`` (no folder, or a folder with none of our files),
    ``"complete"``, ``"partial"`` (a collection to resume or rebuild) or ``"corrupt"`` (a
    sidecar that is not readable JSON, e.g. from a kill in a non-atomic write of older
    code). ``params`` are the generation parameters the sidecar records (``{}`` if none).

    Example:
        >>> import tempfile
        >>> dataset_status(tempfile.mkdtemp())
        ('missing', {})
    """
    p = Path(path)
    for name in SIDECARS:
        file = p / name
        if not file.exists():
            continue
        try:
            info = read_json(file)
        except DatasetError:
            return "corrupt", {}
        if not isinstance(info, dict):
            return "corrupt", {}
        if name == "dataset.json":
            params = info.get("metadata", {})
            params = params if isinstance(params, dict) else {}
            complete = bool(params.get("complete")) or (
                "complete" not in params and info.get("len") == info.get("max_size")
            )
        elif name == "box_stacking.json":
            params, complete = info, bool(info.get("complete"))
        else:  # written just before the atomic rename into place
            params, complete = info, bool(info.get("complete", True))
        return ("complete" if complete else "partial"), params
    if (p / _TD_META).exists():
        return "complete", {}  # a plain tensordict memmap folder (made elsewhere)
    if p.is_dir() and (p / "data").exists():
        return "partial", {}  # a kill before the first sidecar write
    return "missing", {}


def fresh_tmp(path: Path) -> Path:
    """A new temporary folder beside ``path`` (older ones of killed attempts removed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for old in path.parent.glob(f".{path.name}.tmp-*"):
        shutil.rmtree(old, ignore_errors=True)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def open_or_build(
    path: str | os.PathLike,
    params: Mapping[str, Any],
    *,
    build: Callable[[Path], Any],
    load: Callable[[Path], T],
    resumable: bool = False,
    found_params: Callable[[Path, dict[str, Any]], Mapping[str, Any]] | None = None,
    owner: str = "dataset",
) -> T:
    """The one open-or-build of every dataset: open it if complete, else resume or build it.

    - complete at ``path``: its recorded parameters are checked against ``params`` (a
      mismatch is an error), then ``load(path)`` (damaged files are a :class:`DatasetError`);
    - partial and ``resumable``: ``build(path)`` continues the collection in place (the
      builder reads how far it got); if what it finds is unusable, as below;
    - partial and not resumable, or with an unreadable sidecar: a message, the folder is
      removed, and it is built again;
    - missing: ``build`` writes it in place (``resumable``), or into a temporary folder that
      is renamed to ``path`` once complete (so ``path`` never holds half a dataset).

    Args:
        path: the dataset folder.
        params: generation parameters the dataset must have been made with.
        build: writes the dataset into the folder it is given.
        load: opens a complete dataset.
        resumable: the builder continues a partial dataset in place.
        found_params: ``(path, sidecar params) -> params`` for datasets whose sidecar does
            not record them (made elsewhere); default: the sidecar's.
        owner: name used in messages.

    Returns:
        What ``load`` returns.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp()) / "ds"
        >>> def build(p):
        ...     TensorDict({"x": torch.arange(3)}, [3]).memmap_(p)
        ...     write_json_atomic(p / "trl_staterep_dataset.json", {"n": 3})
        >>> open_or_build(d, {"n": 3}, build=build, load=load_memmap)["x"].tolist()
        [0, 1, 2]
        >>> open_or_build(d, {"n": 4}, build=build, load=load_memmap)
        Traceback (most recent call last):
        ...
        ValueError: The dataset at ... was generated with other parameters (n: on disk 3, asked for 4). ...
    """
    path = Path(path)
    status, found = dataset_status(path)
    if status in ("complete", "partial") and (found or found_params is not None):
        check_params(path, found_params(path, found) if found_params else found, params)
    if status == "complete":
        # A complete dataset whose files are damaged is an error, never silently replaced:
        # it may hold hours of collection, and the message names the damaged file.
        return load(path)
    if status == "partial" and resumable:
        try:
            build(path)
            return load(path)
        except DatasetError as err:
            status = "corrupt"
            _say(f"{owner}: {err}")
    if status in ("partial", "corrupt"):
        _say(
            f"{owner}: the dataset at {str(path)!r} is {'half-made' if status == 'partial' else 'corrupt'} "
            "(a generation was interrupted); removing it and generating it again"
        )
        shutil.rmtree(path)
    if status == "missing" and path.is_dir() and any(path.iterdir()):
        raise ValueError(
            f"{owner}: {str(path)!r} is not empty and holds no dataset; point the path "
            "elsewhere or empty the folder"
        )
    if resumable:
        build(path)
        return load(path)
    tmp = fresh_tmp(path)
    build(tmp)
    if path.is_dir():
        path.rmdir()  # an empty folder made for the dataset
    os.replace(tmp, path)
    return load(path)
