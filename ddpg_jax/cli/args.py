"""The command line's argument parsing: every option declared once, with argparse, and
usage errors as one line.

``train``'s config flags are generated from ``Config``'s fields: each field's docstring
is its help, its default is shown, and only the flags given on the command line are
returned (``config_changes``), so that they apply over a config file or a resumed run's
config.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from typing import Any

from ddpg_jax.cli.values import parse_values
from ddpg_jax.config import Config
from ddpg_jax.hyperparams import FLOAT_FIELDS

COMMANDS = {
    "train": "train DDPG and write a run directory",
    "evaluate": "evaluate a run's checkpoint deterministically (optionally render a video)",
    "plot": "plot the learning curves of one or more runs",
    "export": "export a finished run's actor: ONNX, a NumPy controller or TorchScript",
    "robustness": "evaluate finished runs' policies over a grid of noise, latency and physical parameters",
    "parity": "compare the JAX agent with the PyTorch reference, number for number",
    "sweep": "run or continue a hyperparameter sweep from a sweep file (Optuna)",
    "report": "write a Markdown report, with figures, of a sweep",
    "info": "print the versions of the packages, the devices JAX sees and the compilation cache",
}

CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(Config))
# Fields that take a comma-separated list of values with --on-device (one run per value).
LIST_FIELDS = FLOAT_FIELDS


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one ValueError line (no usage block), and no
    abbreviated long options (``--total`` is not ``--total-steps``)."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise ValueError(f"{message} (see {self.prog} --help)")


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of the dataclass ``cls``, as one line."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _values_of(name: str):
    def parse(text: str) -> list[float]:
        try:
            return parse_values(name, text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = "number list"
    return parse


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        return " ".join(map(str, value))
    return repr(value) if isinstance(value, float) else str(value)


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per ``Config`` field, ``--field-name``, with the field's docstring and
    default as its help. A flag left out is absent from the parsed namespace."""
    group = parser.add_argument_group(
        "config fields", "Each overrides the field in --config FILE (or the resumed run's config).")
    docs, hints = field_docs(Config), typing.get_type_hints(Config)
    for f in dataclasses.fields(Config):
        help_text = f"{docs.get(f.name, '')} (default: {_shown(f.default)})".replace("%", "%%")
        kwargs: dict[str, Any] = {"dest": f.name, "default": argparse.SUPPRESS}
        choices = typing.get_args(hints[f.name]) if typing.get_origin(hints[f.name]) is typing.Literal else ()
        if isinstance(f.default, bool):
            kwargs["action"] = argparse.BooleanOptionalAction
        elif choices:
            kwargs["choices"] = choices
        elif isinstance(f.default, tuple):
            kwargs.update(nargs="+", type=int, metavar="INT")
        elif f.name in LIST_FIELDS:
            kwargs.update(type=_values_of(f.name), metavar="FLOAT[,FLOAT...]")
            help_text += "; with --on-device a comma-separated list, one run per value"
        else:
            kwargs.update(type=type(f.default), metavar=type(f.default).__name__.upper())
        group.add_argument(flag(f.name), help=help_text, **kwargs)


def config_changes(args: argparse.Namespace) -> dict[str, Any]:
    """The config fields given on the command line, as parsed: a list for a
    ``LIST_FIELDS`` field, a tuple for ``hidden_sizes``."""
    given = {name: getattr(args, name) for name in CONFIG_FIELDS if hasattr(args, name)}
    return {name: tuple(v) if isinstance(v, list) and name not in LIST_FIELDS else v
            for name, v in given.items()}
