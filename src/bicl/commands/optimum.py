"""``bicl optimum ENV``: the exact centralised optimum of an instance and its trajectory."""

from __future__ import annotations

import json

from bicl.analysis import optimum as opt
from bicl.analysis.executable import MAX_NODES, best_executable
from bicl.analysis.optimum import MAX_EVALS, MAX_PAIRS, MAX_STATES
from bicl.commands.common import add_set_argument, console, make_env_from_args
from bicl.errors import BiclError, TooLargeError
from bicl.experiments.optimum_plots import plot_optimum


def add_parser(subparsers) -> None:
    """Register ``bicl optimum``."""

    p = subparsers.add_parser(
        "optimum",
        help="exact best team return (dynamic programming over joint states) and its trajectory",
        description=(
            "Exact centralised optimum from the reset state: backward induction over "
            "symmetry-reduced joint states with the exact guard argmax in every step. Route: "
            "over integer velocities 0..floor(v_max) (continuous or negative velocities could "
            "do slightly better); graph: over every valid move. Instances beyond the limits "
            "are refused with an error naming their size."
        ),
    )
    p.add_argument("env", help="environment name, e.g. route/N4_M4 or graph/dense_3_10/0")
    add_set_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--plot", metavar="PATH", help="draw the optimal trajectory to PATH (.png)")
    p.add_argument("--max-states", type=int, default=MAX_STATES, help="joint-state limit")
    p.add_argument("--max-pairs", type=int, default=MAX_PAIRS, help="state-move pair limit")
    p.add_argument(
        "--max-evals", type=int, default=MAX_EVALS, help="utility-evaluation limit (pairs x K^n)"
    )
    p.add_argument(
        "--executable",
        action="store_true",
        help=(
            "also the best plan a team of memoryless decentralised policies can play from the "
            "task's observations (branch and bound; docs/quality.md)"
        ),
    )
    p.add_argument(
        "--max-nodes",
        type=int,
        default=None,
        help="node budget of the --executable search (default 200000); beyond it an interval",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    """Compute, print and optionally draw the exact optimum."""

    if args.max_nodes is not None and not args.executable:
        raise BiclError("--max-nodes needs --executable")
    if args.max_nodes is not None and args.max_nodes < 1:
        raise BiclError(f"--max-nodes must be >= 1, got {args.max_nodes}")
    env = make_env_from_args(args.env, args.sets)

    limits = {
        "max_states": args.max_states,
        "max_pairs": args.max_pairs,
        "max_evals": args.max_evals,
    }
    shipped, tables = False, None
    try:
        # with --executable, one solve that also keeps the value tables the search bounds by
        if args.executable:
            res, tables = opt.optimum_with_values(env, **limits)
        else:
            res = opt.exact_optimum(env, **limits)
    except TooLargeError as err:
        # beyond these limits: the shipped table's plan, if it holds one (solved beyond them)
        res = opt.shipped_optimum(env)
        if res is None:
            raise
        if args.executable:  # the search bounds by the DP's value tables, which ship nowhere
            raise TooLargeError(f"{err}; --executable needs it solved here") from None
        shipped = True
    exe = None
    if args.executable:
        exe = best_executable(env, max_nodes=args.max_nodes or MAX_NODES, solved=(res, tables))
    plot = None
    if args.plot:
        drawn = plot_optimum(env, res, args.plot)
        plot = None if drawn is None else str(drawn)
    if args.json:
        extra = {} if exe is None else {"executable": exe.to_dict()}
        out = {"env": args.env, **res.to_dict(), "shipped": shipped, "plot": plot, **extra}
        print(json.dumps(out))
        return 0
    from rich.table import Table

    table = Table(title=f"exact optimum of {args.env}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("team return", f"{res.team_return:.4f}"),
        ("steps", f"{res.steps}" + ("" if res.terminated else " (truncated)")),
        ("action set", res.action_set),
        ("joint states", f"{res.n_states:,}" + (" (sorted)" if res.symmetric else "")),
        ("state-move pairs", f"{res.n_pairs:,}"),
        ("utility evaluations", f"{res.n_evals:,}"),
        ("backups", f"{res.backups}"),
        ("time", f"{res.wall_s:.1f} s" + (" (the shipped plan's solve)" if shipped else "")),
        ("DP tables", f"{res.table_bytes / 2**20:.1f} MiB"),
        ("peak memory (process)", f"{res.peak_rss_bytes / 2**20:.0f} MiB"),
    ]
    if shipped:
        rows.append(("source", "plan from the shipped table (solved beyond these limits)"))
    if exe is not None:
        value = (
            f"{exe.team_return:.4f}"
            if exe.exact
            else (f"{exe.team_return:.4f} .. {exe.upper_bound:.4f} (budget reached)")
        )
        rows += [
            ("best executable from local observations", value),
            ("what the observation costs", f"{exe.observation_cost:.4f}"),
            ("executable plan steps", f"{exe.steps}"),
            ("search nodes", f"{exe.nodes:,}"),
        ]
    if plot:
        rows.append(("plot", plot))
    for k, v in rows:
        table.add_row(k, v)
    console().print(table)
    return 0
