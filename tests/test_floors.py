"""Who may import whom (docs: DESIGN, "Who may import whom"): every import of the package,
read from the source with ``ast``, runs from a floor to a lower one, never sideways or up.

A unit is a top-level module or subpackage of ``ddpg_jax``; imports inside one unit are
its own business. Imports under ``if TYPE_CHECKING:`` are annotations only and make no
arrow. ``from ddpg_jax import NAME`` is an arrow to the module that defines NAME (the
package's lazy exports) or to the submodule NAME.

Covers: ddpg_jax/errors.py
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ddpg_jax"

# Floors 1-7 are docs/design.md's (DESIGN's six, with the run lifecycle on a floor of its
# own); 0 holds the modules that floor 1 may import because they import nothing of the
# package. Units DESIGN does not name are placed where their imports and
# importers fit (marked "placed").
FLOORS: dict[str, float] = {
    # 0: import nothing of the package (placed)
    "lazy": 0, "replay_settings": 0, "pixel_format": 0, "config_text": 0, "batch_chunks": 0,
    "config_checks": 0.5,  # placed: over config_text, env_params and replay_settings
    "host_devices": 0, "env_params": 0,
    # 1
    "config": 1, "networks": 1, "optim": 1, "noise": 1, "replay": 1, "envs": 1, "stats": 1,
    "runlog": 1, "errors": 1,
    "hyperparams": 1, "atomic": 1, "tracking": 1, "compile_cache": 1, "seed_ranges": 1,
    "schedules": 1, "random_shift": 1,  # placed
    "cloning": 1.5,  # placed: over schedules
    # 2
    "agent": 2, "checkpoint": 2, "plotting": 2, "console": 2,
    "resources": 2, "info": 2, "demos": 2,  # placed
    # 3
    "train_step": 3, "evaluation": 3, "torch_ref": 3,
    # 4: the run lifecycle, over the train step it checkpoints and the evaluation it records
    "run": 4,
    # 5
    "loop": 5, "ondevice": 5, "parity": 5, "export": 5,
    "run_evaluation": 5,  # placed: a run directory's evaluation, over run/ and evaluation
    "robustness": 5,  # placed: a grid of conditions over run/, evaluation and the JAX envs
    "vector_steps": 5,  # placed: the host vector loop's steps, a loop over run/
    # placed: the host vector loop, over the device loop's batch of runs (configs, names, keys)
    "vector_loop": 5.5,
    # 6, 7
    "sweep": 6,
    "cli": 7,
}
NOT_YET: set[str] = set()  # in DESIGN's floors, not in the package yet


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _lazy_exports() -> dict[str, str]:
    """The root package's ``_EXPORTS``: name -> defining module."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.AnnAssign | ast.Assign):
            targets = [node.target] if isinstance(node, ast.AnnAssign) else node.targets
            if any(isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in targets):
                return ast.literal_eval(node.value)
    return {}


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _imports(tree: ast.AST, module: str, is_package: bool, modules: set[str],
             exports: dict[str, str]) -> list[tuple[int, str]]:
    """``(line, imported module)`` for every import of the package in ``tree``, at any depth
    (a function's lazy import counts), except under ``if TYPE_CHECKING:``."""
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST) -> None:
        if _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "ddpg_jax")
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + is_package]
                base = ".".join(anchor + ([base] if base else []))
            if base.split(".")[0] == "ddpg_jax":
                for alias in node.names:
                    target = f"{base}.{alias.name}"
                    if target in modules:
                        found.append((node.lineno, target))
                    elif base == "ddpg_jax":
                        if alias.name in exports:
                            found.append((node.lineno, exports[alias.name]))
                    else:
                        found.append((node.lineno, base))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _unit(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None  # None: the root package, loaded first anyway


def upward_imports(sources: dict[str, tuple[str, bool]], floors: dict[str, float],
                   exports: dict[str, str]) -> list[str]:
    """Every import that runs sideways or up, one line each. ``sources``: module name ->
    (source text, whether it is a package's ``__init__``)."""
    modules = set(sources)
    bad = []
    for module, (text, is_package) in sorted(sources.items()):
        unit = _unit(module)
        if unit is None:
            continue
        for line, target in sorted(set(_imports(ast.parse(text), module, is_package, modules, exports))):
            other = _unit(target)
            if other is None or other == unit:
                continue
            if floors[other] >= floors[unit]:
                bad.append(f"{module}:{line} (floor {floors[unit]:g}) imports {target} "
                           f"(floor {floors[other]:g})")
    return bad


def _package_sources() -> dict[str, tuple[str, bool]]:
    return {_module_name(p): (p.read_text(), p.name == "__init__.py")
            for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_unit_has_a_floor():
    units = {_unit(m) for m in _package_sources()} - {None}
    assert units - set(FLOORS) == set(), "place these in FLOORS (and in DESIGN's list)"
    assert set(FLOORS) - units <= NOT_YET, "FLOORS names units that no longer exist"


def test_no_import_runs_sideways_or_up():
    bad = upward_imports(_package_sources(), FLOORS, _lazy_exports())
    assert bad == [], "\n".join(bad)


@pytest.mark.parametrize("text, expect", [
    ("from ddpg_jax.replay.base import Batch\n", "(floor 1) imports ddpg_jax.replay.base (floor 1)"),
    ("def f():\n    from ddpg_jax.agent import make_agent\n", "imports ddpg_jax.agent (floor 2)"),
    ("from ddpg_jax import make_agent\n", "imports ddpg_jax.agent"),
    ("import ddpg_jax.envs.pixels\n", "imports ddpg_jax.envs.pixels"),
    ("from ddpg_jax import TYPE_CHECKING\nif TYPE_CHECKING:\n    pass\nelse:\n"
     "    from ddpg_jax.noise import make_noise\n", "imports ddpg_jax.noise"),
])
def test_the_check_sees_a_planted_upward_import(text, expect):
    sources = _package_sources()
    sources["ddpg_jax.config"] = (sources["ddpg_jax.config"][0] + "\n" + text, False)
    bad = upward_imports(sources, FLOORS, _lazy_exports())
    assert any(line.startswith("ddpg_jax.config:") and expect in line for line in bad), bad


def test_annotation_only_imports_make_no_arrow():
    sources = _package_sources()
    text = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ddpg_jax.agent import Agent\n"
    sources["ddpg_jax.config"] = (sources["ddpg_jax.config"][0] + "\n" + text, False)
    assert upward_imports(sources, FLOORS, _lazy_exports()) == []


def test_every_exception_is_defined_in_errors():
    """One module of exceptions (errors, floor 1); the old homes re-export them."""
    import ddpg_jax.checkpoint
    import ddpg_jax.console
    import ddpg_jax.errors
    import ddpg_jax.run.rundir

    defined = []
    for module, (text, _) in _package_sources().items():
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and any(
                    getattr(b, "id", getattr(b, "attr", "")).endswith(("Error", "Exception"))
                    for b in node.bases):
                defined.append(f"{module}.{node.name}")
    assert all(name.startswith("ddpg_jax.errors.") for name in defined), defined
    assert ddpg_jax.console.TrainingDiverged is ddpg_jax.errors.TrainingDiverged
    assert ddpg_jax.checkpoint.CheckpointError is ddpg_jax.errors.CheckpointError
    assert ddpg_jax.run.rundir.RunDirBusy is ddpg_jax.errors.RunDirBusy
