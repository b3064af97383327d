"""The Siamese study's data: the recipe's 64 px, seed-0 box-stacking pair sets.

The folder is ``$LSR_DATA_ROOT`` (the recipe's ``data.root``), else the checkout's
``datasets/``. The study scripts import :func:`pairs` (they run as
``python tools/studies/lsr_siamese/<script>.py``, so this folder is on ``sys.path``).
"""

import os
from pathlib import Path

from trl_staterep.training import box_stacking_pairs

ROOT = os.environ.get("LSR_DATA_ROOT", str(Path(__file__).resolve().parents[3] / "datasets"))


def pairs(variant: str = "D_f", split: str = "train"):
    """The ``train`` or ``holdout`` pairs of ``variant`` (2500 training pairs, 64 px, seed 0)."""
    suffix = "" if split == "train" else f"_{split}"
    return box_stacking_pairs(
        f"{ROOT}/box_stacking_{variant}_64px_2500_seed0{suffix}",
        variant,
        2500,
        image_size=64,
        seed=0,
        split=split,
        progress=False,
    )
