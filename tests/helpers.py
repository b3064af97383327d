"""What several test files share: loading the repo's scripts (recipes, benchmarks) by path."""

from __future__ import annotations

import importlib.util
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
