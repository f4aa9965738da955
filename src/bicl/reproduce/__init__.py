"""``bicl reproduce``: the paper's tables and figures as declarative grids of training cells.

* :mod:`bicl.reproduce.targets`: one module per target (``table1``, ``fig-alignment``,
  ``fig-route-baselines``, ``table2``) with its paper numbers, cells, tables, figures and claims;
  the registry, the command line's choices and the report's order come from these modules;
* :mod:`bicl.reproduce.experiments`: the settings and cells the targets share;
* :mod:`bicl.reproduce.run`: the grid driver (skip finished cells, resume interrupted ones,
  reuse equivalent ones, one progress bar);
* :mod:`bicl.reproduce.extras`: the exact optimum, reference teams and env throughput per
  environment, computed here by :func:`reproduce` and handed to the report;
* :mod:`bicl.reproduce.report`: per-cell CSV/JSON, each target's files, a marl-eval export and
  ``REPORT.md`` with our numbers beside the paper's (numbers from :mod:`~bicl.reproduce.cells`,
  formats from :mod:`~bicl.reproduce.tables`, verdicts from :mod:`~bicl.reproduce.claims`).

:func:`reproduce` runs a target end to end; ``docs/reproduce.md`` describes everything.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import sys
import time
from pathlib import Path
from typing import Any

from bicl.experiments.rundir import atomic_write_json
from bicl.reproduce.experiments import QUICK, Settings
from bicl.reproduce.extras import compute_extras
from bicl.reproduce.report import build_report, check_report_is_ours
from bicl.reproduce.run import finished_cells, run_grid
from bicl.reproduce.targets import TARGETS, Target, check_algorithms, choices, order, targets_of

__all__ = ["QUICK", "TARGETS", "Settings", "Target", "choices", "order", "reproduce"]


def reproduce(
    target: str = "all",
    out: str | Path = "runs/reproduce",
    settings: Settings | None = None,
    *,
    force: bool = False,
    progress: bool = True,
    extras: bool | None = None,
    report_only: bool = False,
    command: str | None = None,
    backend: Any = None,
) -> dict[str, Any]:
    """Run ``target`` (a target name or ``all``) into ``out`` and write its report.

    ``extras`` (exact optimum, reference teams, env throughput per environment; computed here for
    every cell with results, cached in ``OUT/extras.json``, then handed to the report) default to
    on for full runs and off for ``quick`` ones, which use the cache as it stands;
    ``report_only`` trains nothing and rebuilds the reports from the cells already there;
    ``backend`` trains the cells elsewhere (a ``bicl.experiments.scale.ray_backend.RayBackend``,
    `docs/scale.md`; None: in this process).
    Returns ``{"grid": GridResult | None, "report": build_report's result, "info": the
    invocation record}``. Raises ``BiclError`` for bad input or missing algorithms before
    anything is written.
    """
    settings = settings or Settings()
    targets = targets_of(target)
    for t in targets:  # build the cells now: bad settings fail before anything is written
        t.cells(settings)
    out = Path(out)
    check_report_is_ours(out, force)
    started = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    t0 = time.perf_counter()
    grid = None
    if not report_only:
        check_algorithms(targets)
        grid = run_grid(targets, settings, out, force=force, progress=progress, backend=backend)
    info = {
        "command": command or " ".join(["bicl", *sys.argv[1:]]),
        "target": target,
        "settings": dataclasses.asdict(settings),
        "started": started,
        "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "wall_s": round(time.perf_counter() - t0, 2),
        "cells": None if grid is None else grid.records,
    }
    if out.is_dir():
        log_path = out / "reproduce.json"
        try:
            log = json.loads(log_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            log = []
        atomic_write_json(log_path, [*log, info])
    else:
        return {"grid": grid, "report": {}, "info": info}
    if (not settings.quick) if extras is None else extras:
        extra = compute_extras(finished_cells(settings, out), out)
    else:
        extra = None  # the cache as it stands
    report = build_report(
        out,
        settings,
        targets=targets,
        extras=extra,
        run_info=info,
        diverged=None if grid is None else {**grid.diverged, **grid.failed},
    )
    info["wall_s"] = round(time.perf_counter() - t0, 2)  # with the report
    return {"grid": grid, "report": report, "info": info}
