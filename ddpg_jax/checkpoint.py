"""Checkpoints as data: one ``.npz`` of named arrays plus a JSON header, never pickle.

A checkpoint stores every leaf of a state pytree under its key path, with the config, a
format version and JSON-able metadata (step counters, the environment's RNG state, ...)
in a JSON header. It is written atomically (``atomic.atomic_open``: a temporary file in
the same directory, synced, then renamed over the target), so a reader sees either the
old file or the new one, never half of one.

Loading needs a template pytree (built from the config). It reads the archive with
``zipfile`` and numpy's ``.npy`` header parser, checks every member's name, shape and
dtype against the template *before* reading its data, and never unpickles: a crafted
file (a pickle, an object array, a bogus shape) fails with the same error as a corrupt
one. Nothing is returned until every leaf has been read and checked.

A run keeps its checkpoints as ``RUN_DIR/checkpoints/step-0000003000.npz``; the helpers
below list, prune and clean that directory.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ddpg_jax.atomic import atomic_open
from ddpg_jax.errors import CheckpointError  # noqa: F401 (importable from here too)

FORMAT = "ddpg_jax.checkpoint"
# 3: a training run stores its observation as an array leaf, no longer in the header.
VERSION = 3
_HEADER = "__header__"
_MAX_HEADER_BYTES = 64 * 2**20
_NAME = re.compile(r"^step-(\d{10})\.npz$")


def corrupt(path: str | Path, reason: Any) -> CheckpointError:
    """The one error of a damaged, truncated or crafted checkpoint."""
    text = str(reason).splitlines()[0] if str(reason) else type(reason).__name__
    return CheckpointError(f"checkpoint {str(path)!r} is corrupt or not a ddpg_jax checkpoint: {text}")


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
    with atomic_open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def read_header(path: str | Path) -> dict[str, Any]:
    """The JSON header (format, version, config, extra) of a checkpoint.

    Raises:
      CheckpointError: as ``load_checkpoint``.
    """
    path = Path(path)
    with _Archive(path) as archive:
        return archive.header()


def load_checkpoint(path: str | Path, template: Any) -> tuple[Any, dict[str, Any]]:
    """Loads a checkpoint into the structure of ``template``.

    ``template`` may hold arrays or ``jax.ShapeDtypeStruct`` leaves (``jax.eval_shape``).

    Returns:
      ``(state, header)``; state has template's structure, shapes and dtypes (numpy
      arrays).

    Raises:
      CheckpointError: missing, truncated or corrupt file, a crafted one (pickled data,
        object arrays), unknown format or version, or leaves that do not match the
        template (e.g. other network sizes).
    """
    path = Path(path)
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(template)
    expected = {
        jax.tree_util.keystr(p): (tuple(np.shape(leaf)), np.dtype(leaf.dtype))
        for p, leaf in leaves_with_path
    }
    with _Archive(path) as archive:
        header = archive.header()
        names = set(archive.members) - {_HEADER}
        missing = sorted(set(expected) - names)
        unexpected = sorted(names - set(expected))
        if missing or unexpected:
            which = f"missing {missing[0]}" if missing else f"unexpected {unexpected[0]}"
            raise CheckpointError(f"checkpoint {str(path)!r} does not match this config: {which}")
        loaded = {}
        for name, (shape, dtype) in expected.items():
            got_shape, got_dtype = archive.peek(name)
            if got_shape != shape or got_dtype != dtype:
                raise CheckpointError(
                    f"checkpoint {str(path)!r} does not match this config: {name} is "
                    f"{got_dtype}{list(got_shape)}, expected {dtype}{list(shape)}"
                )
            loaded[name] = archive.read(name)
    leaves = [loaded[jax.tree_util.keystr(p)] for p, _ in leaves_with_path]
    return jax.tree_util.tree_unflatten(treedef, leaves), header


class _Archive:
    """An ``.npz`` read member by member, with no pickle and no unchecked allocation."""

    def __init__(self, path: Path):
        self.path = path

    def corrupt(self, reason: Any) -> CheckpointError:
        return corrupt(self.path, reason)

    def __enter__(self) -> _Archive:
        if not self.path.exists():
            raise CheckpointError(f"checkpoint {str(self.path)!r} does not exist")
        try:
            self.zip = zipfile.ZipFile(self.path)
        except Exception as e:  # BadZipFile for truncated files and pickles alike
            raise self.corrupt(e) from None
        members = {}
        for name in self.zip.namelist():
            if not name.endswith(".npy"):
                self.zip.close()
                raise self.corrupt(f"unexpected member {name!r}")
            members[name[: -len(".npy")]] = name
        self.members = members
        return self

    def __exit__(self, *exc) -> None:
        self.zip.close()

    def peek(self, name: str) -> tuple[tuple[int, ...], np.dtype]:
        """Shape and dtype from the member's ``.npy`` header, without reading its data."""
        try:
            with self.zip.open(self.members[name]) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f"unsupported .npy version {version}")
        except Exception as e:
            raise self.corrupt(f"{name}: {e}") from None
        dtype = np.dtype(dtype)
        if dtype.hasobject:
            raise self.corrupt(f"{name} holds pickled Python objects (never loaded)")
        return tuple(shape), dtype

    def read(self, name: str) -> np.ndarray:
        try:
            with self.zip.open(self.members[name]) as f:
                # allow_pickle=False: object arrays raise instead of unpickling.
                return np.lib.format.read_array(f, allow_pickle=False)
        except Exception as e:  # CRC mismatch, truncated member, pickled data
            raise self.corrupt(f"{name}: {e}") from None

    def header(self) -> dict[str, Any]:
        if _HEADER not in self.members:
            raise self.corrupt("no header")
        shape, dtype = self.peek(_HEADER)
        if dtype != np.uint8 or len(shape) != 1 or shape[0] > _MAX_HEADER_BYTES:
            raise self.corrupt(f"header is {dtype}{list(shape)}, expected uint8[n]")
        try:
            header = json.loads(self.read(_HEADER).tobytes().decode())
        except CheckpointError:
            raise
        except Exception as e:
            raise self.corrupt(f"header is not JSON: {e}") from None
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise self.corrupt("header names another format")
        if header.get("version") != VERSION:
            raise CheckpointError(
                f"checkpoint {str(self.path)!r} has format version {header.get('version')!r}; "
                f"this ddpg_jax reads version {VERSION}"
            )
        if not isinstance(header.get("config"), dict) or not isinstance(header.get("extra"), dict):
            raise self.corrupt("header lacks its config or metadata table")
        return header


