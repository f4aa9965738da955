"""``bicl demo --out DIR``: the main job until training exists.

For each route preset: print the layout (zones), the naive and random teams' returns and the exact
solver's speed, and save a layout picture ``route_<preset>.png`` (``*`` written as ``s``) into
DIR, with ``summary.json`` holding every number, and ``comm_networks.png``, the presets' fixed
observation networks. DIR must be empty or new unless ``--force``.
"""

from __future__ import annotations

from pathlib import Path

from bicl.analysis.reference import reference
from bicl.bench.solver import bench_solver
from bicl.commands.common import console
from bicl.errors import BiclError
from bicl.files import atomic_write_json, check_out_dir
from bicl.solvers.lower_level import MAX_EXACT_COMBOS, exact_combinations
from bicl.tasks import registry
from bicl.tasks.registry import make


def add_parser(subparsers) -> None:
    """Register ``bicl demo``."""
    p = subparsers.add_parser("demo", help="route presets: layouts, reference teams, solver speed")
    p.add_argument("--out", required=True, help="output directory (must be new or empty)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument(
        "--img-dir",
        default=None,
        help="also save the layout pictures here (e.g. docs/img to refresh the docs)",
    )
    p.add_argument("--episodes", type=int, default=30, help="episodes per reference team (30)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (0)")
    p.set_defaults(func=run)


def picture_name(env_name: str) -> str:
    """``route/N5_M4*`` -> ``route_N5_M4s.png`` (shell- and URL-friendly)."""
    return env_name.replace("/", "_").replace("*", "s") + ".png"


def _observation(p) -> str:
    """``observes 2 teammates each (fixed network)`` or ``sensing radius 8``."""
    if p.comm_graph is None:
        return f"sensing radius {p.sensing_radius:g}"
    per = sorted({int(v) for v in p.comm_graph.sum(axis=1).tolist()})
    return f"observes {'-'.join(map(str, per))} teammates each (fixed network)"


#: the picture of the presets' fixed networks
NETWORKS_PICTURE = "comm_networks.png"


def run(args) -> int:
    """Run the demo; see the module docstring."""
    if args.episodes < 1:
        raise BiclError(f"--episodes must be >= 1, got {args.episodes}")
    out = check_out_dir(args.out, args.force)

    import jax
    from rich.table import Table

    from bicl.tasks.route.draw import plot_route_layout  # lazy: matplotlib, only for drawing

    con = console()
    out.mkdir(parents=True, exist_ok=True)
    img_dir = Path(args.img_dir) if args.img_dir else None
    names = [n for n in registry.list_envs() if n.startswith("route/")]
    summary = {}
    for name in names:
        env = make(name)
        p = env.params
        layout = Table(
            title=f"{name}: {p.n_robots} robots, route [0, {p.length:g}], v_max {p.v_max:g}, "
            f"{_observation(p)}",
            title_justify="left",
        )
        for col in ("adversary", "zone start", "peak at", "zone end", "peak risk"):
            layout.add_column(col, justify="right")
        for j, (a, d, b, peak) in enumerate(p.zones.tolist()):
            layout.add_row(str(j + 1), f"{a:g}", f"{d:g}", f"{b:g}", f"{peak:g}")
        con.print(layout)
        with con.status(f"{name}: reference teams and solver speed"):
            ref = reference(env, jax.random.PRNGKey(args.seed), args.episodes, optimum=False)
            ref.pop("optimum", None)  # not computed here: `bicl optimum` / `bicl reference`
            combos = exact_combinations(env)
            # batch 1024 unless the per-state enumeration is large (memory ~ batch * combos)
            batch = max(1, min(1024, (1 << 22) // combos))
            speed = None
            if combos <= MAX_EXACT_COMBOS:
                speed = bench_solver(env, batch=batch, reps=3, reference=False)["solves_per_s"]
        picture = plot_route_layout(env, out / picture_name(name), title=f"{name} layout")
        if img_dir is not None:
            plot_route_layout(env, img_dir / picture_name(name), title=f"{name} layout")
        solver = (
            f"{speed:,.0f} solves/s ({combos} joint guards/state, batch {batch})"
            if speed is not None
            else f"{combos:.3g} joint guards/state: beyond exact enumeration"
        )
        con.print(
            f"  naive team {ref['naive']:.2f} (variant {ref['naive_option']}), "
            f"random team {ref['random']:.2f}\n  exact solver: {solver}\n  picture: {picture}"
        )
        summary[name] = {
            **ref,
            "solver_solves_per_s": speed,
            "solver_batch": batch,
            "joint_guards_per_state": combos,
            "picture": picture.name,
        }
    atomic_write_json(out / "summary.json", summary)
    from bicl.tasks.draw import plot_comm_networks  # lazy: matplotlib, only for drawing

    networks = {
        n: make(n).params.comm_graph for n in names if make(n).params.comm_graph is not None
    }
    for folder in (out, img_dir) if img_dir is not None else (out,):
        plot_comm_networks(networks, folder / NETWORKS_PICTURE)

    table = Table(title=f"bicl demo summary ({args.episodes} episodes per team)")
    for col in ("preset", "naive", "random", "solver solves/s"):
        table.add_column(col, justify="right")
    for name, s in summary.items():
        speed = s["solver_solves_per_s"]
        speed = "too large" if speed is None else f"{speed:,.0f}"
        table.add_row(name, f"{s['naive']:.2f}", f"{s['random']:.2f}", speed)
    con.print(table)
    con.print(f"wrote {out}/summary.json, {len(summary)} layout pictures and {NETWORKS_PICTURE}")
    return 0
