"""Names of a package imported on first use (PEP 562), so that importing the package, and
so the command line and ``Config``, does not import jax."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, exports: dict[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``: ``exports`` maps each name to the module
    that defines it (absolute, or relative to ``package`` with a leading dot)."""

    def getattr_(name: str) -> Any:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(exports[name], package), name)

    def dir_() -> list[str]:
        return sorted([*importlib.import_module(package).__dict__, *exports])

    return getattr_, dir_
