"""``ddpg-jax`` for the documented commands, at tiny sizes: tests/test_docs_commands.py
runs every shell block of the README and docs/ with ``ddpg-jax`` bound to this script.

Only sizes change, never what a command does (the seeds stay, so a later command finds
every run): ``--total-steps`` is divided by 20 (so a resume to twice the steps still
resumes to twice), a new ``train`` gets tiny networks, batches and evaluations, ``parity``
at most 5 updates, and a sweep file a copy with a hundred-odd steps a run and at most two
trials.
A flag the command line no longer knows still fails, as it would for a reader.
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

STEP_DIVISOR = 20
MIN_STEPS = 100
TINY_TRAIN = ["--eval-every", "100", "--eval-episodes", "2", "--checkpoint-every", "100",
              "--log-every", "100", "--hidden-sizes", "32", "32", "--batch-size", "32"]
TINY_SWEEP_BASE = {"eval_every": "50", "eval_episodes": "2", "hidden_sizes": "[32, 32]", "batch_size": "32"}
SHRUNK_DIR = ".docs-shrunk"


def fewer_steps(n: int) -> int:
    return max(n // STEP_DIVISOR, MIN_STEPS)


def _replace_value(argv: list[str], flag: str, new) -> list[str]:
    out = list(argv)
    for i, arg in enumerate(out[:-1]):
        if arg == flag:
            out[i + 1] = str(new(out[i + 1]))
    return out


def shrink_train(argv: list[str]) -> list[str]:
    if "--help" in argv or "-h" in argv:
        return argv
    out = _replace_value(argv, "--total-steps", lambda v: fewer_steps(int(v)))
    if "--resume" in out:  # only the steps may change on resume
        return out
    if "--total-steps" not in out:
        out += ["--total-steps", str(fewer_steps(20_000))]
    return out + TINY_TRAIN


def shrink_parity(argv: list[str]) -> list[str]:
    if "--help" in argv or "-h" in argv:
        return argv
    out = _replace_value(argv, "--steps", lambda v: min(int(v), 5))
    if "--steps" not in out:
        out += ["--steps", "5"]
    return _replace_value(out, "--run", lambda v: min(int(v), 200))


def shrunk_sweep_file(path: Path, workdir: Path) -> Path:
    """A copy of the sweep file with tiny runs, at a fixed path (a rerun continues it)."""
    text = path.read_text()
    table = tomllib.loads(text)
    sweep = table.get("sweep", {})
    text = re.sub(r"(?m)^(total_steps\s*=\s*)(\d+)", lambda m: m[1] + str(fewer_steps(int(m[2]))), text)
    text = re.sub(r"(?m)^(trials\s*=\s*)(\d+)", lambda m: m[1] + str(min(int(m[2]), 2)), text)
    if "host_baseline_runs" in sweep:
        text = re.sub(r"(?m)^(host_baseline_runs\s*=\s*)(\d+)", r"\g<1>0", text)
    base = table.get("base", {})
    for key, value in TINY_SWEEP_BASE.items():
        if key in base:
            text = re.sub(rf"(?m)^({key}\s*=\s*).*$", lambda m, v=value: m[1] + v, text)
    extra = "".join(f"{k} = {v}\n" for k, v in TINY_SWEEP_BASE.items() if k not in base)
    text = re.sub(r"(?m)^\[base\][^\n]*\n", lambda m: m[0] + extra, text, count=1) if "base" in table \
        else text + "\n[base]\n" + extra
    out = workdir / SHRUNK_DIR / path.name
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    return out


def shrink_sweep(argv: list[str], workdir: Path) -> list[str]:
    if "--help" in argv or "-h" in argv:
        return argv
    out = list(argv)
    for i, arg in enumerate(out):
        if arg.endswith(".toml") and (i == 0 or not out[i - 1].startswith("--")):
            out[i] = str(shrunk_sweep_file(Path(arg), workdir))
    return out


def shrink(argv: list[str], workdir: Path) -> list[str]:
    """``argv`` (without the program name) at tiny sizes."""
    if not argv:
        return argv
    command, rest = argv[0], argv[1:]
    if command == "train":
        rest = shrink_train(rest)
    elif command == "parity":
        rest = shrink_parity(rest)
    elif command == "sweep":
        rest = shrink_sweep(rest, workdir)
    return [command, *rest]


if __name__ == "__main__":
    from ddpg_jax.cli import main

    sys.exit(main(shrink(sys.argv[1:], Path.cwd())))
