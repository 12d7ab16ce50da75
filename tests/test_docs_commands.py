"""Every shell command in the README and the docs pages runs, at tiny sizes.

Each ```bash block of README.md and docs/*.md, and each ```python block of docs/*.md, runs
in a temporary directory (with ``experiments/`` linked in), ``ddpg-jax`` bound to
``tests/docs_shrink.py``, which keeps every flag and shrinks only the sizes. A block that
cannot run in a test (an install, a server, an experiment of an hour) says so on the line
before it, as ``<!-- not run: REASON -->``; the quick test checks that every block either
runs or gives its reason, so a renamed flag, command or file fails the suite.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHRINK = Path(__file__).with_name("docs_shrink.py")
NOT_RUN = re.compile(r"(?m)^<!--\s*not run:(.*?)-->\s*$")  # on a line of its own
FENCE = re.compile(r"^```(\S*)\s*$")
SHELL_FENCES = {"sh", "shell", "console", "zsh"}  # shell blocks must be ```bash, or ```text for transcripts


class Block(NamedTuple):
    page: str
    line: int
    lang: str
    text: str
    not_run: str | None  # the reason given, or None: the block runs

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """The fenced blocks of a Markdown page, each with the not-run reason before it, if any."""
    lines = path.read_text().splitlines()
    found, i = [], 0
    name = str(path.relative_to(ROOT))
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m or not m[1]:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
        before = next((lines[j] for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        marker = NOT_RUN.fullmatch(before.strip())
        found.append(Block(name, i + 1, m[1], "\n".join(lines[i + 1:end]) + "\n",
                           marker[1].strip() if marker else None))
        i = end + 1
    return found


def all_blocks() -> list[Block]:
    return [b for page in PAGES for b in blocks(page)]


def runnable(block: Block) -> bool:
    if block.not_run is not None:
        return False
    return block.lang == "bash" or (block.lang == "python" and block.page.startswith("docs/"))


def test_every_command_block_runs_or_says_why_not():
    every = all_blocks()
    assert sum(runnable(b) for b in every) >= 20, "the docs' commands were not found"
    for b in every:
        assert b.lang not in SHELL_FENCES, f"{b.id}: a shell block is ```bash (run) or ```text (a transcript)"
        if b.not_run is not None:
            assert b.not_run, f"{b.id}: <!-- not run: ... --> gives no reason"
    for page in PAGES:
        text = page.read_text()
        for m in NOT_RUN.finditer(text):
            after = text[m.end():].lstrip("\n")
            assert after.startswith("```"), f"{page.name}: a not-run marker stands before no block"


def test_the_readme_keeps_its_install_and_test_commands():
    readme = (ROOT / "README.md").read_text()
    assert "python -m pip install -e . && ddpg-jax train" in readme
    test_line = ("python -m pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
                 ' && python -m pip install -e ".[dev,torch,tensorboard,sweep,postgres,box2d,mujoco,export]"'
                 " && python -m pytest -q -n auto --dist loadscope")
    assert test_line in readme
    assert 'python -m pytest -q -m "not slow" -n auto --dist loadscope' in readme
    assert len(readme.splitlines()) <= 230, "the README stays a five-minute read"


def test_shrink_keeps_the_flags_and_shrinks_the_sizes(tmp_path):
    sys.path.insert(0, str(SHRINK.parent))
    try:
        from docs_shrink import shrink
    finally:
        sys.path.pop(0)
    out = shrink(["train", "--total-steps", "6000", "--run-dir", "a"], tmp_path)
    assert out[:5] == ["train", "--total-steps", "300", "--run-dir", "a"] and "--hidden-sizes" in out
    assert shrink(["train", "--resume", "a", "--total-steps", "6000"], tmp_path) == [
        "train", "--resume", "a", "--total-steps", "300"]
    assert shrink(["train", "--on-device", "--seeds", "0-7"], tmp_path)[1:4] == ["--on-device", "--seeds", "0-7"]
    assert shrink(["train", "--tau", "1.5", "--no-such-flag"], tmp_path)[1:4] == ["--tau", "1.5", "--no-such-flag"]
    assert shrink(["parity", "--steps", "500", "--run", "2000"], tmp_path) == [
        "parity", "--steps", "5", "--run", "200"]
    shrunk = shrink(["sweep", str(ROOT / "experiments" / "sweeps" / "grid_2x2.toml")], tmp_path)[1]
    import tomllib

    table = tomllib.loads(Path(shrunk).read_text())
    assert table["sweep"]["total_steps"] == 100 and table["base"]["eval_every"] == 50
    assert table["base"]["hidden_sizes"] == [32, 32] and table["space"]["actor_lr"] == [1e-4, 3e-4]


PRELUDE = """set -euo pipefail
ddpg-jax() { "$DOCS_PYTHON" "$DOCS_SHRINK" "$@"; }
python() { "$DOCS_PYTHON" "$@"; }
"""


def _run_block(block: Block, tmp_path: Path) -> None:
    (tmp_path / "experiments").symlink_to(ROOT / "experiments")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "DOCS_PYTHON": sys.executable, "DOCS_SHRINK": str(SHRINK)}
    if block.lang == "bash":
        args = ["bash", "-c", PRELUDE + block.text]
    else:
        args = [sys.executable, "-c", block.text]
    out = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900, check=False)
    assert out.returncode == 0, f"{block.id} failed:\n{block.text}\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}"


def _page_tests(page: Path) -> type | None:
    """A test class per page, so that ``--dist loadscope`` spreads the pages over workers."""
    page_blocks = [b for b in blocks(page) if runnable(b)]
    if not page_blocks:
        return None

    @pytest.mark.slow
    @pytest.mark.parametrize("block", page_blocks, ids=lambda b: f"line{b.line}")
    def test_commands_run(self, block, tmp_path):
        _run_block(block, tmp_path)

    name = "TestCommandsOf_" + re.sub(r"\W", "_", str(page.relative_to(ROOT)).removesuffix(".md"))
    return type(name, (), {"test_commands_run": test_commands_run})


for _page in PAGES:
    _cls = _page_tests(_page)
    if _cls is not None:
        globals()[_cls.__name__] = _cls
