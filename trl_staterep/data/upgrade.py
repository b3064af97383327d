"""``python -m trl_staterep.data.upgrade PATH...``: rewrite the sidecar of dataset folders
written by older code in the one ``dataset.json`` format (:func:`~trl_staterep.data.store.
upgrade_sidecar`). Reading them needs no upgrade: they open as they are.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from trl_staterep.data.store import DatasetError, upgrade_sidecar

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m trl_staterep.data.upgrade PATH...``: upgrade older sidecars in place.

    A path that holds no dataset sidecar, or an unreadable one, is reported on stderr (the
    other paths are still upgraded) and the exit status is 1.
    """
    parser = argparse.ArgumentParser(
        prog="python -m trl_staterep.data.upgrade",
        description="Rewrite the sidecar of dataset folders written by older code "
        "(box_stacking.json, trl_staterep_dataset.json, dataset.json without 'format') as "
        "the one dataset.json format. The data files are not touched.",
    )
    parser.add_argument("paths", nargs="+", type=Path)
    args = parser.parse_args(argv)
    status = 0
    for path in args.paths:
        try:
            done = upgrade_sidecar(path)
        except DatasetError as err:
            # a command-line mistake (a wrong path), not a bug: one line, not a traceback
            print(f"{parser.prog}: error: {path}: {err}", file=sys.stderr)
            status = 1
            continue
        print(f"{path}: {'upgraded' if done else 'already current'}")
    return status


if __name__ == "__main__":
    sys.exit(main())
