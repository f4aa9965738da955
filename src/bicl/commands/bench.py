"""``bicl bench TARGET``: throughput benchmarks.

Each target is one entry of ``TARGETS``: ``name -> Benchmark(help, default_env, add_arguments, run,
rows)``. ``run(env, args) -> dict`` measures, ``rows(result) -> [(label, value), ...]`` formats
the table; ``--json`` prints the dict as one line. A new target (``train``, a team-size scaling
table for the solver, ...) is one more entry.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from bicl.analysis.throughput import bench_env
from bicl.bench.group import bench_group
from bicl.bench.scale import bench_scale
from bicl.bench.solver import bench_solver
from bicl.bench.solver_scaling import solver_scaling
from bicl.bench.sweep import bench_sweep
from bicl.bench.train import bench_train
from bicl.commands.common import add_set_argument, console, make_env_from_args, parse_overrides
from bicl.errors import BiclError


@dataclass(frozen=True)
class Benchmark:
    """One ``bicl bench`` target."""

    help: str
    default_env: str
    add_arguments: Callable[[Any], None]
    run: Callable[[Any, Any], dict]
    rows: Callable[[dict], list[tuple[str, str]]]


def _env_args(p) -> None:
    p.add_argument("--batch", type=int, default=1024, help="environments per batch (1024)")
    p.add_argument("--steps", type=int, default=200, help="steps per jitted call (200)")
    p.add_argument("--reps", type=int, default=7, help="timed repetitions (7)")


def _env_run(env, args) -> dict:

    return bench_env(env, batch=args.batch, steps=args.steps, reps=args.reps)


def _env_rows(r: dict) -> list[tuple[str, str]]:
    return [
        (f"bicl, jitted, batch {r['batch']}", f"{r['jax_steps_per_s']:,.0f} steps/s"),
        ("Python/NumPy reference, one env", f"{r['reference_steps_per_s']:,.0f} steps/s"),
        ("ratio", f"{r['ratio']:.1f}x"),
        ("ratio per CPU-second (robust to other load)", f"{r['cpu_ratio']:.1f}x"),
    ]


def _solver_args(p) -> None:
    p.add_argument("--batch", type=int, default=1024, help="states per batch (1024)")
    p.add_argument("--reps", type=int, default=10, help="timed repetitions (10)")
    p.add_argument(
        "--no-reference", action="store_true", help="skip the plain-enumeration reference"
    )


def _solver_run(env, args) -> dict:

    return bench_solver(env, batch=args.batch, reps=args.reps, reference=not args.no_reference)


def _solver_rows(r: dict) -> list[tuple[str, str]]:
    rows = [
        (f"exact solve_guards, batch {r['batch']}", f"{r['solves_per_s']:,.0f} solves/s"),
        ("  per CPU-second", f"{r['solves_per_cpu_s']:,.0f} solves/s"),
    ]
    if "reference_solves_per_s" in r:
        rows += [
            (
                "plain enumeration of all joint guards",
                f"{r['reference_solves_per_s']:,.0f} solves/s",
            ),
            ("ratio", f"{r['ratio']:.1f}x"),
            ("max |value difference|", f"{r['max_abs_value_diff']:.2e}"),
        ]
    return rows


def _scaling_args(p) -> None:
    p.add_argument(
        "--sizes", default="5,10,20,32,64", help="comma-separated team sizes (5,10,20,32,64)"
    )
    p.add_argument("--batch", type=int, default=256, help="states per team size (256)")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions (3)")


def _scaling_run(env, args) -> dict:
    try:
        sizes = tuple(int(v) for v in args.sizes.split(","))
    except ValueError:
        raise BiclError(f"--sizes must be comma-separated integers, got {args.sizes!r}") from None
    rows = solver_scaling(
        sizes, args.env, batch=args.batch, reps=args.reps, overrides=parse_overrides(args.sets)
    )
    return {"rows": rows}


def _scaling_rows(r: dict) -> list[tuple[str, str]]:
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    return [
        (
            f"{row['n_robots']} robots (K^n = {row['combos']:.3g}, auto: {row['auto']})",
            f"approx {row['approx_solves_per_s']:,.0f}/s, exact "
            f"{f(row['exact_solves_per_s'], ',.0f')}/s, gap mean {f(row['gap_mean'], '.1e')}, "
            f"worst {f(row['gap_worst'], '.1e')}",
        )
        for row in r["rows"]
    ]


def _train_args(p) -> None:
    p.add_argument("--episodes", type=int, default=6000, help="training episodes (6000)")
    p.add_argument("--c", type=float, default=10.0, help="alignment penalty c (10)")
    p.add_argument(
        "--reference-episodes", type=int, default=64, help="episodes of the Python loop (64)"
    )


def _train_run(env, args) -> dict:
    if args.episodes < 200 or args.episodes % 200:
        raise BiclError(f"--episodes must be a positive multiple of 200, got {args.episodes}")
    if args.reference_episodes < 8:
        raise BiclError("--reference-episodes must be >= 8")
    return bench_train(
        env, episodes=args.episodes, c=args.c, reference_episodes=args.reference_episodes
    )


def _train_rows(r: dict) -> list[tuple[str, str]]:
    return [
        (f"Bi-CL compiled, {r['episodes']} episodes", f"{r['episodes_per_s']:,.1f} episodes/s"),
        ("  wall time (compile + train)", f"{r['compile_s']:.1f} s + {r['train_s']:.1f} s"),
        ("  final T-Reward", f"{r['final_t_reward']:.2f}"),
        (
            f"then {r['reference_episodes']} episodes, Python loop per step",
            f"{r['reference_episodes_per_s']:,.2f} episodes/s",
        ),
        (
            "  the same episodes, one compiled program per iteration",
            f"{r['compiled_same_episodes_per_s']:,.2f} episodes/s",
        ),
        ("ratio (same episodes)", f"{r['ratio']:.2f}x"),
        (
            f"  FLOPs per update ({r['updates_per_step']} a step) / achieved FLOP/s",
            f"{r['update_flops'] / 1e6:.1f} M / {r['achieved_flops_per_s'] / 1e9:.1f} G",
        ),
        (
            "  fraction of this process's matmul rate",
            f"{r['fraction_of_peak']:.2f} of {r['matmul_flops_per_s'] / 1e9:.0f} GFLOP/s",
        ),
    ]


def _sweep_args(p) -> None:
    p.add_argument("--episodes", type=int, default=400, help="episodes per run (400)")
    p.add_argument("--seeds", type=int, default=3, help="seeds per c (3)")
    p.add_argument("--c", type=float, nargs="+", default=[0.0, 1.0, 5.0, 10.0, 50.0], help="c grid")


def _sweep_run(env, args) -> dict:
    if args.episodes < 200 or args.episodes % 200:
        raise BiclError(f"--episodes must be a positive multiple of 200, got {args.episodes}")
    if args.seeds < 1 or any(c < 0 for c in args.c):
        raise BiclError("--seeds must be >= 1 and every --c >= 0")
    return bench_sweep(env, cs=tuple(args.c), seeds=args.seeds, episodes=args.episodes)


def _sweep_rows(r: dict) -> list[tuple[str, str]]:
    return [
        (f"one run, {r['episodes']} episodes", f"{r['one_run_s']:.1f} s"),
        (f"sweep of {r['runs']} runs ({r['devices']} devices)", f"{r['sweep_s']:.1f} s"),
        ("sweep_ratio (sweep / one run; R = no batching)", f"{r['sweep_ratio']:.2f}"),
        ("projected Table I at 6000 episodes", f"{r['projected_table1_s'] / 60:.0f} min"),
        (
            "projected Table II at 10000 episodes (same cost per run-episode)",
            f"{r['projected_table2_s_if_same_cost'] / 3600:.1f} h",
        ),
    ]


def _group_args(p) -> None:
    p.add_argument("--graphs", type=int, default=15, help="frozen graphs 0..G-1 (15)")
    p.add_argument("--seeds", type=int, default=1, help="seeds per graph (1)")
    p.add_argument("--episodes", type=int, default=200, help="episodes per run (200)")


def _group_run(env, args) -> dict:
    parts = args.env.split("/")
    if len(parts) != 3 or parts[0] != "graph" or not parts[2].isdigit():
        raise BiclError(f"--env must be a frozen graph graph/CONFIG/I, got {args.env!r}")
    if not 1 <= args.graphs <= 15 or args.seeds < 1:
        raise BiclError("--graphs must be in [1, 15] and --seeds >= 1")
    if args.episodes < 200 or args.episodes % 200:
        raise BiclError(f"--episodes must be a positive multiple of 200, got {args.episodes}")
    return bench_group(parts[1], args.graphs, args.seeds, args.episodes)


def _group_rows(r: dict) -> list[tuple[str, str]]:
    runs = f"{r['graphs']} graphs x {r['seeds']} seeds, {r['episodes']} episodes"
    return [
        (
            f"one program for {runs} (compile + train)",
            f"{r['group_compile_s']:.1f} + {r['group_train_s']:.1f} s",
        ),
        (
            "one program per graph (compiles + trains)",
            f"{r['separate_compile_s']:.1f} + {r['separate_train_s']:.1f} s",
        ),
        ("group_ratio (one program / one per graph)", f"{r['group_ratio']:.2f}"),
    ]


def _scale_args(p) -> None:
    p.add_argument(
        "--presets",
        nargs="+",
        default=["N3_M3", "N4_M4", "N5_M4", "N5_M4*"],
        help="route presets of the grid (N3_M3 N4_M4 N5_M4 N5_M4*); --env is not used",
    )
    p.add_argument(
        "--algos", nargs="+", default=["bicl", "maddpg"], help="one cell per preset and algorithm"
    )
    p.add_argument("--seeds", type=int, default=2, help="runs per cell (2)")
    p.add_argument("--episodes", type=int, default=64, help="episodes per run (64)")
    p.add_argument("--eval-every", type=int, default=16, help="episodes between evaluations (16)")
    p.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray cluster (2)")
    p.add_argument(
        "--cpus-per-block",
        type=float,
        default=None,
        help="CPUs each Ray task asks for (default: one per device of the layout)",
    )
    p.add_argument(
        "--kill-one", action="store_true", help="SIGKILL one worker mid-grid (no cell may be lost)"
    )


def _scale_run(env, args) -> dict:
    from bicl.experiments.scale.ray_backend import require_ray  # lazy: ray is optional

    require_ray()  # a missing Ray is a one-line error before the in-process half runs
    if args.seeds < 1 or args.cpus < 1 or args.eval_every < 1:
        raise BiclError("--seeds, --cpus and --eval-every must be >= 1")
    if args.episodes < args.eval_every or args.episodes % args.eval_every:
        raise BiclError(
            f"--episodes must be a positive multiple of --eval-every ({args.eval_every}), "
            f"got {args.episodes}"
        )
    return bench_scale(
        presets=tuple(args.presets),
        algos=tuple(args.algos),
        seeds=args.seeds,
        episodes=args.episodes,
        eval_every=args.eval_every,
        cpus=args.cpus,
        cpus_per_block=args.cpus_per_block,
        kill_one=args.kill_one,
    )


def _scale_rows(r: dict) -> list[tuple[str, str]]:
    grid = f"{r['cells']} cells x {r['runs_per_cell']} runs x {r['episodes']} episodes"
    rows = [
        (f"in process, {grid}", f"{r['local_wall_s']:.1f} s"),
        (
            f"Ray, local {r['cpus']}-CPU cluster, {r['cpus_per_block']:g} per task (start incl.)",
            f"{r['ray_wall_s']:.1f} s (start {r['ray_start_s']:.1f} s)",
        ),
        ("ratio (Ray / in process)", f"{r['ratio']:.2f}"),
        ("params_sha256 identical in every cell", "yes" if r["params_match"] else "NO"),
        ("summaries and metrics identical", "yes" if r["summaries_match"] else "NO"),
    ]
    if r["killed"] is not None or r.get("cells_lost"):
        rows.append(("worker killed mid-grid; cells lost", f"{r['cells_lost']}"))
    return rows


TARGETS: dict[str, Benchmark] = {
    "env": Benchmark(
        "steps/s of the batched jitted env vs a plain Python/NumPy Gymnasium-style env",
        "route/N4_M4",
        _env_args,
        _env_run,
        _env_rows,
    ),
    "solver": Benchmark(
        "solves/s of the exact lower-level solver vs plain enumeration of all joint guards",
        "route/N5_M4",
        _solver_args,
        _solver_run,
        _solver_rows,
    ),
    "train": Benchmark(
        "episodes/s of compiled Bi-CL training vs the same learner driven per step from Python",
        "route/N4_M4",
        _train_args,
        _train_run,
        _train_rows,
    ),
    "sweep": Benchmark(
        "an R-run sweep (c grid x seeds) against one run alone: sweep_ratio, projected walls",
        "route/N4_M4",
        _sweep_args,
        _sweep_run,
        _sweep_rows,
    ),
    "group": Benchmark(
        "a configuration's frozen graphs in one program (graphs as data) vs one per graph",
        "graph/dense_3_10/0",
        _group_args,
        _group_run,
        _group_rows,
    ),
    "scale": Benchmark(
        "a small reproduce grid in process and on a local Ray cluster: walls, ratio, hashes",
        "route/N3_M3",
        _scale_args,
        _scale_run,
        _scale_rows,
    ),
    "solver-scaling": Benchmark(
        "approximate vs exact lower level by team size: solves/s and gap to exact",
        "route/N20_M6",
        _scaling_args,
        _scaling_run,
        _scaling_rows,
    ),
}


def add_parser(subparsers) -> None:
    """Register ``bicl bench`` and one sub-parser per target."""
    p = subparsers.add_parser("bench", help="throughput benchmarks", description=__doc__)
    targets = p.add_subparsers(dest="target", required=True, parser_class=type(p))
    for name, target in TARGETS.items():
        t = targets.add_parser(name, help=target.help, description=target.help)
        t.add_argument("--env", default=target.default_env, help=f"({target.default_env})")
        add_set_argument(t)
        target.add_arguments(t)
        t.add_argument("--json", action="store_true", help="print one JSON line")
        t.set_defaults(func=run)


def run(args) -> int:
    """Run the chosen target and print its table or JSON line."""
    target = TARGETS[args.target]
    env = make_env_from_args(args.env, args.sets)
    result = {"target": args.target, "env": args.env, **target.run(env, args)}
    if args.json:
        print(json.dumps(result))
        return 0
    from rich.table import Table

    table = Table(title=f"bicl bench {args.target} on {args.env}")
    table.add_column("")
    table.add_column("", justify="right")
    for label, value in target.rows(result):
        table.add_row(label, value)
    console().print(table)
    return 0
