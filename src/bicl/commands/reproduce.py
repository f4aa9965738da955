"""``bicl reproduce``: the paper's tables and figures, one command each.

    bicl reproduce table1 [--seeds 3] [--episodes 6000] [--out runs/reproduce]
    bicl reproduce all --quick                      # a smoke run of every target
    bicl reproduce table2 --graphs 5                # 5 of the 15 frozen graphs per configuration
    bicl reproduce all --report-only                # rebuild the reports from finished cells
    bicl reproduce table2 --backend ray [--address HEAD:6379]   # one Ray task per cell

Running the same command again skips finished cells and resumes interrupted ones. Exit codes:
0 done; 1 a cell failed with an error (the rest ran; its traceback is in grid.json); 2 bad input
(one line, nothing written); 3 a cell diverged (the rest ran, the report leaves it out); 130
interrupted by Ctrl-C, 143 by SIGTERM (the active cell was checkpointed; run the command again).
"""

from __future__ import annotations

import os
from pathlib import Path

from bicl.errors import BiclError
from bicl.experiments.runner import TrainingInterrupted
from bicl.experiments.scale.cli import add_backend_arguments, backend_of
from bicl.reproduce import Settings, reproduce
from bicl.reproduce.run import use_backend
from bicl.reproduce.targets import choices


def add_parser(subparsers) -> None:
    """Register ``bicl reproduce``; its target choices are the registered target modules'
    (:func:`bicl.reproduce.targets.choices`)."""

    p = subparsers.add_parser(
        "reproduce",
        help="reproduce a table or figure of the paper (or all of them)",
        description="Train the cells of a paper table or figure (vmapped over seeds x c, "
        "resumable) and write CSV/JSON, tables (Markdown, LaTeX), figures, a marl-eval export "
        "and REPORT.md under --out. See docs/reproduce.md.",
    )
    p.add_argument("target", choices=choices(), help="what to reproduce")
    p.add_argument("--seeds", type=int, default=None, help="seeds per cell (default 3; quick 2)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per run (default: 6000 route, 10000 graph; quick 160)",
    )
    p.add_argument(
        "--graphs",
        type=int,
        default=None,
        help="frozen graphs per Table II configuration (default 15; quick 2)",
    )
    p.add_argument("--quick", action="store_true", help="a few-minute smoke version")
    p.add_argument(
        "--presets",
        nargs="+",
        default=None,
        metavar="PRESET",
        help="route presets of table1 / fig-route-baselines (default: N3_M3 N4_M4 N5_M4 N5_M4*)",
    )
    p.add_argument(
        "--graph-configs",
        nargs="+",
        default=None,
        metavar="CONFIG",
        help="Table II configurations, e.g. dense_3_10 (default: all eight)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="output folder (default runs/reproduce, quick: runs/reproduce-quick)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace cells whose folder holds a run with other settings (finished cells with "
        "the same settings are still kept)",
    )
    extras = p.add_mutually_exclusive_group()
    extras.add_argument(
        "--extras",
        dest="extras",
        action="store_true",
        default=None,
        help="compute the exact optimum, reference teams and env throughput (default: full runs)",
    )
    extras.add_argument("--no-extras", dest="extras", action="store_false")
    p.add_argument("--report-only", action="store_true", help="train nothing; rebuild the reports")
    p.add_argument("--no-progress", action="store_true", help="no progress bar / log lines")
    add_backend_arguments(p, "one cell")
    p.set_defaults(func=run)


def _compilation_cache() -> None:
    """Keep compiled programs across processes (a resumed grid then starts without
    recompiling): JAX_COMPILATION_CACHE_DIR if set, else ~/.cache/bicl-xla. Every program is
    kept, also the sub-second ones: a resume compiles dozens of them (halves its start)."""
    import jax

    if jax.config.jax_compilation_cache_dir:
        return
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(Path.home() / ".cache/bicl-xla")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)


def run(args) -> int:
    """Run ``bicl reproduce``; see the module docstring for the exit codes."""
    import sys

    for name in ("seeds", "episodes", "graphs"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise BiclError(f"--{name} must be >= 1, got {v}")
    if args.seed < 0:
        raise BiclError(f"--seed must be >= 0, got {args.seed}")
    settings = Settings(
        seeds=args.seeds,
        episodes=args.episodes,
        seed=args.seed,
        quick=args.quick,
        graphs=args.graphs,
        presets=tuple(p.replace("N5_M4s", "N5_M4*") for p in args.presets)
        if args.presets
        else None,
        graph_configs=tuple(args.graph_configs) if args.graph_configs else None,
    )
    out = args.out or ("runs/reproduce-quick" if args.quick else "runs/reproduce")
    backend = None if args.report_only else backend_of(args)  # before anything is written
    _compilation_cache()
    try:
        with use_backend(backend):
            result = reproduce(
                args.target,
                out,
                settings,
                force=args.force,
                progress=not args.no_progress,
                extras=args.extras,
                report_only=args.report_only,
            )
    except TrainingInterrupted as err:
        if backend is not None:  # no checkpoint of a running cell: it starts again
            sys.stderr.write(
                f"bicl: {err.message}; run the same bicl reproduce command again to continue\n"
            )
            return err.exit_code
        # the runner's own hint (bicl train --resume) would resume one cell, not the grid
        sys.stderr.write(
            f"bicl: {err.message.split(';')[0]}; checkpoint saved; run the same bicl reproduce "
            "command again to continue (finished cells are kept)\n"
        )
        return err.exit_code
    finally:
        if backend is not None:
            backend.shutdown()
    report = result["report"]
    if "REPORT.md" not in report:
        sys.stderr.write(f"bicl: nothing to report yet in {out}\n")
        return 0
    print(f"report: {report['REPORT.md']}")
    for name, res in report.items():
        if name != "REPORT.md":
            print(f"  {name}: {len(res.data)}/{res.n_cells} cells -> {Path(out) / name}/")
    print(f"wall time: {result['info']['wall_s']:.0f} s")
    grid = result["grid"]
    if grid is None:
        return 0
    for cell, msg in grid.failed.items():
        sys.stderr.write(f"bicl: {cell} failed: {msg} (traceback in its grid.json)\n")
    for cell, msg in grid.diverged.items():
        sys.stderr.write(f"bicl: {cell} diverged: {msg}\n")
    return 1 if grid.failed else 3 if grid.diverged else 0
