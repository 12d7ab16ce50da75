"""Every module of the package has a test: a test file named for it, or a line in the
docstring of the test module that covers it.

A module ``ddpg_jax/x.py`` is covered by ``tests/test_x.py``; ``ddpg_jax/p/x.py`` by
``tests/test_p_x.py``, or by ``tests/test_x.py`` when no other module or package of
``ddpg_jax`` is named ``x`` (``torch_ref/networks.py`` is not ``test_networks.py``'s);
a package's ``__init__.py`` by ``tests/test_p.py``. Otherwise the docstring of the test
module that tests it names it in a line of its own: the word ``Covers``, a colon and
the paths, separated by commas (``ddpg_jax/p/x.py, ddpg_jax/p/y.py``). A ``Covers``
line that names a file that does not exist fails too, so the lines follow renames.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import ddpg_jax

PACKAGE = Path(ddpg_jax.__file__).resolve().parent
TESTS = Path(__file__).resolve().parent
COVERS = re.compile(r"^\s*Covers:\s*(.+)$", re.MULTILINE)


def modules() -> list[str]:
    """Every module of the package, as ``ddpg_jax/...py`` (caches and data left out)."""
    return sorted(f"ddpg_jax/{p.relative_to(PACKAGE).as_posix()}" for p in PACKAGE.rglob("*.py")
                  if "__pycache__" not in p.parts)


def named_files(module: str, all_modules: list[str]) -> list[str]:
    """The test files whose name alone covers ``module``."""
    parts = module.removeprefix("ddpg_jax/").removesuffix(".py").split("/")
    if parts[-1] == "__init__":
        parts = parts[:-1]
    if not parts:  # ddpg_jax/__init__.py: the public API
        return ["test_ddpg_jax.py"]
    names = ["test_" + "_".join(parts) + ".py"]
    if len(parts) > 1:
        stem = parts[-1]
        others = {Path(m).stem for m in all_modules if m != module}
        others |= {p for m in all_modules for p in m.split("/")[1:-1]}  # package names
        if stem not in others:
            names.append(f"test_{stem}.py")
    return names


def covers_lines() -> dict[str, list[str]]:
    """``{module path: [test files whose docstring's Covers: line names it]}``."""
    out: dict[str, list[str]] = {}
    for test in sorted(TESTS.glob("test_*.py")):
        doc = ast.get_docstring(ast.parse(test.read_text())) or ""
        for line in COVERS.findall(doc):
            for name in re.split(r"[,\s]+", line.strip()):
                if name:
                    out.setdefault(name, []).append(test.name)
    return out


def test_every_module_has_a_test():
    all_modules, covered = modules(), covers_lines()
    missing = []
    for module in all_modules:
        names = named_files(module, all_modules)
        if module not in covered and not any((TESTS / n).exists() for n in names):
            missing.append(f"{module}: add tests/{' or tests/'.join(names)}, or the line "
                           f"'Covers: {module}' to the docstring of the test module that tests it")
    assert not missing, "modules without a test:\n" + "\n".join(missing)


def test_covers_lines_name_existing_modules():
    stale = {name: files for name, files in covers_lines().items() if name not in modules()}
    assert not stale, "Covers: lines naming no module of ddpg_jax (renamed or removed?): " + "; ".join(
        f"{name} in {', '.join(files)}" for name, files in sorted(stale.items()))


def test_the_rules_match_their_examples():
    mods = ["ddpg_jax/networks.py", "ddpg_jax/torch_ref/networks.py", "ddpg_jax/replay/ring.py",
            "ddpg_jax/cli/sweep.py", "ddpg_jax/sweep/spec.py", "ddpg_jax/envs/__init__.py",
            "ddpg_jax/__init__.py"]
    assert named_files("ddpg_jax/networks.py", mods) == ["test_networks.py"]
    assert named_files("ddpg_jax/torch_ref/networks.py", mods) == ["test_torch_ref_networks.py"]
    assert named_files("ddpg_jax/replay/ring.py", mods) == ["test_replay_ring.py", "test_ring.py"]
    assert named_files("ddpg_jax/cli/sweep.py", mods) == ["test_cli_sweep.py"]  # the package sweep/
    assert named_files("ddpg_jax/envs/__init__.py", mods) == ["test_envs.py"]
    assert named_files("ddpg_jax/__init__.py", mods) == ["test_ddpg_jax.py"]
