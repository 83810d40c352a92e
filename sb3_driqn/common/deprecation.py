"""Old import paths kept for one release: a module whose names moved forwards them, with one DeprecationWarning.

A module that moved keeps a thin file at its old path::

    __getattr__, __dir__ = forward_moved_names(__name__, ["sb3_driqn.navigation.metrics"])

The first name read from it warns once (naming the new home) and every name is looked up in the new modules, which
are imported only then: the old module itself imports nothing of the new layout.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["REMOVED_IN", "forward_moved_names"]

#: The release that removes the old import paths.
REMOVED_IN = "0.3"


def forward_moved_names(
    old_module: str, new_modules: Sequence[str], renamed: Mapping[str, str] | None = None
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module-level ``__getattr__`` and ``__dir__`` of a module whose names moved to ``new_modules``.

    :param old_module: the old module's name (its ``__name__``), named in the warning
    :param new_modules: the modules that hold the names now, searched in this order
    :param renamed: old names that have a new name too: ``{old: "module:new"}`` (private helpers made public)
    :return: ``(__getattr__, __dir__)`` to assign at the old module's top level
    """
    warned = False
    renamed = dict(renamed or {})

    def module_getattr(name: str) -> Any:
        nonlocal warned
        if name.startswith("__"):  # dunder probes (copy, pickle, inspect) are not imports of a moved name
            raise AttributeError(f"module {old_module!r} has no attribute {name!r}")
        if name in renamed:
            candidates = [tuple(renamed[name].split(":", 1))]
        else:
            candidates = [(home, name) for home in new_modules]
        for home, new_name in candidates:
            module = importlib.import_module(home)
            if hasattr(module, new_name):
                if not warned:
                    warned = True
                    warnings.warn(
                        f"{old_module} moved: import {new_name} from {home} instead ({old_module} is removed in "
                        f"sb3-driqn {REMOVED_IN})",
                        DeprecationWarning,
                        stacklevel=2,
                    )
                return getattr(module, new_name)
        raise AttributeError(f"module {old_module!r} has no attribute {name!r} (its names moved to {', '.join(new_modules)})")

    def module_dir() -> list[str]:
        return sorted({name for home in new_modules for name in getattr(importlib.import_module(home), "__all__", ())})

    return module_getattr, module_dir
