"""Checkpoints as data: one ``.npz`` of named arrays plus a JSON header, never pickle.

A checkpoint stores every leaf of a state pytree under its key path, with the config and
a format version in a JSON header. It is written to a temporary file in the same
directory, flushed to disk, then renamed over the target, so a reader sees either the
old file or the new one, never half of one. Loading needs a template pytree (built from
the config), and checks every leaf's name, shape and dtype before anything is returned.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

FORMAT = "ddpg_jax.checkpoint"
VERSION = 1
_HEADER = "__header__"


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message names the file and the reason."""


def _flatten(tree: Any) -> dict[str, np.ndarray]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def save_checkpoint(path: str | Path, state: Any, config: dict[str, Any], extra: dict | None = None) -> Path:
    """Writes ``state`` (a pytree of arrays) atomically to ``path``.

    Args:
      path: the target file (``.npz``).
      state: the pytree to store.
      config: the run's config as a dict (``Config.to_dict()``).
      extra: more JSON-serialisable metadata (step counters, ...).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = _flatten(state)
    header = {"format": FORMAT, "version": VERSION, "config": config, "extra": extra or {}}
    arrays[_HEADER] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header (format, version, config, extra) of a checkpoint."""
    path = Path(path)
    with _open(path) as npz:
        return _header(path, npz)


def load_checkpoint(path: str | Path, template: Any) -> tuple[Any, dict[str, Any]]:
    """Loads a checkpoint into the structure of ``template``.

    ``template`` may hold arrays or ``jax.ShapeDtypeStruct`` leaves (``jax.eval_shape``).

    Returns:
      ``(state, header)``; state has template's structure, shapes and dtypes.

    Raises:
      CheckpointError: missing, truncated or corrupt file, unknown format or version,
        or leaves that do not match the template (e.g. other network sizes).
    """
    path = Path(path)
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(template)
    expected = {
        jax.tree_util.keystr(p): (tuple(np.shape(leaf)), np.dtype(leaf.dtype))
        for p, leaf in leaves_with_path
    }
    with _open(path) as npz:
        header = _header(path, npz)
        names = set(npz.files) - {_HEADER}
        missing = sorted(set(expected) - names)
        unexpected = sorted(names - set(expected))
        if missing or unexpected:
            which = f"missing {missing[0]}" if missing else f"unexpected {unexpected[0]}"
            raise CheckpointError(f"checkpoint {str(path)!r} does not match this config: {which}")
        loaded = {}
        for name, (shape, dtype) in expected.items():
            try:
                arr = npz[name]
            except Exception as e:  # zip CRC errors, truncated members
                raise CheckpointError(f"checkpoint {str(path)!r} is corrupt: {name}: {e}") from None
            if arr.shape != shape or arr.dtype != dtype:
                raise CheckpointError(
                    f"checkpoint {str(path)!r} does not match this config: {name} is "
                    f"{arr.dtype}{list(arr.shape)}, expected {dtype}{list(shape)}"
                )
            loaded[name] = arr
    leaves = [loaded[jax.tree_util.keystr(p)] for p, _ in leaves_with_path]
    return jax.tree_util.tree_unflatten(treedef, leaves), header


class _open:
    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        if not self.path.exists():
            raise CheckpointError(f"checkpoint {str(self.path)!r} does not exist")
        try:
            self.npz = np.load(self.path, allow_pickle=False)
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
            raise CheckpointError(f"checkpoint {str(self.path)!r} is corrupt or truncated: {e}") from None
        if not isinstance(self.npz, np.lib.npyio.NpzFile):
            raise CheckpointError(f"checkpoint {str(self.path)!r} is not an .npz archive")
        return self.npz

    def __exit__(self, *exc):
        self.npz.close()


def _header(path: Path, npz) -> dict[str, Any]:
    if _HEADER not in npz.files:
        raise CheckpointError(f"checkpoint {str(path)!r} has no header; not a ddpg_jax checkpoint")
    try:
        header = json.loads(npz[_HEADER].tobytes().decode())
    except Exception as e:
        raise CheckpointError(f"checkpoint {str(path)!r} has a corrupt header: {e}") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a ddpg_jax checkpoint")
    if header.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format version {header.get('version')!r}; "
            f"this ddpg_jax reads version {VERSION}"
        )
    return header
