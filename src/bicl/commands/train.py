"""``bicl train``: train Bi-CL (or another registered algorithm) into a run directory.

    bicl train --env route/N3_M3 --c 10 --seeds 3 --episodes 6000 --out runs/n3
    bicl train --env route/N4_M4 --c 0 1 5 10 50 --seeds 3 --out runs/table1 \\
        --set v_max=2 --config eval_every=400 --config ddpg.actor_lr=5e-4
    bicl train --env graph/dense_3_10/0 --algo qmix --seeds 3 --out runs/qmix   # no --c
    bicl train --resume runs/n3 [--episodes 8000]
    bicl train --env route/N3_M3 --c 0 10 --out runs/n3 --backend ray [--address HEAD:6379]

Exit codes: 0 done; 2 bad input (one line, nothing written); 3 training diverged (NaN/inf; the
last good checkpoint is kept); 130 interrupted by Ctrl-C, 143 by SIGTERM (a checkpoint was saved;
resume it).
"""

from __future__ import annotations

import re
import sys
from typing import Any

from bicl.commands.common import add_set_argument, console, parse_key_values, parse_overrides
from bicl.errors import BiclError
from bicl.experiments.config import c_grid
from bicl.experiments.report import rich_table
from bicl.experiments.runner import TrainingDiverged, TrainingInterrupted, resume, train
from bicl.experiments.scale.cli import add_backend_arguments, backend_of

_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


def parse_config(items: list[str] | None) -> dict[str, Any]:
    """Parse ``--config key=value`` items; keys may be dotted (``ddpg.actor_lr``), values are
    JSON when they parse, else strings. Malformed or repeated keys are a ``BiclError``."""
    return parse_key_values(items, "--config", lambda k: bool(_DOTTED.match(k)), "a (dotted) name")


def add_parser(subparsers) -> None:
    """Register ``bicl train``."""
    p = subparsers.add_parser(
        "train",
        help="train Bi-CL into a run directory (or --resume one)",
        description="Train every run (Bi-CL: each (seed, c) pair; a baseline: each seed) in one "
        "vmapped program; writes config, metrics "
        "(CSV, JSONL, TensorBoard), checkpoints, plots, summary.json and report.md to --out.",
    )
    p.add_argument("--env", help="environment name, e.g. route/N3_M3 or graph/sparse_3_10/0")
    p.add_argument("--algo", default=None, help="algorithm (default bicl)")
    p.add_argument(
        "--c",
        type=float,
        nargs="+",
        default=None,
        metavar="C",
        help="Bi-CL's alignment penalty scale; several values make a grid (default 10); "
        "baselines take none",
    )
    p.add_argument("--seeds", type=int, default=None, help="seeds per c (default 3)")
    p.add_argument("--seed", type=int, default=None, help="base PRNG seed (default 0)")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="training episodes per run, a multiple of eval_every (default 6000); with "
        "--resume: the new total",
    )
    p.add_argument("--out", help="run directory (new or empty unless --force)")
    add_set_argument(p)
    p.add_argument(
        "--config",
        dest="configs",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="training setting: n_envs, eval_every, eval_episodes, gamma, batch_size, "
        "buffer_size, warmup, penalty_rate, h, checkpoint_every, keep_checkpoints, or a "
        "dotted algorithm field (ddpg.actor_lr); repeatable",
    )
    p.add_argument("--force", action="store_true", help="reuse a non-empty --out")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR")
    p.add_argument(
        "--trust-code",
        action="store_true",
        help="run the user task (FILE.py:FACTORY or module:FACTORY) the run directory names; "
        "its code runs (refused without this flag)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar or log lines")
    add_backend_arguments(p, "the plan (one block)")
    p.set_defaults(func=run)


def _print_outcome(results) -> None:
    con = console()
    con.print(rich_table(results.summary))
    out = results.out
    con.print(f"report:  {out / 'report.md'}", highlight=False, soft_wrap=True)
    for rel in results.summary["plots"].values():
        con.print(f"plot:    {out / rel}", highlight=False, soft_wrap=True)
    con.print(
        f"summary: {out / 'summary.json'}  (params_sha256 {results.params_sha256[:16]}...)",
        highlight=False,
        soft_wrap=True,
    )


def run(args) -> int:
    """Run ``bicl train``; see the module docstring."""
    progress = not args.no_progress
    backend = backend_of(args)  # a missing Ray fails here, before anything is written
    try:
        if args.resume is not None:
            extra = [
                flag
                for flag, value in (
                    ("--env", args.env),
                    ("--algo", args.algo),
                    ("--c", args.c),
                    ("--seeds", args.seeds),
                    ("--seed", args.seed),
                    ("--out", args.out),
                    ("--set", args.sets),
                    ("--config", args.configs),
                    ("--force", args.force),
                )
                if value
            ]
            if extra:
                raise BiclError(
                    f"--resume continues a run with its own configuration; {extra[0]} is not "
                    "allowed with it (only --episodes, --no-progress)"
                )
            results = resume(
                args.resume,
                episodes=args.episodes,
                progress=progress,
                backend=backend,
                trust_code=args.trust_code,
            )
        else:
            if not args.env:
                raise BiclError("--env is required (or --resume DIR)")
            if not args.out:
                raise BiclError("--out is required")
            algo = args.algo or "bicl"
            # strict here: the API still reads a baseline's c = 0 as "no c" (older callers)
            c_grid(algo, args.c, zero_means_none=False)
            results = train(
                args.env,
                algo,
                out=args.out,
                c=args.c,
                seeds=args.seeds if args.seeds is not None else 3,
                seed=args.seed if args.seed is not None else 0,
                episodes=args.episodes if args.episodes is not None else 6000,
                overrides=parse_overrides(args.sets),
                config=parse_config(args.configs),
                force=args.force,
                progress=progress,
                backend=backend,
            )
    except TrainingDiverged as err:
        sys.stderr.write(f"bicl: error: {err}\n")
        return 3
    except TrainingInterrupted as err:
        sys.stderr.write(f"bicl: {err}\n")
        return err.exit_code
    finally:
        if backend is not None:
            backend.shutdown()
    _print_outcome(results)
    return 0
