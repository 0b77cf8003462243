"""Names that moved, kept for one release: a module's ``__getattr__`` finds the new home and warns once per use.

A moved name is an entry ``old name → (module path, new spelling)``: the object of that name in the module at
that path, imported on first use, so a module that lists moved names imports nothing more for them.
"""

from __future__ import annotations

import importlib
import warnings


def moved_getattr(module: str, moved: dict, where: str = ""):
    """A module ``__getattr__`` for ``module`` that serves each ``moved`` name with a DeprecationWarning
    (``where``: words after "is deprecated", e.g. " at the top level")."""

    def __getattr__(name: str, stacklevel: int = 2):
        if name not in moved:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        home, spelling = moved[name]
        warnings.warn(f"{module}.{name} is deprecated{where}; use {spelling}", DeprecationWarning,
                      stacklevel=stacklevel)
        return getattr(importlib.import_module(home), name)

    __getattr__.moved = dict(moved)   # what it serves, for the tests and for a reader at the prompt
    return __getattr__
