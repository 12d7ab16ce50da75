"""Files written whole or not at all.

A file is written under a temporary name in its own directory, forced to disk
(``fsync``), then renamed over the target, and the directory is synced so the rename
itself survives a crash. A reader sees the old file or the new one, never half of one;
a write that fails (a full disk, a signal) leaves the old file and no temporary.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


def fsync_dir(directory: str | Path) -> None:
    """Makes a rename in ``directory`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yields a temporary path beside ``path`` to write; on leaving the block it is synced
    and renamed to ``path``, on an error removed.

    Args:
      path: the target file.
      suffix: the temporary's suffix (``PATH.XXXXXX{suffix}``), e.g. ``".tmp.gif"`` for a
        writer that picks its format by the suffix.

    Raises:
      OSError: as the file system reports it, with ``filename`` the target and a note
        ``"operation: write"``; the target is unchanged.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=suffix, dir=path.parent)
    except OSError as e:
        raise _about(e, path) from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # as open() would create it, not mkstemp's 0600
        os.close(fd)
        yield Path(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise _about(e, path) from None
        raise
    fsync_dir(path.parent)


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "wb", suffix: str = ".tmp") -> Iterator[IO]:
    """``open(path, mode)`` through ``atomic_path``: the file appears whole when the block ends."""
    with atomic_path(path, suffix) as tmp, open(tmp, mode) as f:
        yield f


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Writes ``data`` (text as UTF-8) to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "wb") as f:
        f.write(data.encode("utf-8") if isinstance(data, str) else data)
    return Path(path)


def check_writable(path: str | Path) -> Path:
    """Checks, before any work, that ``path`` can be written: it is not a directory, and
    its directory exists (it is created if missing) and takes a new file.

    Raises:
      OSError: naming ``path`` (``IsADirectoryError``, ``NotADirectoryError``, permission,
        read-only file system, ...).
    """
    path = Path(path)
    if path.is_dir():
        raise _about(IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR)), path)
    above = next((p for p in path.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise _about(NotADirectoryError(errno.ENOTDIR, f"{str(above)!r} is a file"), path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise _about(e, path) from None
    return path


def _about(e: OSError, path: Path) -> OSError:
    """``e`` naming the target file (not the temporary) and the operation."""
    out = type(e)(e.errno, e.strerror or str(e), str(path)) if e.errno is not None else e
    out.add_note("operation: write")
    return out
