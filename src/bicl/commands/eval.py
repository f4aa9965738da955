"""``bicl eval DIR``: re-run decentralised execution (greedy moves + greedy imitation guards, no
optimiser) from a run directory's latest checkpoint and print T-Reward per run and mean.

Writes nothing. ``--json`` prints the numbers as one JSON object instead of a table.
"""

from __future__ import annotations

import json

from rich.table import Table

from bicl.commands.common import console
from bicl.experiments.runner import evaluate_run_dir


def add_parser(subparsers) -> None:
    """Register ``bicl eval``."""
    p = subparsers.add_parser(
        "eval", help="T-Reward of a run directory's checkpoint (decentralised execution)"
    )
    p.add_argument("dir", help="run directory written by bicl train")
    p.add_argument("--episodes", type=int, default=30, help="executions per run (30)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the executions (0)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument(
        "--trust-code",
        action="store_true",
        help="run the user task (FILE.py:FACTORY or module:FACTORY) the run directory names; "
        "its code runs (refused without this flag)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``bicl eval``; see the module docstring."""
    res = evaluate_run_dir(
        args.dir, episodes=args.episodes, seed=args.seed, trust_code=args.trust_code
    )
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    # a run's identity beyond its seed: c (Bi-CL) and env (a group); a baseline's runs have no c
    ident = [k for k in ("env", "c") if k in res["runs"][0]]

    def cells(entry: dict) -> list[str]:
        return [entry[k] if k == "env" else f"{entry[k]:g}" for k in ident]

    table = Table(
        title=f"T-Reward of {res['out']} ({res['env']}, episode {res['episode']}, "
        f"{res['eval_episodes']} decentralised executions per run)",
        title_justify="left",
    )
    for col in ("run", "seed index", *ident, "T-Reward"):
        table.add_column(col, justify="right")
    for r in res["runs"]:
        table.add_row(str(r["run"]), str(r["seed_index"]), *cells(r), f"{r['t_reward']:.2f}")
    for e in res.get("per_c", [res]):
        lo, hi = e["t_reward_ci95"]
        row = cells(e) if "per_c" in res else [""] * len(ident)
        table.add_row(
            "mean", "", *row, f"{e['t_reward_mean']:.2f} [{lo:.2f}, {hi:.2f}]", style="bold"
        )
    console().print(table)
    return 0
