"""Weak-supervision pair datasets for box stacking (write-up 002: D_f, D_l, D_r, D_m).

Each row is a pair of observations with a flag saying whether one move happened between
them:

- ``action = 1`` (an *action pair*): ``state1`` uniform over the 12 states, ``state2`` the
  result of one legal move drawn uniformly from ``state1``'s legal moves;
- ``action = 0`` (a *no-action pair*): ``state2 == state1``; the two images differ only by
  nuisance (lighting, wall / table colours, box position noise and, for D_m, the view).

Variants fix the views: ``D_f`` both images from the front, ``D_l`` left, ``D_r`` right;
``D_m`` draws ``view1`` uniformly and ``view2`` uniformly among the two *other* views, for
action and no-action pairs alike, so no pair of D_m shares a view.

The write-up's size is 2500 pairs with 1598 action pairs, plus another 2500 as a holdout
set. Other sizes keep that proportion (``n_action_pairs = round(n_pairs * 1598 / 2500)``).
The holdout split uses an independent random stream (same ``seed``, different stream), so it
never repeats a training image.

Rows (TensorDict, batch ``[N]``):

=============  ========================  ===============================================
key            dtype / shape             meaning
=============  ========================  ===============================================
``image1``     uint8 ``[N, H, W, 3]``    first observation
``image2``     uint8 ``[N, H, W, 3]``    second observation
``action``     int64 ``[N]``             1 if one legal move happened, else 0
``state1``     int64 ``[N, 3]``          column heights behind ``image1``
``state2``     int64 ``[N, 3]``          column heights behind ``image2``
``view1``      int64 ``[N]``             view id of ``image1``: 0 front, 1 left, 2 right
``view2``      int64 ``[N]``             view id of ``image2``
``move``       int64 ``[N, 2]``          ``(from_col, to_col)`` of the move; -1 if none
=============  ========================  ===============================================

On disk a dataset is a tensordict memmap folder (``TensorDict.load_memmap`` opens it)
plus the one dataset sidecar, ``dataset.json``
(:func:`~trl_staterep.data.store.write_sidecar`: ``kind`` ``"box_stacking_pairs"``, the
generation parameters, the ``complete`` marker); pair datasets of older code, with
``box_stacking.json``, open as they are. Images are rendered chunk by chunk straight
into the preallocated memory-mapped files, so a dataset never sits in memory.

Command line::

    python -m trl_staterep.data.box_stacking --variant D_f --n-pairs 2500 --seed 0 \\
        --image-size 64 --out datasets/box_D_f [--holdout]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from trl_staterep.data.store import (
    LEGACY_SIDECARS,
    SIDECAR,
    DatasetError,
    load_memmap,
    open_or_build,
    read_sidecar,
    write_sidecar,
)
from trl_staterep.envs.box_render import VIEWS, BoxStackingRenderer, validate_image_size
from trl_staterep.envs.box_stacking import STATES, apply_move, legal_moves
from trl_staterep.validation import check_int

#: View ids used in ``view1`` / ``view2``.
VIEW_IDS: dict[str, int] = {name: i for i, name in enumerate(VIEWS)}
#: The views each variant draws from.
VARIANT_VIEWS: dict[str, tuple[int, ...]] = {
    "D_f": (0,),
    "D_l": (1,),
    "D_r": (2,),
    "D_m": (0, 1, 2),
}
VARIANTS: tuple[str, ...] = tuple(VARIANT_VIEWS)
SPLITS: tuple[str, ...] = ("train", "holdout")

#: The write-up's training set: 2500 pairs, of which 1598 are action pairs.
PAPER_N_PAIRS = 2500
PAPER_N_ACTION_PAIRS = 1598

__all__ = [
    "PAPER_N_ACTION_PAIRS",
    "PAPER_N_PAIRS",
    "VARIANTS",
    "VIEW_IDS",
    "box_stacking_dataset_info",
    "box_stacking_pairs",
    "default_n_action_pairs",
    "load_box_stacking_dataset",
    "main",
    "make_box_stacking_dataset",
    "make_box_stacking_holdout",
    "sample_pairs",
]

INFO_FILE = SIDECAR
#: The sidecar's ``metadata.kind`` of a pair dataset.
KIND = "box_stacking_pairs"

# The legal (from_col, to_col) moves of each state, in STATES order.
_LEGAL = [legal_moves(s) for s in STATES]


def default_n_action_pairs(n_pairs: int) -> int:
    """Number of action pairs in ``n_pairs`` at the write-up's proportion (1598 / 2500).

    Example:
        >>> default_n_action_pairs(2500), default_n_action_pairs(100)
        (1598, 64)
    """
    return int(round(n_pairs * PAPER_N_ACTION_PAIRS / PAPER_N_PAIRS))


def _validate(
    variant: Any, n_pairs: Any, n_action_pairs: Any, seed: Any, split: Any
) -> tuple[str, int, int, int, str]:
    if variant not in VARIANT_VIEWS:
        raise ValueError(f"variant must be one of {list(VARIANTS)}, got {variant!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
    n_pairs = check_int("n_pairs", n_pairs, 1)
    if n_action_pairs is None:
        n_action_pairs = default_n_action_pairs(n_pairs)
    n_action_pairs = check_int("n_action_pairs", n_action_pairs, 0)
    if n_action_pairs > n_pairs:
        raise ValueError(f"n_action_pairs must be <= n_pairs ({n_pairs}), got {n_action_pairs}")
    seed = check_int("seed", seed, 0)
    return variant, n_pairs, n_action_pairs, seed, split


def _streams(
    variant: str, seed: int, split: str
) -> tuple[np.random.Generator, np.random.Generator]:
    # One stream for which pairs exist, one for the images' nuisance: the pairs do not depend
    # on the image size or the chunking, and variant / split never share a stream.
    ss = np.random.SeedSequence([seed, VARIANTS.index(variant), SPLITS.index(split)])
    pairs, render = ss.spawn(2)
    return np.random.default_rng(pairs), np.random.default_rng(render)


def sample_pairs(
    variant: str, n_pairs: int, n_action_pairs: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Draw the pairs' states, moves and views (no images), shuffled.

    Args:
        variant: ``"D_f"``, ``"D_l"``, ``"D_r"`` or ``"D_m"``.
        n_pairs: number of pairs.
        n_action_pairs: how many of them are action pairs.
        rng: random source.

    Returns:
        int64 arrays ``action`` [N], ``state1``/``state2`` [N, 3], ``move`` [N, 2],
        ``view1``/``view2`` [N].

    Example:
        >>> p = sample_pairs("D_m", 10, 6, np.random.default_rng(0))
        >>> int(p["action"].sum()), bool((p["view1"] != p["view2"]).all())
        (6, True)
    """
    n = n_pairs
    action = np.zeros(n, np.int64)
    action[:n_action_pairs] = 1
    s1_idx = rng.integers(len(STATES), size=n)
    state1 = np.asarray([STATES[i] for i in s1_idx], np.int64).reshape(n, 3)
    state2 = state1.copy()
    move = np.full((n, 2), -1, np.int64)
    for k in range(n_action_pairs):
        moves = _LEGAL[s1_idx[k]]
        m = moves[int(rng.integers(len(moves)))]
        move[k] = m
        state2[k] = apply_move(STATES[s1_idx[k]], *m)
    views = VARIANT_VIEWS[variant]
    if len(views) == 1:
        view1 = np.full(n, views[0], np.int64)
        view2 = view1.copy()
    else:
        view1 = rng.integers(3, size=n).astype(np.int64)
        view2 = (view1 + 1 + rng.integers(2, size=n)) % 3
    order = rng.permutation(n)
    return {
        "action": action[order],
        "state1": state1[order],
        "state2": state2[order],
        "move": move[order],
        "view1": view1[order],
        "view2": view2[order].astype(np.int64),
    }


