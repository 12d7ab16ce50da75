"""MkDocs hook: the API reference lists every name that ``ddpg_jax/__init__.py`` exports.

The page ``api.md`` holds the marker ``<!-- exports -->``; this hook replaces it with one
mkdocstrings block per name of ``_EXPORTS``, read from the source with ``ast`` (no import,
so no jax), so a name added to or moved in the package shows up here without an edit.
"""

from __future__ import annotations

import ast
from pathlib import Path

MARKER = "<!-- exports -->"
ROOT = Path(__file__).resolve().parents[2]


def lazy_exports(module: str) -> dict[str, str]:
    """``{name: absolute module}`` of a package's ``_EXPORTS`` (``ddpg_jax.lazy``), or {}."""
    path = ROOT.joinpath(*module.split("."))
    path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
    if not path.exists():
        return {}
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "_EXPORTS" for t in node.targets):
            found = ast.literal_eval(node.value)
            return {name: module + where if where.startswith(".") else where for name, where in found.items()}
    return {}


def where_defined(module: str, name: str) -> str:
    """The dotted path of ``module.name``, following lazy exports to the defining module
    (mkdocstrings resolves plain imports itself)."""
    target = lazy_exports(module).get(name)
    return f"{module}.{name}" if target is None else where_defined(target, name)


def on_page_markdown(markdown: str, page, config, files) -> str:
    if MARKER not in markdown:
        return markdown
    names = sorted(lazy_exports("ddpg_jax"), key=str.lower)
    if not names:
        raise ValueError("ddpg_jax/__init__.py defines no _EXPORTS")
    return markdown.replace(MARKER, "\n".join(f"::: {where_defined('ddpg_jax', n)}\n" for n in names))
