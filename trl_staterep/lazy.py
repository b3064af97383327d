"""Names a package exports but imports only when first asked for (PEP 562 ``__getattr__``).

The packages use it so that importing them loads no simulator (pymunk, pybullet) and no
collector until a name that needs one is read, and so that names which moved keep working
from their old module.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    module: str,
    table: Mapping[str, str],
    computed: Mapping[str, Callable[[], Any]] | None = None,
) -> Callable[[str], Any]:
    """A module ``__getattr__`` that imports ``table[name]`` and returns its ``name``.

    Args:
        module: the module's ``__name__`` (for the error message).
        table: exported name -> the module that defines it.
        computed: exported name -> a function giving its value each time it is read.

    Example:
        >>> getattr_ = lazy_exports("pkg", {"sqrt": "math"}, {"answer": lambda: 42})
        >>> getattr_("sqrt")(4.0), getattr_("answer")
        (2.0, 42)
        >>> getattr_("nope")
        Traceback (most recent call last):
        ...
        AttributeError: module 'pkg' has no attribute 'nope'
    """
    computed = dict(computed or {})

    def __getattr__(name: str) -> Any:
        if name in computed:
            return computed[name]()
        if name in table:
            return getattr(importlib.import_module(table[name]), name)
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