def _prepare_dir(path: Path, overwrite: bool) -> None:
    if path.exists():
        if not path.is_dir():
            raise ValueError(f"path must be a directory (or not exist yet), got file {str(path)!r}")
        if any(path.iterdir()):
            ours = any((path / n).exists() for n in (INFO_FILE, *LEGACY_SIDECARS, "meta.json"))
            if not overwrite:
                raise FileExistsError(
                    f"path {str(path)!r} is not empty; pass overwrite=True (--overwrite) to "
                    "replace a dataset there"
                )
            if not ours:
                raise ValueError(
                    f"path {str(path)!r} is not empty and holds no dataset; refusing to "
                    "delete it even with overwrite=True"
                )
            shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)


def _write_info(path: Path, info: dict) -> None:
    write_sidecar(path, complete=info["complete"], metadata=info)


def make_box_stacking_dataset(
    variant: str,
    n_pairs: int = PAPER_N_PAIRS,
    seed: int = 0,
    image_size: int = 64,
    n_action_pairs: int | None = None,
    path: str | os.PathLike | None = None,
    *,
    split: str = "train",
    chunk_size: int = 128,
    progress: bool = True,
    overwrite: bool = False,
    shadows: bool = False,
) -> TensorDict:
    """Render a weak-supervision pair dataset (see the module docstring for the rows).

    Args:
        variant: ``"D_f"`` (front), ``"D_l"`` (left), ``"D_r"`` (right) or ``"D_m"`` (the two
            images of every pair from different views).
        n_pairs: number of pairs (2500 in the write-up).
        seed: seed of the dataset; with ``split`` and ``variant`` it fixes every pair and
            every image.
        image_size: side of the square images (64 default; 128 or 256 like the write-up).
        n_action_pairs: number of action pairs; ``None`` keeps the write-up's proportion.
        path: directory to write the memmap dataset to; ``None`` returns it in memory.
        split: ``"train"`` or ``"holdout"`` (an independent stream for the same seed).
        chunk_size: pairs rendered between writes (bounds the memory in use).
        progress: show a tqdm progress bar.
        overwrite: replace an existing dataset at ``path``.
        shadows: render TinyRenderer shadows (slower).

    Returns:
        A TensorDict of batch ``[n_pairs]``; memory-mapped from ``path`` when given.

    Raises:
        ValueError: on an unknown variant or split, ``n_pairs < 1``,
            ``n_action_pairs`` outside ``[0, n_pairs]``, a bad seed or image size.
        FileExistsError: if ``path`` holds data and ``overwrite`` is False.

    Example:
        >>> td = make_box_stacking_dataset("D_m", n_pairs=8, image_size=16, progress=False)
        >>> td["image1"].shape, int(td["action"].sum())
        (torch.Size([8, 16, 16, 3]), 5)
    """
    variant, n_pairs, n_action_pairs, seed, split = _validate(
        variant, n_pairs, n_action_pairs, seed, split
    )
    image_size = validate_image_size(image_size)
    chunk_size = check_int("chunk_size", chunk_size, 1)
    pair_rng, render_rng = _streams(variant, seed, split)
    pairs = sample_pairs(variant, n_pairs, n_action_pairs, pair_rng)

    info = {
        "kind": KIND,
        "variant": variant,
        "split": split,
        "seed": seed,
        "image_size": image_size,
        "n_pairs": n_pairs,
        "n_action_pairs": n_action_pairs,
        "views": VIEW_IDS,
        "variant_views": {k: list(v) for k, v in VARIANT_VIEWS.items()},
        "shadows": bool(shadows),
        "complete": False,
    }
    image_shape = (image_size, image_size, 3)
    meta = {k: torch.from_numpy(v) for k, v in pairs.items()}
    if path is None:
        td = TensorDict(
            {
                "image1": torch.empty((n_pairs, *image_shape), dtype=torch.uint8),
                "image2": torch.empty((n_pairs, *image_shape), dtype=torch.uint8),
                **meta,
            },
            batch_size=[n_pairs],
        )
    else:
        path = Path(path)
        _prepare_dir(path, overwrite)
        _write_info(path, info)
        blank = torch.zeros(image_shape, dtype=torch.uint8).expand(n_pairs, *image_shape)
        # Expanded tensors take no memory; memmap_like preallocates the files at full size.
        td = TensorDict({"image1": blank, "image2": blank, **meta}, [n_pairs]).memmap_like(
            prefix=path
        )
        for key, value in meta.items():
            td.get(key).copy_(value)

    from tqdm.auto import tqdm

    renderer = BoxStackingRenderer(image_size, shadows=shadows)
    buf1 = np.empty((min(chunk_size, n_pairs), *image_shape), np.uint8)
    buf2 = np.empty_like(buf1)
    try:
        with tqdm(
            total=n_pairs, desc=f"BoxStacking {variant} {split}", unit="pair", disable=not progress
        ) as bar:
            for start in range(0, n_pairs, chunk_size):
                stop = min(start + chunk_size, n_pairs)
                for i in range(start, stop):
                    # image1 then image2 per pair: the stream does not depend on chunk_size.
                    buf1[i - start] = renderer.render(
                        pairs["state1"][i], int(pairs["view1"][i]), render_rng
                    )
                    buf2[i - start] = renderer.render(
                        pairs["state2"][i], int(pairs["view2"][i]), render_rng
                    )
                td.get("image1")[start:stop] = torch.from_numpy(buf1[: stop - start])
                td.get("image2")[start:stop] = torch.from_numpy(buf2[: stop - start])
                bar.update(stop - start)
    finally:
        renderer.close()

    if path is None:
        return td
    info["complete"] = True
    _write_info(path, info)
    del td
    return load_box_stacking_dataset(path)


