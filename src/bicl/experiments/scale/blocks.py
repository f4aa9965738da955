"""Blocks of work and the files they return: what a worker computes, what the driver writes.

A :class:`Block` is one compiled program's worth of training: a ``bicl train`` plan (every run
of it: a plan's runs share one program, and a run's numbers depend on where it sits in the
device layout, ``docs/scale.md``), or one ``bicl reproduce`` cell, which is such a plan.
:func:`compute_block` (on a worker) trains it in a scratch folder of its own with the ordinary
in-process runner and returns the run directory's files as bytes (:class:`BlockResult`);
:func:`install_run_dir` (on the driver) writes them into place. Only the driver writes run
directories, and only finished results, so a worker killed mid-block leaves nothing behind: its
block is simply computed again.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from bicl.experiments.rundir import RUN_ENTRIES

#: ``summary.json`` marks a finished run (``bicl reproduce`` skips a cell that has one): it is
#: the first entry an install removes and the last it puts in place
_FINISHED_MARK = "summary.json"


@dataclasses.dataclass(frozen=True)
class Block:
    """One unit of work: train a plan from scratch (``mode="train"``, ``kwargs`` are
    :func:`bicl.experiments.runner.train`'s without ``out``) or continue a run (``mode="resume"``:
    ``files`` hold its run directory, ``episodes`` the new budget or None).

    ``shown_as`` is the run directory the driver will install the result in; messages name it
    instead of the worker's scratch folder."""

    mode: str
    shown_as: str
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    episodes: int | None = None
    files: Mapping[str, bytes] = dataclasses.field(default_factory=dict)
    dirs: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class BlockResult:
    """What a worker returns: the finished run directory (``files``: relative path -> bytes,
    ``dirs``: every folder, empty ones included), ``status`` (``trained`` or ``diverged``, the
    message in ``error``), ``params_sha256`` (None when diverged), the worker's compute wall
    time and where it ran (``host``, ``pid``)."""

    files: Mapping[str, bytes]
    dirs: tuple[str, ...]
    status: str
    error: str
    params_sha256: str | None
    wall_s: float
    host: str
    pid: int


def pack_dir(root: str | os.PathLike) -> tuple[dict[str, bytes], tuple[str, ...]]:
    """The run-directory entries (:data:`~bicl.experiments.rundir.RUN_ENTRIES`) under ``root`` as
    ``(files, dirs)``: relative POSIX path -> bytes of every regular file, and every folder."""
    root = Path(root)
    files: dict[str, bytes] = {}
    dirs: list[str] = []
    for name in RUN_ENTRIES:
        entry = root / name
        if entry.is_file():
            files[name] = entry.read_bytes()
        elif entry.is_dir():
            dirs.append(name)
            for path in sorted(entry.rglob("*")):
                rel = path.relative_to(root).as_posix()
                if path.is_dir():
                    dirs.append(rel)
                elif path.is_file():
                    files[rel] = path.read_bytes()
    return files, tuple(dirs)


def unpack(files: Mapping[str, bytes], dirs: tuple[str, ...], root: str | os.PathLike) -> None:
    """Write what :func:`pack_dir` returned under ``root`` (plain writes: ``root`` is a
    private folder nobody reads until it is complete)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for rel in dirs:
        _inside(root, rel).mkdir(parents=True, exist_ok=True)
    for rel, data in files.items():
        path = _inside(root, rel)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def _inside(root: Path, rel: str) -> Path:
    """``root / rel``, refusing a path that would leave ``root`` (results come over a network)."""
    parts = Path(rel).parts
    if not parts or Path(rel).is_absolute() or ".." in parts or parts[0] not in RUN_ENTRIES:
        raise ValueError(f"a block result holds the path {rel!r}, outside a run directory")
    return root.joinpath(*parts)


def resume_block(
    run_dir: str | os.PathLike, episodes: int | None, trust_code: bool = False
) -> Block:
    """The block that continues the run in ``run_dir`` (its files travel with it);
    ``trust_code``: the driver allowed the user task the run directory names."""
    files, dirs = pack_dir(run_dir)
    kwargs = {"trust_code": True} if trust_code else {}
    return Block(
        mode="resume", shown_as=str(run_dir), episodes=episodes, files=files, dirs=dirs,
        kwargs=kwargs,
    )  # fmt: skip


def _remove(entry: Path) -> None:
    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry)
    elif entry.exists() or entry.is_symlink():
        entry.unlink()


def install_run_dir(
    run_dir: str | os.PathLike, files: Mapping[str, bytes], dirs: tuple[str, ...]
) -> Path:
    """Put a block's run directory in place at ``run_dir`` (the driver side).

    Everything is first written to a hidden staging folder beside ``run_dir``; then each run
    entry is swapped in with one rename, ``summary.json`` last (and removed first), so at no
    moment does ``run_dir`` look finished with another run's files. Entries that are not the
    runner's (:data:`~bicl.experiments.rundir.RUN_ENTRIES`) are left alone, as
    ``bicl train --force`` leaves them. A crash mid-install leaves at worst a run without its
    summary, which ``bicl reproduce`` resumes (from its final checkpoint) or trains again."""
    run_dir = Path(run_dir).absolute()
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=run_dir.parent, prefix=f".{run_dir.name}.staging-"))
    try:
        unpack(files, dirs, stage)
        run_dir.mkdir(exist_ok=True)
        _remove(run_dir / _FINISHED_MARK)
        for name in [n for n in RUN_ENTRIES if n != _FINISHED_MARK] + [_FINISHED_MARK]:
            _remove(run_dir / name)
            if (stage / name).exists():
                os.replace(stage / name, run_dir / name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return run_dir
