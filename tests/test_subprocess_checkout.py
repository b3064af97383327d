"""Subprocesses started by the tests import this checkout's trl_staterep (tests/conftest.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_script_outside_the_checkout_imports_the_checkouts_package(tmp_path):
    # A script's folder, not the cwd, heads its sys.path, so without PYTHONPATH pinned a
    # recipe or benchmark run from a worktree would import the installed (editable) copy.
    script = tmp_path / "where.py"
    script.write_text("import trl_staterep\nprint(trl_staterep.__file__)\n")
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, check=True, cwd=tmp_path
    )
    assert Path(out.stdout.strip()).resolve() == ROOT / "trl_staterep" / "__init__.py"