def make_box_stacking_holdout(
    variant: str, n_pairs: int = PAPER_N_PAIRS, seed: int = 0, **kwargs: Any
) -> TensorDict:
    """The holdout set matching ``make_box_stacking_dataset(variant, n_pairs, seed, ...)``.

    Same arguments as :func:`make_box_stacking_dataset` (``split`` is set to ``"holdout"``).

    Example:
        >>> h = make_box_stacking_holdout("D_f", n_pairs=4, image_size=16, progress=False)
        >>> tuple(h["view1"].tolist())
        (0, 0, 0, 0)
    """
    if "split" in kwargs:
        raise ValueError("make_box_stacking_holdout: do not pass split (it is 'holdout')")
    return make_box_stacking_dataset(variant, n_pairs, seed, split="holdout", **kwargs)


def box_stacking_dataset_info(path: str | os.PathLike) -> dict[str, Any]:
    """The metadata written beside a dataset (variant, split, seed, image size, sizes...),
    with its ``complete`` marker; a pair dataset of older code (``box_stacking.json``) too.

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> _ = make_box_stacking_dataset("D_f", 2, image_size=16, path=d, progress=False,
        ...                               overwrite=True)
        >>> info = box_stacking_dataset_info(d)
        >>> info["kind"], info["variant"], info["complete"]
        ('box_stacking_pairs', 'D_f', True)
    """
    sidecar = read_sidecar(path)
    if sidecar is None:
        raise FileNotFoundError(
            f"no box stacking dataset at {str(path)!r} (expected {INFO_FILE} there)"
        )
    if sidecar.metadata.get("kind") != KIND:
        raise DatasetError(
            f"{str(Path(path) / INFO_FILE)!r} is not a box stacking dataset (kind "
            f"{sidecar.metadata.get('kind')!r}, expected {KIND!r})"
        )
    return {**sidecar.metadata, "complete": sidecar.complete}


