"""``ddpg-jax``: a thin command line over the library.

Each subcommand parses its arguments, calls one library function and prints. Invalid
input (a flag, a config value, an environment, a run directory, a checkpoint, a run
directory another ``train`` is writing) ends with one line on stderr that names what is
wrong, and exit status 2; an operating-system error (permission, read-only file system,
full disk, not a directory) with one line naming the operation and the path, and exit
status 1; no traceback. A training run stopped by SIGINT/SIGTERM writes a checkpoint and
exits 130/143; one that diverges (a non-finite loss, action or parameter), and an
evaluation of a checkpoint with non-finite parameters, exit 1. Output paths are checked
before the work starts, and printed JSON is strict (no NaN).
"""

from __future__ import annotations

import sys
import traceback

from ddpg_jax import __version__
from ddpg_jax.cli.args import COMMANDS
from ddpg_jax.cli.runs import _evaluate, _export, _info, _parity, _plot, _robustness
from ddpg_jax.cli.sweep import _report, _sweep
from ddpg_jax.cli.train import _train


def _usage() -> str:
    lines = ["usage: ddpg-jax COMMAND [ARGS]  (ddpg-jax COMMAND --help for each)",
             "       ddpg-jax --version", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


# The innermost library call an OSError came from -> the operation, for its one line.
_OPERATIONS = {"mkdir": "create the directory", "open": "open", "read_text": "read",
               "read_bytes": "read", "write_text": "write", "write_bytes": "write",
               "unlink": "remove", "rmtree": "remove", "replace": "rename", "rename": "rename",
               "iterdir": "list", "stat": "read", "lock_run_dir": "lock", "write": "write",
               "flush": "write", "sync": "write", "truncate": "truncate"}


def _os_error(e: OSError) -> str:
    """One line for an OSError: the operation, the path and the system's reason."""
    notes = [n for n in getattr(e, "__notes__", ()) if n.startswith("operation: ")]
    if notes:  # set by ddpg_jax.atomic
        operation = notes[-1].removeprefix("operation: ")
    else:
        names = [f.name for f in traceback.extract_tb(e.__traceback__)]
        operation = next((_OPERATIONS[n] for n in reversed(names) if n in _OPERATIONS), "use")
    where = f" {e.filename!r}" if e.filename is not None else ""
    if getattr(e, "filename2", None) is not None:
        where += f" to {e.filename2!r}"
    return f"cannot {operation}{where}: {e.strerror or e}"


def _first_line(e: Exception) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"ddpg-jax {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    handlers = {"train": _train, "evaluate": _evaluate, "plot": _plot, "export": _export, "robustness": _robustness, "parity": _parity,
                "sweep": _sweep, "report": _report, "info": _info}
    if command not in handlers:
        print(f"ddpg-jax: unknown command {command!r}; allowed: {', '.join(handlers)}", file=sys.stderr)
        return 2
    try:
        return handlers[command](rest)
    except ValueError as e:  # config, environment, run-dir and checkpoint errors
        print(f"ddpg-jax {command}: error: {_first_line(e)}", file=sys.stderr)
        return getattr(e, "exit_code", 2)
    except OSError as e:  # permission, read-only file system, full disk, not a directory
        print(f"ddpg-jax {command}: error: {_os_error(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"ddpg-jax {command}: interrupted", file=sys.stderr)
        return 130


