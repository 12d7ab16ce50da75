"""Config files as text: reading one (capped in size, errors in one line) and writing TOML.

Imports nothing of the package, so that ``config`` and the sweep files share it.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

# -- caps on what a config may hold: past them a run would fail late and slowly (a
# network of 100 000 layers takes long to compile), or print a line as long as the value
MAX_FILE_BYTES = 1 << 20
MAX_STRING = 256
MAX_LAYERS = 64
MAX_WIDTH = 1 << 16


def read_capped(path: Path, what: str) -> bytes:
    """The bytes of the file ``path`` (``what``: "config file", say), at most MAX_FILE_BYTES.

    Raises:
      OSError: it cannot be read. ValueError: it is larger.
    """
    with Path(path).open("rb") as f:
        raw = f.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise ValueError(f"{what} {str(path)[:200]!r} is larger than {MAX_FILE_BYTES} bytes; "
                         f"allowed: at most {MAX_FILE_BYTES} bytes")
    return raw



def read_file(path: Path, language: str, parse: Callable[[bytes], Any]) -> Any:
    """``parse`` of the file's bytes, with one-line errors naming the file."""
    try:
        raw = read_capped(path, "config file")
    except FileNotFoundError:
        raise ValueError(f"config file {str(path)!r} does not exist") from None
    except OSError as e:
        raise ValueError(f"config file {str(path)!r} cannot be read: {e.strerror or e}") from None
    try:
        return parse(raw)
    except RecursionError:
        raise ValueError(f"config file {str(path)!r} nests its values too deeply; allowed: a table "
                         "of field = value") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError, ValueError) as e:
        # ValueError: e.g. an integer literal over Python's digit limit.
        raise ValueError(f"config file {str(path)!r} is not valid {language}: {short(str(e))}") from None


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)  # Python's shortest round-trip repr is valid TOML (finite floats)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return toml_string(str(value))


def toml_string(text: str) -> str:
    """A TOML basic string: backslash, quote and control characters escaped."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def short(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def show(value: Any) -> str:
    """A short repr (huge integers and long strings would make a useless error line)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**18:
        return f"<{'negative ' if value < 0 else ''}integer of {value.bit_length()} bits>"
    try:
        return short(repr(value))
    except (ValueError, RecursionError):  # a nested huge integer, a deeply nested list
        return f"<{type(value).__name__}>"