# -- a run's checkpoint directory ---------------------------------------------------


def checkpoint_path(directory: str | Path, step: int) -> Path:
    """``directory/step-{step:010d}.npz``."""
    return Path(directory) / f"step-{step:010d}.npz"


def list_checkpoints(directory: str | Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the checkpoints in ``directory``, oldest first (temporaries are
    not checkpoints)."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = []
    for p in directory.iterdir():
        m = _NAME.match(p.name)
        if m and p.is_file():
            found.append((int(m.group(1)), p))
    return sorted(found)


def check_checkpoint_dir(directory: str | Path) -> None:
    """Refuses a ``directory`` where a checkpoint could not be written: an entry named
    like a checkpoint that is not a file (a later write of that step would fail).

    Raises:
      CheckpointError: naming the entry.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return
    for p in sorted(directory.iterdir()):
        if _NAME.match(p.name) and not p.is_file():
            raise CheckpointError(
                f"{str(p)!r} is named like a checkpoint but is not a file; allowed: remove it "
                "(the run would fail when it writes that checkpoint)"
            )


def prune_checkpoints(directory: str | Path, keep: int) -> None:
    """Deletes all but the ``keep`` newest checkpoints."""
    for _, p in list_checkpoints(directory)[:-keep]:
        p.unlink(missing_ok=True)


def remove_temporaries(directory: str | Path) -> list[Path]:
    """Deletes the temporaries of interrupted writes (``*.tmp``); returns them."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    stale = [p for p in directory.glob("*.tmp") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale
