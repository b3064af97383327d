"""What several test files share: loading the repo's scripts (recipes, benchmarks) by path,
and running code in a fresh Python process."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def load_script(relative: str, name: str | None = None) -> ModuleType:
    """Import ``ROOT / relative`` (a script, not a package module) as a fresh module.

    It is registered in ``sys.modules`` under ``name`` (the file's stem with ``_script``
    appended by default) so dataclasses and pickling inside it find their module.
    """
    path = ROOT / relative
    name = name or f"{path.stem}_script"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def fresh_python(code: str) -> str:
    """The stdout of ``python -c code`` in a new process (no module of this one loaded).

    It runs in the checkout: ``-c`` puts the working directory first on ``sys.path``, so the
    process imports this checkout's package. A failure raises with the child's stderr.
    """
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        raise AssertionError(f"the fresh process failed (rc {out.returncode}):\n{out.stderr}")
    return out.stdout
