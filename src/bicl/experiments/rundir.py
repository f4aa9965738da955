"""The run directory of ``bicl train``: layout, atomic writes, metrics files, TensorBoard events
and orbax checkpoints.

Layout (every name below is created by the runner; nothing else in the directory is touched)::

    config.json          fully resolved configuration (what ``--resume`` rebuilds from)
    metrics.csv          one row per evaluation point per run
    metrics.jsonl        the same rows as JSON lines
    tb/                  TensorBoard event files, one sub-directory per run
    checkpoints/         orbax checkpoints ``ep_<episode>/state`` + ``ep_<episode>/history.json``,
                         and ``latest.json`` naming the newest complete one
    plots/               learning curves, an execution trajectory / drawing
    summary.json         final numbers (T-Reward mean and CI, R-Gap, params_sha256, ...)
    report.md            a short human-readable report

Every file is written to a temporary name in the same directory and moved into place with
``os.replace``, so a reader (or a crash) never sees half a file. A checkpoint becomes visible only
when ``latest.json`` is rewritten after orbax has finished, so an interrupted save leaves the
previous checkpoint in charge.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from bicl.errors import BiclError

# re-exported: the run directory's writers and readers live in bicl.files
from bicl.files import (  # noqa: F401
    atomic_write_json,
    atomic_write_text,
    check_out_dir,
    from_json_float,
    read_json,
    to_jsonable,
)

#: Version of the run-directory layout and of the checkpointed state's structure, written to
#: ``config.json`` as ``format``. Bump it whenever a run directory written before could no longer
#: be resumed as written (a new field in a learner or replay state, a renamed metric, another
#: layout of config.json). History:
#: 1 = up to bicl 0.1.0 of 2026-12 (some of these lack the replay buffer's ``ended`` field);
#: 2 = task capabilities, ``plots/execution.png`` for every task;
#: 3 = run identity per algorithm: a baseline's config.json, metrics and summary carry no ``c``.
RUN_FORMAT = 3

#: every entry the runner creates in a run directory (``--force`` removes exactly these)
RUN_ENTRIES: tuple[str, ...] = (
    "config.json",
    "metrics.csv",
    "metrics.jsonl",
    "tb",
    "checkpoints",
    "plots",
    "summary.json",
    "report.md",
)


def check_format(config: dict, where: str | os.PathLike) -> None:
    """Refuse a run directory whose ``config.json`` has another :data:`RUN_FORMAT` (one line
    naming both versions), before any of its checkpoints is read."""
    found = config.get("format") if isinstance(config, dict) else None
    if found != RUN_FORMAT:
        raise BiclError(
            f"{where} is a run directory of format {found} and this bicl reads format "
            f"{RUN_FORMAT}; resume it with the bicl that wrote it, or train it again (--force)"
        )


# ---------------------------------------------------------------------------------------------
# the directory itself


def check_new_run_dir(out: str | os.PathLike, force: bool) -> Path:
    """Validate ``out`` for a new run without creating anything (:func:`bicl.files.
    check_out_dir`)."""
    return check_out_dir(out, force, "reuse it, or --resume it")


def prepare_run_dir(path: Path) -> None:
    """Create ``path`` and remove the entries a previous run left there (only ``RUN_ENTRIES``,
    so a stale checkpoint or event file can never be mistaken for the new run's)."""
    path.mkdir(parents=True, exist_ok=True)
    for name in RUN_ENTRIES:
        entry = path / name
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        elif entry.exists() or entry.is_symlink():
            entry.unlink()


# ---------------------------------------------------------------------------------------------
# metrics files

#: column order of metrics.csv (metrics not listed here follow in sorted order)
LEADING_COLUMNS: tuple[str, ...] = (
    "run",
    "seed_index",
    "c",
    "env",
    "episode",
    "rl_reward",
    "t_reward",
    "r_gap",
    "c_k",
)
TRAILING_COLUMNS: tuple[str, ...] = ("train_return", "episode_length", "wall_s")


def metric_rows(history: Sequence[dict], run_info: Sequence[dict]) -> list[dict]:
    """One row per evaluation point per run from the history (a run's identity first)."""
    rows = []
    for point in history:
        for r, info in enumerate(run_info):
            row = {**info, "episode": int(point["episode"])}
            row.update({k: v[r] for k, v in point["metrics"].items() if k != "episode"})
            row["wall_s"] = point["wall_s"]
            rows.append(row)
    return rows


def columns_of(rows: Sequence[dict]) -> list[str]:
    """Stable column order for ``rows``: leading columns, losses (sorted), trailing columns."""
    keys: set[str] = set()
    for row in rows:
        keys.update(row)
    lead = [k for k in LEADING_COLUMNS if k in keys]
    trail = [k for k in TRAILING_COLUMNS if k in keys]
    middle = sorted(keys - set(lead) - set(trail))
    return lead + middle + trail


def write_metrics(run_dir: Path, rows: Sequence[dict]) -> None:
    """(Re)write ``metrics.csv`` and ``metrics.jsonl`` from all rows (a missing value is an empty
    CSV cell and a JSON ``null``; e.g. losses at episode 0, before any update)."""
    cols = columns_of(rows)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for row in rows:
        writer.writerow(["" if row.get(k) is None else _csv_value(row[k]) for k in cols])
    atomic_write_text(run_dir / "metrics.csv", buf.getvalue())
    lines = [json.dumps(to_jsonable({k: row.get(k) for k in cols})) for row in rows]
    atomic_write_text(run_dir / "metrics.jsonl", "".join(line + "\n" for line in lines))


def _csv_value(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)  # shortest exact form
    return str(v)


def read_metrics_jsonl(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``metrics.jsonl`` file."""
    with open(path, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]


# ---------------------------------------------------------------------------------------------
# TensorBoard


class TensorBoard:
    """One tensorboardX writer per run in ``tb/<run label>/``, scalars ``eval/*``, ``train/*``."""

    def __init__(self, root: Path, labels: Sequence[str]):
        from tensorboardX import SummaryWriter  # lazy: readers of run directories skip it

        self.writers = [SummaryWriter(logdir=str(root / label)) for label in labels]

    def add(self, episode: int, per_run: Sequence[dict]) -> None:
        """Write one evaluation point: ``per_run[r]`` maps metric name -> value (None skipped)."""
        for writer, metrics in zip(self.writers, per_run, strict=True):
            for name, value in metrics.items():
                if value is None:
                    continue
                group = "eval" if name in ("rl_reward", "t_reward", "r_gap") else "train"
                writer.add_scalar(f"{group}/{name}", value, episode)
            writer.flush()

    def close(self) -> None:
        for writer in self.writers:
            writer.close()


# ---------------------------------------------------------------------------------------------
# checkpoints


def checkpoint_name(episode: int) -> str:
    """Folder name of the checkpoint taken at ``episode`` (zero-padded so names sort)."""
    return f"ep_{episode:09d}"


class Checkpoints:
    """Orbax checkpoints of the batched run state plus the metrics history up to that point.

    ``save`` writes ``<name>/state`` (orbax, waited for), then ``<name>/history.json``, then
    ``latest.json``; only then are older checkpoints beyond ``keep`` deleted.
    """

    def __init__(self, root: Path, keep: int = 2):
        self.root, self.keep = Path(root), max(1, int(keep))

    def latest(self) -> dict | None:
        """The ``latest.json`` record (``name``, ``episode``, ``eval_points``) or None."""
        path = self.root / "latest.json"
        if not path.exists():
            return None
        return read_json(path, "checkpoint index")

    def save(self, runs: Any, history: list[dict], episode: int) -> Path:
        """Checkpoint ``runs`` (a pytree of arrays) with ``history`` taken at ``episode``."""
        import orbax.checkpoint as ocp  # lazy: a second to import, needed only here

        name = checkpoint_name(episode)
        folder = self.root / name
        if folder.exists():  # a leftover of an interrupted save of this very episode
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        ckptr = ocp.StandardCheckpointer()
        try:
            ckptr.save((folder / "state").absolute(), runs)
            ckptr.wait_until_finished()
        finally:
            ckptr.close()
        atomic_write_json(folder / "history.json", history)
        atomic_write_json(
            self.root / "latest.json",
            {"name": name, "episode": int(episode), "eval_points": len(history)},
        )
        self._prune(keep_name=name)
        return folder

    def _prune(self, keep_name: str) -> None:
        names = sorted(p.name for p in self.root.iterdir() if p.is_dir() and p.name != keep_name)
        for old in names[: max(0, len(names) - (self.keep - 1))]:
            shutil.rmtree(self.root / old, ignore_errors=True)

    def restore(self, target: Any) -> tuple[Any, list[dict], dict]:
        """Restore the latest checkpoint into ``target``'s structure and dtypes (an abstract
        tree, e.g. ``jax.eval_shape`` of the initial runs); returns (runs, history, record).

        ``latest.json`` may only name a checkpoint folder of this run directory. When the
        newest checkpoint cannot be read, the older kept ones are tried, newest first (one
        line on stderr says so); the record then describes the one restored."""
        record = self.latest()
        if record is None:
            raise BiclError(f"no checkpoint in {self.root}; nothing to resume")
        name = record.get("name") if isinstance(record, dict) else None
        if not isinstance(record, dict) or type(record.get("episode")) is not int:
            raise BiclError(f"{self.root / 'latest.json'} has no integer 'episode'")
        if not isinstance(name, str) or not _CHECKPOINT_NAME.fullmatch(name):
            raise BiclError(
                f"{self.root / 'latest.json'} names {name!r}, not a checkpoint of this run "
                "directory (ep_ and nine digits)"
            )
        older = sorted(
            (p.name for p in self.root.iterdir() if _CHECKPOINT_NAME.fullmatch(p.name)),
            reverse=True,
        )
        candidates = [name] + [n for n in older if n < name]
        first_error = None
        for candidate in candidates:
            try:
                runs, history = self._restore_one(self.root / candidate, target)
            except BiclError as err:
                first_error = first_error or err
                continue
            if candidate != name:
                sys.stderr.write(
                    f"bicl: {first_error}; continuing from the previous checkpoint {candidate}\n"
                )
                record = {
                    "name": candidate,
                    "episode": int(history[-1]["episode"]) if history else 0,
                    "eval_points": len(history),
                }
            return runs, history, record
        raise first_error

    @staticmethod
    def _restore_one(folder: Path, target: Any) -> tuple[Any, list[dict]]:
        import orbax.checkpoint as ocp  # lazy, as in save

        history = read_json(folder / "history.json", "checkpoint history")
        check_history(history, folder / "history.json")
        ckptr = ocp.StandardCheckpointer()
        try:
            runs = ckptr.restore((folder / "state").absolute(), target)
        except Exception as err:  # orbax and tensorstore raise many kinds on damaged files
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise BiclError(f"cannot restore checkpoint {folder}: {first}") from None
        finally:
            ckptr.close()
        return runs, history


def check_history(history: Any, where: Path) -> None:
    """Refuse (one line) a metrics history that is not a list of evaluation points, each with
    an integer ``episode``, a number ``wall_s`` and ``metrics``: name -> one number per run."""
    ok = isinstance(history, list) and bool(history)
    for point in history if ok else ():
        metrics = point.get("metrics") if isinstance(point, dict) else None
        ok = (
            type(point.get("episode")) is int
            and isinstance(point.get("wall_s"), int | float)
            and isinstance(metrics, dict)
            and all(
                isinstance(v, list)
                and all(isinstance(x, int | float) or x in ("nan", "inf", "-inf") for x in v)
                for v in metrics.values()
            )
        )
        if not ok:
            break
    if not ok:
        raise BiclError(f"{where} is not a metrics history (a list of evaluation points)")


#: a checkpoint folder's name (:func:`checkpoint_name`)
_CHECKPOINT_NAME = re.compile(r"ep_\d{9}")


def run_labels(run_info: Iterable[dict]) -> list[str]:
    """Folder-friendly labels ``run00_seed0_c10`` of the runs (a baseline's: ``run00_seed0``)."""
    return [
        f"run{r['run']:02d}_seed{r['seed_index']}" + (f"_c{r['c']:g}" if "c" in r else "")
        for r in run_info
    ]
