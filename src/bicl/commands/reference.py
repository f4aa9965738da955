"""``bicl reference ENV``: returns of the naive and the random reference teams."""

from __future__ import annotations

import json

from bicl.analysis.optimum import known_optimum
from bicl.analysis.reference import reference
from bicl.commands.common import add_set_argument, console, make_env_from_args
from bicl.errors import BiclError


def add_parser(subparsers) -> None:
    """Register ``bicl reference``."""
    p = subparsers.add_parser(
        "reference",
        help="returns of the naive (greedy-guard) and uniformly random reference teams",
        description=(
            "Mean undiscounted, unshaped episode return (goal bonus included) of the naive team "
            "(best variant of env.naive_moves with greedy guards) and of a uniformly random team."
        ),
    )
    p.add_argument("env", help="environment name, e.g. route/N4_M4")
    add_set_argument(p)
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    p.add_argument("--episodes", type=int, default=30, help="episodes per team (default 30)")
    p.add_argument("--json", action="store_true", help="print one JSON line instead of a table")
    p.add_argument(
        "--no-optimum",
        action="store_true",
        help="skip the exact optimum unless it is in the shipped table (large instances take "
        "minutes to solve)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    """Compute and print the reference returns."""

    if args.episodes < 1:
        raise BiclError(f"--episodes must be >= 1, got {args.episodes}")
    env = make_env_from_args(args.env, args.sets)

    import jax

    known = known_optimum(env)
    result = {
        "env": args.env,
        **reference(env, jax.random.PRNGKey(args.seed), args.episodes, optimum=not args.no_optimum),
    }
    if args.no_optimum:
        result["optimum"] = known
    if args.json:
        print(json.dumps(result))
        return 0
    from rich.table import Table

    table = Table(
        title=f"reference teams on {args.env} ({args.episodes} episodes, seed {args.seed})"
    )
    table.add_column("team")
    table.add_column("return", justify="right")
    table.add_column("note")
    if result["naive"] is None:
        table.add_row("naive", "n/a", "the task defines no naive team")
    else:
        table.add_row(
            "naive", f"{result['naive']:.2f}", f"best variant: option {result['naive_option']}"
        )
    table.add_row("random", f"{result['random']:.2f}", "uniform moves, uniform feasible guards")
    opt = result.get("optimum")
    table.add_row(
        "optimum",
        "n/a" if opt is None else f"{opt:.2f}",
        "exact centralised optimum, "
        + (
            "from the shipped table"
            if known is not None
            else "skipped (--no-optimum)"
            if args.no_optimum
            else "n/a: too large, a random start, or the task has no exact_space()"
            if opt is None
            else "solved now"
        ),
    )
    console().print(table)
    return 0
