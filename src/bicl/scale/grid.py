"""``bicl reproduce --backend ray``: a grid's cells as blocks on a backend.

:func:`run_plans` is the backend's half of :func:`bicl.reproduce.run.run_grid`, which has
classified and validated every cell already. Every cell to train (new, restart, resume) is
submitted at once, one block each; the backend runs as many at a time as the cluster holds.
As each ends, the driver installs its run directory (:func:`bicl.scale.blocks.
install_run_dir`) and rewrites ``grid.json``; cells served by another cell (``reuse``) are
checked at the end, when their providers have finished. The records are those of the
in-process grid, in the same order, plus ``worker`` (host:pid); ``wall_s`` is the worker's.

Ctrl-C cancels the cells still running (a running cell starts again next time: its worker's
progress is not kept) and keeps the finished ones.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bicl.reproduce.experiments import Settings
from bicl.reproduce.run import (
    CellPlan,
    GridProgress,
    GridResult,
    _write_manifests,
    cell_record,
    locate,
)
from bicl.reproduce.targets import Target
from bicl.scale.blocks import Block, install_run_dir, resume_block

TRAINS = ("new", "restart", "resume")


def cell_block(p: CellPlan, run_dir: Path) -> Block:
    """The block that trains (or continues) cell ``p`` into ``run_dir``."""
    if p.status == "resume":
        return resume_block(run_dir, p.cell.episodes)
    return Block(mode="train", shown_as=str(run_dir), kwargs=p.cell.train_kwargs())


def _failure(err: BaseException) -> tuple[str, str]:
    """(one-line message, traceback text) of a cell's error; Ray's own errors carry the
    worker's traceback in their text."""
    text = str(err).strip()
    first = text.splitlines()[0] if text else ""
    tb = "".join(traceback.format_exception(err))
    return f"{type(err).__name__}: {first}", tb


def run_plans(
    plans: Sequence[CellPlan],
    targets: Sequence[Target],
    settings: Settings,
    out: Path,
    same: dict[str, list],
    backend: Any,
    progress: bool,
) -> GridResult:
    """Train ``plans``' cells on ``backend`` into ``out`` (see the module docstring)."""
    from bicl.training.runner import TrainingInterrupted

    records = [cell_record(p) for p in plans]
    finished: set[int] = set()
    diverged: dict[str, str] = {}
    failed: dict[str, str] = {}
    bar = GridProgress(plans, progress)
    t0 = time.perf_counter()
    backend.start()
    handles: dict[Any, int] = {}
    try:
        for i, p in enumerate(plans):
            if p.status not in TRAINS:
                continue
            handles[backend.submit(cell_block(p, out / p.cell.path), name=p.cell.path)] = i
            bar.message(
                f"[{i + 1}/{len(plans)}] {p.cell.path}: {p.status}"
                + (f" from episode {p.done_episodes}" if p.status == "resume" else "")
                + f" ({p.cell.runs} runs x {p.cell.episodes} episodes), on {backend.name}"
            )
        for handle, result, error in backend.as_completed(list(handles)):
            i = handles.pop(handle)
            p, record = plans[i], records[i]
            if error is not None:
                status = "failed"
                failed[p.cell.path], record["traceback"] = _failure(error)
                record["error"] = failed[p.cell.path]
            else:
                install_run_dir(out / p.cell.path, result.files, result.dirs)
                status = result.status
                if status == "diverged":
                    diverged[p.cell.path] = record["error"] = result.error
                record["wall_s"] = result.wall_s
                record["worker"] = f"{result.host}:{result.pid}"
            record["status"] = status if p.status != "resume" else f"resumed, {status}"
            finished.add(i)
            bar.finish_cell(p, record["wall_s"], status)
            _write_manifests(out, targets, [records[j] for j in sorted(finished)], settings)
    except KeyboardInterrupt:
        backend.cancel(list(handles))
        for i in handles.values():
            records[i]["status"] = "interrupted"
            finished.add(i)
        _write_manifests(out, targets, [records[j] for j in sorted(finished)], settings)
        bar.close()
        raise TrainingInterrupted(
            f"interrupted with {len(handles)} cells running on {backend.name}; the "
            f"{len(finished) - len(handles)} that finished are written"
        ) from None
    for i, p in enumerate(plans):  # now that every provider has finished
        if p.status == "reuse" and locate(p.cell, out, settings, same[p.cell.path]) is None:
            records[i]["status"] = "missing"  # its provider diverged or failed
        if p.status in ("done", "reuse"):
            bar.message(f"[{i + 1}/{len(plans)}] {p.cell.path}: {records[i]['status']}")
    bar.close()
    if records:
        _write_manifests(out, targets, records, settings)
    return GridResult(
        records=records, wall_s=time.perf_counter() - t0, diverged=diverged, failed=failed
    )
