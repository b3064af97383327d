"""Everything that touches a dataset folder: checked reads, atomic writes, one open-or-build.

Every dataset on disk (frames, PPO frames of a :class:`~trl_staterep.data.FrameSink`, expert
trajectories, box-stacking pairs) is a tensordict memmap folder (``TensorDict.memmap_``: one
``meta.json`` with the shapes and dtypes, one ``<key>.memmap`` file per entry) plus one
sidecar of ours, ``dataset.json``, in one format that only this module writes
(:func:`write_sidecar`) and reads (:func:`read_sidecar`)::

    {"format": "trl_staterep.dataset", "version": 1,
     "complete": true,            # the one completeness marker
     "metadata": {"kind": "frames", ...},   # generation parameters and facts
     "len": 100, "max_size": 100}           # append-only datasets only (MemmapDataset)

:func:`dataset_status` reads it; :func:`open_or_build` is the one "open it if complete, else
resume or build it" used by every collector. Folders written before this format (a
``dataset.json`` without ``"format"``, ``box_stacking.json``, ``trl_staterep_dataset.json``
with an ``.incomplete`` file while collecting) are read as they are: opening never writes.
``python -m trl_staterep.data.upgrade PATH...`` rewrites such a folder's sidecar into the
current format (:func:`upgrade_sidecar`).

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import torch
from tensordict import TensorDict

__all__ = [
    "SIDECAR",
    "DatasetError",
    "Sidecar",
    "check_params",
    "dataset_status",
    "load_memmap",
    "open_or_build",
    "read_json",
    "read_sidecar",
    "upgrade_sidecar",
    "write_json_atomic",
    "write_sidecar",
]

#: The one sidecar of every dataset folder.
SIDECAR = "dataset.json"
FORMAT = "trl_staterep.dataset"
VERSION = 1
#: Sidecar names of older code, read (never written): pair and trajectory datasets.
LEGACY_SIDECARS = ("box_stacking.json", "trl_staterep_dataset.json")
#: Beside a legacy trajectory dataset while it was being collected.
LEGACY_INCOMPLETE = ".incomplete"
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
    unreadable ``meta.json``, is a :class:`DatasetError` naming the file. An entry of zero
    elements has no file (tensordict writes none), and needs none.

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
        if size == 0 and not file.exists():
            continue  # tensordict writes no file for an empty entry (e.g. [N, 0, 3])
        if not file.is_file():
            raise DatasetError(f"dataset: {str(file)!r} is missing ({size} bytes expected)")
        found = file.stat().st_size
        if found != size:
            raise DatasetError(
                f"dataset: {str(file)!r} holds {found} bytes, its meta.json says {size} "
                "(a truncated or foreign file); delete the folder to rebuild it"
            )
    return TensorDict.load_memmap(path)


def _as_json(value: Any) -> Any:
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError):
        return value  # not JSON (never stored so): compared as it is


def check_params(path: str | os.PathLike, found: Mapping[str, Any], wanted: Mapping[str, Any]):
    """Raise if a dataset on disk was generated with other parameters than ``wanted``.

    Example:
        >>> check_params("d", {"seed": 0, "n": 4}, {"seed": 0})
        >>> check_params("d", {"seed": 0}, {"seed": 1})
        Traceback (most recent call last):
        ...
        ValueError: The dataset at 'd' was generated with other parameters (seed: on disk 0, asked for 1). Point the path elsewhere (the default path names these parameters) or delete it.
    """
    # As the sidecar's JSON holds them: a tuple asked for is the list on disk.
    diff = {k: (found.get(k), v) for k, v in wanted.items() if found.get(k) != _as_json(v)}
    if diff:
        fields = "; ".join(f"{k}: on disk {a!r}, asked for {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"The dataset at {str(path)!r} was generated with other parameters ({fields}). "
            "Point the path elsewhere (the default path names these parameters) or delete it."
        )


@dataclass
class Sidecar:
    """What a dataset folder's sidecar says (see the module docstring for the file).

    Attributes:
        complete: the completeness marker.
        metadata: generation parameters and facts (``kind`` among them).
        extra: the format's other entries (``len`` and ``max_size`` of an append-only
            dataset).
        legacy: the file name of an older format it was read from, ``None`` if current.
    """

    complete: bool
    metadata: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    legacy: str | None = None


def write_sidecar(
    folder: str | os.PathLike, *, complete: bool, metadata: Mapping[str, Any], **extra: Any
) -> None:
    """Write ``folder/dataset.json`` (atomically) in the one sidecar format.

    Args:
        folder: the dataset folder.
        complete: whether the dataset is complete.
        metadata: JSON-serialisable generation parameters and facts (``complete`` is not
            one of them: it is the marker).
        **extra: the format's other entries (``len``, ``max_size``).

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> write_sidecar(d, complete=False, metadata={"kind": "frames"}, len=0, max_size=4)
        >>> s = read_sidecar(d)
        >>> s.complete, s.metadata, s.extra
        (False, {'kind': 'frames'}, {'len': 0, 'max_size': 4})
    """
    bad = {"format", "version", "complete", "metadata"} & set(extra)
    if bad:
        raise ValueError(f"write_sidecar: {sorted(bad)} are the format's own keys, not extras")
    meta = {k: v for k, v in metadata.items() if k != "complete"}
    payload = {"format": FORMAT, "version": VERSION, "complete": bool(complete)}
    write_json_atomic(Path(folder) / SIDECAR, {**payload, "metadata": meta, **extra})


def _as_dict(info: Any, file: Path) -> dict[str, Any]:
    if not isinstance(info, dict):
        raise DatasetError(f"dataset: {str(file)!r} holds {info!r}, not a JSON object")
    return info


def read_sidecar(folder: str | os.PathLike) -> Sidecar | None:
    """The sidecar of ``folder``, in the current format or an older one; ``None`` if none.

    Never writes. Older formats: a ``dataset.json`` without ``"format"`` (complete if its
    ``metadata.complete`` says so, or, without it, if ``len == max_size``), a pair dataset's
    ``box_stacking.json`` (``complete`` among its entries) and a trajectory dataset's
    ``trl_staterep_dataset.json`` (written once complete; an ``.incomplete`` file beside it,
    or beside a ``meta.json`` with no sidecar, marks a collection that did not finish).

    Raises:
        DatasetError: a sidecar that is empty, not JSON, or of an unknown format or version
            (naming the file).

    Example:
        >>> import tempfile
        >>> read_sidecar(tempfile.mkdtemp()) is None
        True
    """
    p = Path(folder)
    file = p / SIDECAR
    if file.exists():
        info = _as_dict(read_json(file), file)
        if "format" not in info:  # MemmapDataset before the one format
            meta = info.get("metadata", {})
            meta = dict(meta) if isinstance(meta, dict) else {}
            flag = meta.pop("complete", None)
            complete = bool(flag) if flag is not None else info.get("len") == info.get("max_size")
            extra = {k: v for k, v in info.items() if k != "metadata"}
            return Sidecar(complete, meta, extra, legacy=SIDECAR)
        if info["format"] != FORMAT or info.get("version") != VERSION:
            raise DatasetError(
                f"dataset: {str(file)!r} is format {info['format']!r} version "
                f"{info.get('version')!r}; this code reads {FORMAT!r} version {VERSION}"
            )
        meta = info.get("metadata", {})
        if not isinstance(meta, dict) or not isinstance(info.get("complete"), bool):
            raise DatasetError(
                f"dataset: {str(file)!r} must hold a bool 'complete' and a 'metadata' object"
            )
        extra = {
            k: v for k, v in info.items() if k not in ("format", "version", "complete", "metadata")
        }
        return Sidecar(info["complete"], dict(meta), extra)
    killed = (p / LEGACY_INCOMPLETE).exists()
    for name in LEGACY_SIDECARS:
        file = p / name
        if file.exists():
            info = dict(_as_dict(read_json(file), file))
            flag = info.pop("complete", None)
            if name == "box_stacking.json":
                info.pop("format", None), info.pop("version", None)
                info["kind"] = "box_stacking_pairs"
            complete = (bool(flag) if flag is not None else True) and not killed
            return Sidecar(complete, info, legacy=name)
    if killed:
        return Sidecar(False, legacy=LEGACY_INCOMPLETE)
    return None


def dataset_status(path: str | os.PathLike) -> tuple[str, dict[str, Any]]:
    """``(status, params)`` of a dataset folder, reading its sidecar and nothing else.

    ``status`` is ``"missing"`` (no folder, or a folder with none of our files),
    ``"complete"``, ``"partial"`` (a collection to resume or rebuild) or ``"corrupt"`` (a
    sidecar that is not readable, e.g. from a kill in a non-atomic write of older code).
    ``params`` are the generation parameters the sidecar records (``{}`` if none).

    Example:
        >>> import tempfile
        >>> dataset_status(tempfile.mkdtemp())
        ('missing', {})
    """
    p = Path(path)
    try:
        sidecar = read_sidecar(p)
    except DatasetError:
        return "corrupt", {}
    if sidecar is not None:
        return ("complete" if sidecar.complete else "partial"), sidecar.metadata
    if (p / _TD_META).exists():
        return "complete", {}  # a plain tensordict memmap folder (made elsewhere)
    if p.is_dir() and (p / "data").exists() and holds_only_memmap_remains(p):
        return "partial", {}  # a kill before the first sidecar write
    return "missing", {}


# What a dataset folder of ours holds at its top level, whatever stage a kill stopped it in.
_OUR_TOP_LEVEL = frozenset({"data", SIDECAR, *LEGACY_SIDECARS, LEGACY_INCOMPLETE})


def holds_only_memmap_remains(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds nothing but a memmap written by us: a ``data/`` folder of
    tensordict memmap files (``*.memmap``, ``meta.json``) and our sidecar names.

    A folder without a sidecar is treated as a half-made dataset (and removed to be made
    again) only when this holds; a user's folder that merely has a ``data/`` subfolder is not
    ours to delete.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> (d / "data").mkdir()
        >>> _ = (d / "data" / "pixels.memmap").write_bytes(b"")
        >>> holds_only_memmap_remains(d)
        True
        >>> _ = (d / "data" / "results.csv").write_text("mine")
        >>> holds_only_memmap_remains(d)
        False
    """
    p = Path(path)
    if not p.is_dir() or any(child.name not in _OUR_TOP_LEVEL for child in p.iterdir()):
        return False
    data = p / "data"
    if not data.exists():
        return True
    if not data.is_dir():
        return False
    return all(f.is_dir() or f.name == _TD_META or f.suffix == ".memmap" for f in data.rglob("*"))


def upgrade_sidecar(path: str | os.PathLike) -> bool:
    """Rewrite an older sidecar of ``path`` in the current format; ``True`` if it did.

    The data files are not touched. The older file is removed after the new one is in
    place (a kill in between leaves both; the new one is read first).

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> write_json_atomic(d / "trl_staterep_dataset.json", {"kind": "trajectories"})
        >>> upgrade_sidecar(d), read_sidecar(d).legacy, (d / "trl_staterep_dataset.json").exists()
        (True, None, False)
    """
    p = Path(path)
    sidecar = read_sidecar(p)
    if sidecar is None:
        raise DatasetError(f"upgrade_sidecar: {str(p)!r} holds no dataset sidecar")
    if sidecar.legacy is None:
        return False
    write_sidecar(p, complete=sidecar.complete, metadata=sidecar.metadata, **sidecar.extra)
    for name in (*LEGACY_SIDECARS, LEGACY_INCOMPLETE):
        if (p / name).exists():
            (p / name).unlink()
    return True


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
        ...     write_sidecar(p, complete=True, metadata={"n": 3})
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
