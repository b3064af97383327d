"""Every ```python block of README.md runs as written, saved as a script (issue 12).

The blocks run in README order, each in its own subprocess, all in one temporary folder, so a
file one block writes (``vae.pt``) is there for a later one. ``PYTHONPATH`` is pinned to this
checkout, so the README is checked against this code and not an installed copy.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
_BLOCK = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


def python_blocks(text: str) -> list[str]:
    """The bodies of the ```python fenced blocks of a markdown text, in order.

    Example:
        >>> python_blocks("a\\n```python\\nx = 1\\n```\\n```bash\\nls\\n```\\n")
        ['x = 1\\n']
    """
    return [m.group(1) for m in _BLOCK.finditer(text)]


BLOCKS = python_blocks(README.read_text())


def test_readme_has_python_blocks():
    assert len(BLOCKS) >= 5


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("readme")


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_block_runs_as_a_script(index, workdir):
    script = workdir / f"readme_block_{index}.py"
    script.write_text(BLOCKS[index])
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)
    env.setdefault("WANDB_MODE", "offline")
    out = subprocess.run(
        [sys.executable, script.name],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, (
        f"README python block {index + 1} failed:\n{BLOCKS[index]}\n"
        f"--- stdout\n{out.stdout[-3000:]}\n--- stderr\n{out.stderr[-3000:]}"
    )
