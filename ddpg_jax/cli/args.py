"""The command line's argument parsing: ``train``'s flags (every config field), and
usage errors as one line."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import sys
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ddpg_jax.config import Config

COMMANDS = {
    "train": "train DDPG and write a run directory",
    "evaluate": "evaluate a run's checkpoint deterministically (optionally render a video)",
    "plot": "plot the learning curves of one or more runs",
    "parity": "compare the JAX agent with the PyTorch reference, number for number",
    "sweep": "run or continue a hyperparameter sweep from a sweep file (Optuna)",
    "report": "write a Markdown report, with figures, of a sweep",
    "info": "print the versions of the packages, the devices JAX sees and the compilation cache",
}


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train DDPG and write a run directory (config.json, metrics.jsonl, episodes.csv,
    checkpoints/, eval.json, rewards.png, timing.json)."""

    cfg: Annotated[Config, tyro.conf.OmitArgPrefixes, tyro.conf.arg(name="")]
    config: Annotated[Path | None, tyro.conf.arg(metavar="FILE")] = None
    """TOML file of config fields (field = value), or a run's config.json; flags given on the command line override it."""
    run_dir: Annotated[
        Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="(default: runs/ENV_ID-seedSEED)")
    ] = None
    """Where to write the run."""
    overwrite: bool = False
    """Replace an earlier run's files in --run-dir."""
    resume: Annotated[Path | None, tyro.conf.arg(metavar="DIR")] = None
    """Continue the run in this directory from its newest checkpoint, with its config; only --total-steps, --checkpoint-every and --keep-checkpoints may change."""
    progress: bool = True
    """Show a progress bar when stderr is a terminal."""
    track: Literal["tensorboard"] | None = None
    """Also write the records of metrics.jsonl as TensorBoard event files, to RUN_DIR/tensorboard (view: tensorboard --logdir runs)."""
    print_config: bool = False
    """Print the effective config (the file and every flag applied) as TOML, and exit without training."""
    compile_cache: Annotated[
        str | None,
        tyro.conf.arg(metavar="DIR|off", help_behavior_hint="(default: $DDPG_JAX_CACHE_DIR, else ~/.cache/ddpg_jax/jax-compilation-cache)"),
    ] = None
    """JAX's persistent compilation cache, so a second run of the same shapes skips compiling; off turns it off."""


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one ValueError line (no usage block)."""

    def error(self, message: str):
        raise ValueError(f"{message} (see {self.prog} --help)")


def _one_line(box: str) -> str:
    """The message of one of tyro's boxed errors, as one line."""
    lines = [ln.strip().strip("│╭╮╰╯").strip() for ln in box.splitlines()]
    body = []
    for ln in lines[1:]:
        if not ln or set(ln) <= set("─╰╯ "):
            break
        body.append(ln)
    return " ".join(body) or "invalid arguments (see --help)"


def _parse(cls, argv: list[str], default, prog: str):
    """``tyro.cli``, with its boxed usage errors turned into one ValueError line."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, default=default, args=argv, prog=prog)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        raise ValueError(_one_line(captured.getvalue())) from None