def load_box_stacking_dataset(path: str | os.PathLike) -> TensorDict:
    """Open a dataset written by :func:`make_box_stacking_dataset` (memory-mapped, no copy).

    Raises:
        FileNotFoundError: if ``path`` holds no dataset.
        ValueError: if the dataset was not written to the end (an interrupted run).

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> _ = make_box_stacking_dataset("D_l", 6, image_size=16, path=d, progress=False,
        ...                               overwrite=True)
        >>> load_box_stacking_dataset(d)["state1"].shape
        torch.Size([6, 3])
    """
    info = box_stacking_dataset_info(path)
    if not info.get("complete", False):
        raise ValueError(
            f"dataset at {str(path)!r} is incomplete (its generation was interrupted); "
            "generate it again with overwrite=True"
        )
    td = load_memmap(path)
    if td.shape[0] != info["n_pairs"]:
        raise ValueError(
            f"dataset at {str(path)!r} has {td.shape[0]} rows, its metadata says {info['n_pairs']}"
        )
    return td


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

    :func:`make_box_stacking_dataset` through the one open-or-build
    (:func:`~trl_staterep.data.store.open_or_build`: temporary folder + rename), checking an
    existing dataset's variant, split, size, seed and image size; a half-made one (an
    interrupted direct generation) is rendered again with a message.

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
    wanted = {
        "variant": variant,
        "n_pairs": check_int("n_pairs", n_pairs, 1, owner="box_stacking_pairs"),
        "image_size": check_int("image_size", image_size, 8, owner="box_stacking_pairs"),
        "seed": check_int("seed", seed, 0, owner="box_stacking_pairs"),
        "split": split,
    }

    def build(folder: Path) -> None:
        make_box_stacking_dataset(
            variant,
            wanted["n_pairs"],
            seed=wanted["seed"],
            image_size=wanted["image_size"],
            path=folder,
            split=split,
            progress=progress,
        )

    return open_or_build(
        path, wanted, build=build, load=load_box_stacking_dataset, owner="box_stacking_pairs"
    )


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="trl-staterep-box-dataset",
        description="Render a BoxStacking weak-supervision pair dataset (write-up 002) to a "
        "TorchRL memmap TensorDict folder.",
    )
    parser.add_argument("--variant", required=True, choices=VARIANTS)
    parser.add_argument("--n-pairs", type=int, default=PAPER_N_PAIRS)
    parser.add_argument(
        "--n-action-pairs",
        type=int,
        default=None,
        help="default: the write-up's proportion, round(n_pairs * 1598 / 2500)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument(
        "--holdout", action="store_true", help="generate the holdout split of this seed"
    )
    parser.add_argument("--chunk-size", type=int, default=128)
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--shadows", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``trl-staterep-box-dataset`` / ``python -m ...``)."""
    args = _parse_args(argv)
    try:
        td = make_box_stacking_dataset(
            args.variant,
            n_pairs=args.n_pairs,
            seed=args.seed,
            image_size=args.image_size,
            n_action_pairs=args.n_action_pairs,
            path=args.out,
            split="holdout" if args.holdout else "train",
            chunk_size=args.chunk_size,
            progress=not args.no_progress,
            overwrite=args.overwrite,
            shadows=args.shadows,
        )
    except (ValueError, FileExistsError) as exc:
        print(f"trl-staterep-box-dataset: error: {exc}", file=sys.stderr)
        return 2
    n_action = int(td["action"].sum())
    print(
        f"wrote {td.shape[0]} pairs ({n_action} action, {td.shape[0] - n_action} no-action) "
        f"of {args.variant} {'holdout' if args.holdout else 'train'} at "
        f"{args.image_size}x{args.image_size} to {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
