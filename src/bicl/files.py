"""Writing files so that a reader (or a crash) never sees half of one, and the JSON they hold.

Every write goes to a temporary name in the same folder and is moved into place with
``os.replace``. Run directories (:mod:`bicl.experiments.rundir`), reproduction outputs, graph files
and the demo all write through here.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from bicl.errors import BiclError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: the process's umask, read once on import (reading it means setting it)
_UMASK = _umask()


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600: give the mode open() would
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def to_jsonable(value: Any) -> Any:
    """Plain JSON data from numbers, numpy/JAX arrays, tuples, paths and dicts.

    Non-finite floats become the strings ``"inf"``, ``"-inf"``, ``"nan"`` (strict JSON has no
    such numbers); :func:`from_json_float` reads them back.
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        if math.isfinite(v):
            return v
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if hasattr(value, "shape") and hasattr(value, "dtype"):  # numpy or JAX array
        return to_jsonable(np.asarray(value).tolist())
    return value


def from_json_float(value: Any) -> float | None:
    """Inverse of :func:`to_jsonable` for one float (``None`` stays ``None``)."""
    if value is None:
        return None
    return float(value)  # float("inf") / float("nan") parse the string forms


def atomic_write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically."""
    return atomic_write_text(path, json.dumps(to_jsonable(data), indent=2) + "\n")


def read_json(path: str | os.PathLike, what: str) -> Any:
    """Read a JSON file; a missing or corrupt file is a one-line ``BiclError`` naming ``what``."""
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise BiclError(f"{what} not found: {path}") from None
    except (OSError, ValueError) as err:  # JSONDecodeError and UnicodeDecodeError are both
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise BiclError(f"cannot read {what} {path}: {first}") from None


def check_out_dir(out: str | os.PathLike, force: bool, how: str = "write into it") -> Path:
    """Validate an output folder without creating anything: a new or empty folder is fine, a
    non-empty one needs ``force`` (the one-line error says to pass it to ``how``), a file is
    refused."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise BiclError(f"--out {path} exists and is not a directory")
    if path.is_dir() and any(p.name != WRITER_LOCK for p in path.iterdir()) and not force:
        raise BiclError(f"--out {path} is not empty; pass --force to {how}")
    return path


#: the file in an output folder whose OS lock its one writer holds (it holds the writer's pid)
WRITER_LOCK = ".bicl-writer.lock"


class FolderInUse(BiclError):
    """Another live process holds the folder's writer lock."""


@contextlib.contextmanager
def writer_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold ``folder``'s exclusive writer lock for the block (creating the folder if new): an
    OS file lock (``flock``) on :data:`WRITER_LOCK`, released by the OS when its process ends,
    so a lock never outlives a killed writer. A second writer gets a :class:`FolderInUse`
    naming the holder's pid, and the folder is left as it was."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / WRITER_LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
        os.close(fd)
        raise FolderInUse(
            f"{folder} is in use by another bicl process (pid {holder}); wait for it to end "
            "or stop it first"
        ) from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield folder
    finally:
        os.close(fd)
