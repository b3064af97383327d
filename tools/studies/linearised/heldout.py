"""The linearised recipe's default 64 px PointMassPush splits, as the study tools read them.

The tools in this folder score models of a default run (``data.image_size=64``) on the
same trajectories the recipe used: 300 training trajectories from reset seed 0 and 50
held-out ones from reset seed 1000000, at most 200 steps each. They live in the run's data
root (``data.root``); a missing split is regenerated there by ``point_mass_trajectories``.
The tools run as scripts, so this module is imported by its bare name (the script's folder
is on ``sys.path``)::

    from heldout import split64, trajectories
    te = split64("datasets/linearised", "test")
    pairs = trajectories(te, 10)  # [(states [L, 8], uint8 pixels [L, 64, 64, 3]), ...]
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from trl_staterep.data import point_mass_trajectories

#: split -> (trajectories, first reset seed), the recipe's defaults.
SPLITS = {"train": (300, 0), "test": (50, 1000000)}


def split64(root: str | Path, split: str) -> TensorDictBase:
    """One split of the default run's 64 px dataset (padded ``[N, T]``, with ``length``)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    n, seed = SPLITS[split]
    return point_mass_trajectories(
        Path(root) / f"{split}_64px_{n}_seed{seed}_max200",
        n,
        image_size=64,
        seed=seed,
        max_steps=200,
    )


def trajectories(
    td: TensorDictBase, n: int | None = None
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``(float states [L, 8], uint8 pixels [L, 64, 64, 3])`` of the first ``n`` trajectories."""
    lengths = td["length"].tolist()[:n]
    return [
        (td["observation"][i, :k].float(), torch.as_tensor(td["pixels"][i, :k]))
        for i, k in enumerate(lengths)
    ]
