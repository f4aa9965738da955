"""The grid driver: run every cell of one or more targets into ``OUT/<target>/<cell>/``.

One cell = one :func:`bicl.experiments.runner.train` call = one vmapped, compiled program over the
cell's ``seeds x c`` runs. Before anything trains, every cell is classified (:func:`plan`):

* **done**: its directory holds a finished run with the requested settings (``config.json``
  matches and ``summary.json`` is at the requested episode count): skipped;
* **reuse**: another cell with the same training and a superset of its ``c`` values (e.g.
  ``fig-alignment/N4_M4`` and ``table1/N4_M4``; the Bi-CL ``c = 10`` cells of
  ``fig-route-baselines`` and Table I's five-``c`` cells) has finished, or runs earlier in this
  grid: its run directory serves this cell too, nothing trains;
* **resume**: a run with the requested settings stopped early (interrupted, or a smaller
  ``--episodes`` before): continued with :func:`bicl.experiments.runner.resume`, which ends
  bit-identical to an uninterrupted run;
* **new** (or **restart**: a directory left without any checkpoint): trained from scratch;
* **conflict**: the directory holds a run with *other* settings: an error before anything runs,
  unless ``force`` (then that run is replaced).

One progress bar covers the whole grid: its unit is the run-episode (episodes x runs of a
cell), so the ETA weighs a five-``c`` cell five times a one-``c`` cell. The runner runs silently
(``progress=False``); a thread reads the active cell's ``metrics.jsonl`` (rewritten atomically
after every evaluation interval) to move the bar. ``grid.json`` in each target folder records
what each cell did, with its wall time.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import datetime
import json
import os
import threading
import time
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from bicl.errors import BiclError
from bicl.experiments import runner
from bicl.experiments.progress import Progress
from bicl.experiments.rundir import RUN_FORMAT, atomic_write_json, to_jsonable
from bicl.experiments.scale.blocks import Block, install_run_dir, resume_block
from bicl.reproduce.experiments import NO_C, Cell, Settings
from bicl.reproduce.targets import Target, all_cells


@dataclasses.dataclass
class CellPlan:
    """What the grid does with one cell."""

    cell: Cell
    status: str  # done | reuse | resume | new | restart | conflict
    source: str  # the cell path (``<target>/<name>``) whose run directory serves it
    done_episodes: int = 0  # episodes already trained in ``source`` (resume)
    reason: str = ""

    @property
    def remaining(self) -> int:
        """Run-episodes still to train."""
        if self.status in ("done", "reuse"):
            return 0
        return (self.cell.episodes - self.done_episodes) * self.cell.runs


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(to_jsonable(value)))


def _read(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def mismatch(cell: Cell, config: dict) -> str | None:
    """Why the run described by ``config`` (its ``config.json``) is not ``cell``'s training, or
    None if it is (the episode budget aside: a shorter run can be extended)."""
    want = _jsonable(cell.train_kwargs())
    c = config.get("c") if isinstance(config, dict) else None
    if c is None and tuple(cell.c) == NO_C:
        c = want["c"]  # a baseline's run may record no c: it takes none
    try:
        have = {
            "env": config["env"]["name"],
            "algo": config["algo"]["name"],
            "c": c,
            "seeds": config["seeds"],
            "seed": config["seed"],
            "overrides": config["env"]["overrides"],
            "config": config.get("config_overrides", {}),
        }
    except (KeyError, TypeError):
        return "its config.json is not a bicl run configuration"
    for key, value in have.items():
        if value != want[key]:
            return f"{key} is {json.dumps(value)}, requested {json.dumps(want[key])}"
    return None


def run_state(cell: Cell, run_dir: Path) -> tuple[str, int, str]:
    """``(status, episodes done, reason)`` of ``run_dir`` for ``cell``: ``empty``, ``done``,
    ``partial`` (resumable), ``restart`` (ours but no checkpoint) or ``conflict``."""
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return "empty", 0, ""
    config = _read(run_dir / "config.json")
    if config is None:
        return "conflict", 0, "it is not a bicl run directory (no readable config.json)"
    why = mismatch(cell, config)
    if why is not None:
        return "conflict", 0, why
    summary = _read(run_dir / "summary.json")
    if summary is not None and summary.get("episodes") == cell.episodes:
        return "done", cell.episodes, ""
    latest = _read(run_dir / "checkpoints" / "latest.json")
    if latest is None:
        return "restart", 0, "no checkpoint yet"
    if config.get("format") != RUN_FORMAT:
        return "restart", 0, f"its checkpoints are of run-directory format {config.get('format')}"
    done = int(latest.get("episode", 0))
    if done > cell.episodes:
        return "conflict", done, f"it trained {done} episodes, more than the {cell.episodes} asked"
    return "partial", done, ""


def equivalents(cells: Sequence[Cell], candidates: Sequence[Cell]) -> dict[str, list[Cell]]:
    """For each of ``cells`` (by path), the other ``candidates`` whose run directory could serve
    it (:meth:`Cell.same_training`), in ``candidates`` order."""
    by_key: dict[str, list[Cell]] = {}
    for other in candidates:
        by_key.setdefault(other.settings_key, []).append(other)
    return {
        cell.path: [
            o
            for o in by_key.get(cell.settings_key, [])
            if o.path != cell.path and cell.same_training(o)
        ]
        for cell in cells
    }


def locate(
    cell: Cell, out: Path, settings: Settings, others: Sequence[Cell] | None = None
) -> Path | None:
    """The finished run directory that serves ``cell`` (its own, or an equivalent cell's), or
    None if there is none yet. ``others``: its equivalent cells (default: searched among
    :func:`bicl.reproduce.targets.all_cells`)."""
    if run_state(cell, out / cell.path)[0] == "done":
        return out / cell.path
    if others is None:
        others = equivalents([cell], all_cells(settings))[cell.path]
    for other in others:
        if run_state(other, out / other.path)[0] == "done":
            return out / other.path
    return None


def finished_cells(settings: Settings, out: Path) -> list[Cell]:
    """Every cell of every target that a finished run directory serves, in the report's order
    (the cells whose environments get extras)."""
    cells = all_cells(settings, groups=False)
    same = equivalents(cells, all_cells(settings))
    return [c for c in cells if locate(c, out, settings, same[c.path]) is not None]


def plan(targets: Sequence[Target], settings: Settings, out: Path, force: bool) -> list[CellPlan]:
    """Classify every cell of ``targets`` (see the module docstring); raises a
    :class:`BiclError` listing the conflicts unless ``force``. Writes nothing."""
    # a target's training groups first: they train the cells they serve
    grid = [c for t in targets for c in t.training_groups(settings) + t.cells(settings)]
    same = equivalents(grid, all_cells(settings))
    plans: list[CellPlan] = []
    conflicts = []
    for i, cell in enumerate(grid):
        status, done, why = run_state(cell, out / cell.path)
        if status == "done":
            plans.append(CellPlan(cell, "done", cell.path, done))
            continue
        provider = None
        for other in same[cell.path]:  # an equivalent finished cell anywhere under OUT
            if run_state(other, out / other.path)[0] == "done":
                provider = other.path
                break
        if provider is None:  # or one this grid trains earlier
            earlier = {p.cell.path for p in plans[:i] if p.status not in ("reuse", "conflict")}
            provider = next((o.path for o in same[cell.path] if o.path in earlier), None)
        if provider is not None:
            plans.append(CellPlan(cell, "reuse", provider, reason=f"runs of {provider}"))
        elif status == "partial":
            plans.append(CellPlan(cell, "resume", cell.path, done))
        elif status == "empty":
            plans.append(CellPlan(cell, "new", cell.path))
        elif status == "restart":
            plans.append(CellPlan(cell, "restart", cell.path, reason=why))
        elif force:
            plans.append(CellPlan(cell, "restart", cell.path, reason=f"--force: {why}"))
        else:
            plans.append(CellPlan(cell, "conflict", cell.path, reason=why))
            conflicts.append(f"{out / cell.path} ({why})")
    if conflicts:
        more = f" and {len(conflicts) - 1} more" if len(conflicts) > 1 else ""
        raise BiclError(
            f"{conflicts[0]}{more} holds a run with other settings; pass --force to replace "
            "such runs, or choose another --out"
        )
    return plans


# ---------------------------------------------------------------------------------------------
# progress


def _last_episode(metrics: Path) -> int | None:
    """The episode of the last row of a ``metrics.jsonl`` (None if unreadable)."""
    try:
        with open(metrics, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            lines = fh.read().decode("utf-8", "replace").strip().splitlines()
        return int(json.loads(lines[-1])["episode"]) if lines else None
    except (OSError, ValueError, KeyError, IndexError):
        return None


class GridProgress:
    """One :class:`bicl.experiments.progress.Progress` bar over the whole grid, in run-episodes.

    ``watch(plan, run_dir)`` starts a thread that follows the cell's ``metrics.jsonl``;
    ``finish_cell`` stops it and books the cell as complete.
    """

    def __init__(self, plans: Sequence[CellPlan], enabled: bool):
        self.total = sum(p.remaining for p in plans)
        self.n_cells = len(plans)
        self.booked = 0  # run-episodes of finished cells
        self.bar = Progress(enabled, self.total, label="reproduce", unit="run-episodes")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._logged = 0.0

    def message(self, text: str) -> None:
        self.bar.message(text)

    def watch(self, index: int, p: CellPlan, run_dir: Path) -> None:
        label = f"[{index + 1}/{self.n_cells}] {p.cell.path}"
        self.bar.describe(label)
        self.message(
            f"{label}: {p.status}"
            + (f" from episode {p.done_episodes}" if p.status == "resume" else "")
            + f" ({p.cell.runs} runs x {p.cell.episodes} episodes, {p.cell.env}, {p.cell.algo})"
        )
        self._stop.clear()

        def follow():
            while not self._stop.wait(1.0):
                ep = _last_episode(run_dir / "metrics.jsonl")
                if ep is None:
                    continue
                done = self.booked + max(0, ep - p.done_episodes) * p.cell.runs
                self.bar.update(done)
                if self.total and done - self._logged >= 0.05 * self.total:
                    self._logged = done
                    self.bar.log(f"  {p.cell.path}: episode {ep}/{p.cell.episodes}")

        if self.bar.mode != "off":
            self._thread = threading.Thread(target=follow, daemon=True)
            self._thread.start()

    def finish_cell(self, p: CellPlan, wall_s: float, status: str) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.booked += p.remaining
        self.bar.update(self.booked)
        self.message(f"  {p.cell.path}: {status} in {wall_s:.0f} s")

    def close(self) -> None:
        self._stop.set()
        self.bar.close()


# ---------------------------------------------------------------------------------------------
# running


@dataclasses.dataclass
class GridResult:
    """What :func:`run_grid` did: one record per cell (as in ``grid.json``), wall time, the
    cells that diverged and those that failed with an error (cell path -> one-line message)."""

    records: list[dict]
    wall_s: float
    diverged: dict[str, str]
    failed: dict[str, str] = dataclasses.field(default_factory=dict)


def _write_manifests(out: Path, targets: Sequence[Target], records: list[dict], settings) -> None:
    """``OUT/<target>/grid.json``: the settings and what each cell of this invocation did."""
    for t in targets:
        atomic_write_json(
            out / t.name / "grid.json",
            {
                "target": t.name,
                "settings": dataclasses.asdict(settings),
                "updated": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                "cells": [r for r in records if r["target"] == t.name],
            },
        )


#: the backend :func:`run_grid` trains on when given none (None: this process); set for a block
#: of code with :func:`use_backend`, which is how ``bicl reproduce --backend ray`` reaches the
#: grid through :func:`bicl.reproduce.reproduce`
_BACKEND: contextvars.ContextVar[Any] = contextvars.ContextVar("bicl_grid_backend", default=None)


@contextlib.contextmanager
def use_backend(backend: Any) -> Iterator[None]:
    """Within the block, :func:`run_grid` trains on ``backend`` (e.g. a
    :class:`bicl.experiments.scale.ray_backend.RayBackend`; None: in this process)."""
    token = _BACKEND.set(backend)
    try:
        yield
    finally:
        _BACKEND.reset(token)


def cell_record(p: CellPlan) -> dict:
    """The ``grid.json`` record of planned cell ``p`` before it runs (``wall_s`` 0)."""
    return {
        "target": p.cell.target,
        "cell": p.cell.name,
        "status": p.status,
        "source": p.source,
        "from_episode": p.done_episodes,
        "episodes": p.cell.episodes,
        "runs": p.cell.runs,
        "wall_s": 0.0,
    }


def run_grid(
    targets: Sequence[Target],
    settings: Settings,
    out: str | Path,
    *,
    force: bool = False,
    progress: bool = True,
    backend: Any = None,
) -> GridResult:
    """Train every cell of ``targets`` into ``out`` (see the module docstring).

    ``backend`` (default: :func:`use_backend`'s, else None = in this process) runs the cells
    elsewhere, as blocks: :func:`run_plans`, which writes the same run
    directories (``docs/scale.md``).

    A cell that diverges (``TrainingDiverged``) or fails with any other error is recorded (the
    error's traceback in ``grid.json``) and the grid goes on; running the command again retries
    it. Ctrl-C stops after saving the active cell's checkpoint (``TrainingInterrupted``
    propagates, naming the cell: running the same command again resumes it).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise BiclError(f"--out {out} exists and is not a directory")
    plans = plan(targets, settings, out, force)
    same = equivalents([p.cell for p in plans], all_cells(settings))
    # validate every cell before any trains: bad settings fail now, not after hours
    for p in plans:
        if p.status in ("new", "restart", "resume"):
            runner.resolve(**p.cell.train_kwargs())
    backend = backend if backend is not None else _BACKEND.get()
    if backend is not None:
        return run_plans(plans, targets, settings, out, same, backend, progress)
    bar = GridProgress(plans, progress)
    records: list[dict] = []
    diverged: dict[str, str] = {}
    failed: dict[str, str] = {}
    t0 = time.perf_counter()
    try:
        for i, p in enumerate(plans):
            run_dir = out / p.cell.path
            record = cell_record(p)
            records.append(record)
            if p.status in ("done", "reuse"):
                if p.status == "reuse" and locate(p.cell, out, settings, same[p.cell.path]) is None:
                    # its provider diverged or failed earlier in this grid: nothing serves it
                    record["status"] = "missing"
                bar.message(f"[{i + 1}/{len(plans)}] {p.cell.path}: {record['status']}")
                continue
            bar.watch(i, p, run_dir)
            c0 = time.perf_counter()
            status = "trained"
            try:
                if p.status == "resume":
                    runner.resume(run_dir, episodes=p.cell.episodes, progress=False)
                else:
                    run_dir.parent.mkdir(parents=True, exist_ok=True)
                    runner.train(
                        **p.cell.train_kwargs(),
                        out=run_dir,
                        force=p.status == "restart",
                        progress=False,
                    )
            except runner.TrainingDiverged as err:
                status = "diverged"
                diverged[p.cell.path] = str(err)
                record["error"] = str(err)
            except Exception as err:  # a fault in one cell must not cost the others
                status = "failed"
                first = str(err).strip().splitlines()[0] if str(err).strip() else ""
                failed[p.cell.path] = f"{type(err).__name__}: {first}"
                record["error"] = failed[p.cell.path]
                record["traceback"] = traceback.format_exc()
            except KeyboardInterrupt as err:
                record["status"] = "interrupted"
                record["wall_s"] = round(time.perf_counter() - c0, 2)
                if isinstance(err, runner.TrainingInterrupted):  # name the cell
                    raise runner.TrainingInterrupted(
                        f"{p.cell.path}: {err.message}", err.exit_code
                    ) from None
                raise
            record["wall_s"] = round(time.perf_counter() - c0, 2)
            record["status"] = status if p.status != "resume" else f"resumed, {status}"
            bar.finish_cell(p, record["wall_s"], status)
            _write_manifests(out, targets, records, settings)
    finally:
        bar.close()
        if records:
            _write_manifests(out, targets, records, settings)
    return GridResult(
        records=records, wall_s=time.perf_counter() - t0, diverged=diverged, failed=failed
    )


# ---- on a backend (``bicl reproduce --backend ray``) ------------------------------------------
# :func:`run_plans` is the backend's half of :func:`run_grid`, which has classified and
# validated every cell already. Every cell to train (new, restart, resume) is submitted at once,
# one block each; the backend runs as many at a time as the cluster holds. As each ends, the
# driver installs its run directory (:func:`bicl.experiments.scale.blocks.install_run_dir`) and
# rewrites ``grid.json``; cells served by another cell (``reuse``) are checked at the end, when
# their providers have finished. The records are those of the in-process grid, in the same
# order, plus ``worker`` (host:pid); ``wall_s`` is the worker's. Ctrl-C cancels the cells still
# running (a running cell starts again next time: its worker's progress is not kept) and keeps
# the finished ones.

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
        raise runner.TrainingInterrupted(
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
