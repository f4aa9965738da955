"""``bicl infoloss ENV``: how much of the optimiser's guards local observation can carry."""

from __future__ import annotations

import json

from bicl.analysis import optimum as opt
from bicl.analysis.observability import imitation_bound, observed_teammates
from bicl.commands.common import add_set_argument, console, make_env_from_args
from bicl.errors import BiclError, TooLargeError
from bicl.tasks.protocol import exact_space

#: the exact solve's limits here (route/N4_M4, 9.4 M pairs, fits; N5_M4 does not)
OPTIMUM_LIMITS = {"max_pairs": 10_000_000}


def add_parser(subparsers) -> None:
    """Register ``bicl infoloss``."""
    p = subparsers.add_parser(
        "infoloss",
        help="best achievable imitation of the optimiser's guards from local information",
        description=(
            "On the task's exact lattice, anchor joint states along the exact optimum's plan "
            "and random-team episodes; for each anchor and robot, redraw the teammates the "
            "robot does not observe and label every completion with the lower level's guards "
            "y*. The most frequent y* of a robot's completions is the best any local rule can "
            "do there: its accuracy, and the utility lost per step when each robot plays it "
            "alone (the R-Gap of the best imitation). Also fits the library's imitation "
            "networks to the completions. Compare observation models with --set (e.g. --set "
            "comm_neighbours=1, --set sensing_radius=8). See docs/observability.md."
        ),
    )
    p.add_argument("env", help="environment name, e.g. route/N5_M4* or graph/dense_3_10/0")
    add_set_argument(p)
    p.add_argument(
        "--fit-steps",
        type=int,
        default=1000,
        help="Adam steps fitting eta to the completions (0: skip; default 1000)",
    )
    p.add_argument("--episodes", type=int, default=8, help="random-team episodes (default 8)")
    p.add_argument("--draws", type=int, default=64, help="completions per anchor (default 64)")
    p.add_argument(
        "--no-optimum", action="store_true", help="random-team anchors only (no exact solve)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def measure(env, with_optimum: bool = True, fit_steps: int = 1000, **kw) -> dict:
    """The JSON-ready measurement of ``bicl infoloss`` for ``env`` (``kw``: episodes, draws)."""
    optimum, why = None, None
    if with_optimum:
        try:  # a minute, not hours: a larger instance is measured on random-team anchors only
            optimum = opt.exact_optimum(env, **OPTIMUM_LIMITS)
        except TooLargeError as err:
            why = str(err)
    bound = imitation_bound(env, optimum=optimum, fit_steps=fit_steps, **kw)
    return {
        "observed_teammates": observed_teammates(env),
        "with_optimum": optimum is not None,
        "optimum_skipped": why,
        **bound.to_dict(),
    }


def run(args) -> int:
    """Measure and print."""

    for flag, value, low in (
        ("--fit-steps", args.fit_steps, 0),
        ("--episodes", args.episodes, 1),
        ("--draws", args.draws, 1),
    ):
        if value < low:
            raise BiclError(f"{flag} must be >= {low}, got {value}")
    env = make_env_from_args(args.env, args.sets)
    if exact_space(env) is None:
        raise BiclError(f"{args.env} has no exact space (ExactSolvable: exact_space) to measure on")
    out = {
        "env": args.env,
        "sets": args.sets,
        **measure(
            env,
            not args.no_optimum,
            args.fit_steps,
            episodes=args.episodes,
            draws=args.draws,
        ),
    }
    if args.json:
        print(json.dumps(out))
        return 0
    from rich.table import Table

    seen = out["observed_teammates"]
    model = "sensing range" if seen is None else f"fixed network, {seen:g} teammates observed"
    table = Table(title=f"local imitation of y* on {args.env} ({model})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    anchors = "the optimum's plan and " if out["with_optimum"] else ""
    rows = [
        ("anchors (joint steps)", f"{out['anchors']} ({anchors}{args.episodes} random-team eps)"),
        ("completions per anchor and robot", f"{out['draws']}"),
        ("best local accuracy", f"{out['accuracy']:.4f}"),
        ("per robot", " ".join(f"{v:.3f}" for v in out["per_robot"])),
        ("anchors where y*_i is ambiguous", f"{out['ambiguous']:.3f}"),
        ("utility lost per step (best local guards)", f"{out['regret']:.4f}"),
    ]
    if out["trained_accuracy"] is not None:
        rows.append((f"eta fitted ({args.fit_steps} steps)", f"{out['trained_accuracy']:.4f}"))
    if out["optimum_skipped"]:
        rows.append(("optimum", f"skipped: {out['optimum_skipped']}"))
    for k, v in rows:
        table.add_row(k, v)
    console().print(table)
    return 0
