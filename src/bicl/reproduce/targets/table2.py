"""Table II: T-Reward and convergence of Bi-CL (c = 10), MAPPO and QMIX on the graph task.

Cells: ``<density>_<robots>_<nodes>-g<i>-<algo>``, 8 configurations x 15 frozen graphs x the
three methods. The table aggregates a configuration's graphs: the value of a graph is its seed
mean, the row is the mean over graphs with a 95% bootstrap CI **over graphs**, and the IQM over
all (graph, seed) runs; a graph that has not converged counts as the episode budget in the mean
convergence (a lower bound, marked ``>=``) and is left out of ``converged_graphs``. Files:
``table2_rows.csv``, ``table2.md`` / ``table2.tex``. Claims: comparable T-Reward, fewer
episodes to converge.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from bicl.analysis.stats import bootstrap_ci, iqm
from bicl.errors import BiclError
from bicl.experiments.rundir import atomic_write_text
from bicl.reproduce.claims import COMPARABLE_TOL, Claim, comparable, verdict
from bicl.reproduce.experiments import BASELINE_C, NO_C, QUICK, Cell, Settings, method_name
from bicl.reproduce.tables import fmt, latex_table, mean_ci, pct, select, write_rows
from bicl.reproduce.targets.base import Results, Target

#: the graph target's episode budget (`bicl.reproduce.experiments`'s docstring says why)
GRAPH_EPISODES = 10000
#: densities x (robots, nodes), in the paper's row order; 15 frozen graphs each
GRAPH_DENSITIES: tuple[str, ...] = ("sparse", "dense")
GRAPH_CONFIGS: tuple[tuple[int, int], ...] = ((3, 5), (3, 10), (5, 10), (5, 15))
GRAPHS_PER_CONFIG = 15
TABLE2_ALGOS: tuple[str, ...] = ("bicl", "mappo", "qmix")
#: the paper's Table II ("Comparison of Average Reward and Convergence time for Running Example
#: (b)"): (density, robots, nodes) -> T-Reward and convergence (in 10^3 episodes) of Bi-CL,
#: MAPPO, QMIX
_PAPER_ROWS = (  # (density, robots, nodes), T-Reward and convergence (x10^3) of TABLE2_ALGOS
    (("sparse", 3, 5), (83.16, 82.08, 78.82), (3.58, 4.89, 5.85)),
    (("sparse", 3, 10), (64.86, 65.39, 64.97), (3.69, 4.87, 5.95)),
    (("sparse", 5, 10), (54.91, 50.33, 55.21), (3.75, 4.96, 6.14)),
    (("sparse", 5, 15), (51.37, 33.14, 49.67), (3.71, 5.24, 6.03)),
    (("dense", 3, 5), (93.21, 96.90, 94.23), (3.63, 4.95, 6.19)),
    (("dense", 3, 10), (73.41, 60.89, 71.08), (3.79, 5.09, 6.38)),
    (("dense", 5, 10), (66.32, 54.14, 68.08), (3.80, 4.94, 6.29)),
    (("dense", 5, 15), (60.08, 47.82, 58.16), (3.85, 4.94, 6.44)),
)
PAPER_TABLE2: dict[tuple[str, int, int], dict[str, dict[str, float]]] = {
    config: {
        "t_reward": dict(zip(TABLE2_ALGOS, t, strict=True)),
        "converge_k": dict(zip(TABLE2_ALGOS, k, strict=True)),
    }
    for config, t, k in _PAPER_ROWS
}
#: columns of table2_rows.csv: one row per (configuration, method)
TABLE2_COLUMNS: tuple[str, ...] = (
    "density",
    "robots",
    "nodes",
    "method",
    "graphs",
    "runs",
    "t_reward_mean",
    "t_reward_ci_lo",
    "t_reward_ci_hi",
    "t_reward_iqm",
    "convergence_mean",
    "converged_graphs",
    "optimum_mean",
    "optimality_gap_mean",
)


def graph_config_name(density: str, robots: int, nodes: int) -> str:
    return f"{density}_{robots}_{nodes}"


def _graph_configs(settings: Settings) -> list[tuple[str, int, int]]:
    every = [(d, r, n) for d in GRAPH_DENSITIES for r, n in GRAPH_CONFIGS]
    if not settings.graph_configs:
        return every
    names = {graph_config_name(*cfg): cfg for cfg in every}
    for name in settings.graph_configs:
        if name not in names:
            raise BiclError(f"unknown graph configuration {name!r}; choose from {', '.join(names)}")
    return [names[name] for name in settings.graph_configs]


def _graphs(settings: Settings) -> int:
    n = settings.graphs
    if n is None:
        n = QUICK.graphs if settings.quick else GRAPHS_PER_CONFIG
    if not 1 <= n <= GRAPHS_PER_CONFIG:
        raise BiclError(f"--graphs must be in [1, {GRAPHS_PER_CONFIG}], got {n}")
    return n


def _cell(settings: Settings, name: str, env: str, algo: str, c, meta: dict) -> Cell:
    episodes = settings.budget(GRAPH_EPISODES)
    return Cell(
        target="table2",
        name=name,
        env=env,
        algo=algo,
        c=c,
        seeds=settings.resolved_seeds(),
        seed=settings.seed,
        episodes=episodes,
        config=settings.train_config(episodes, GRAPH_EPISODES, algo, discrete_moves=True),
        overrides=dict(settings.overrides or {}),
        meta=meta,
    )


_METHODS = (("bicl", (BASELINE_C,)), ("mappo", NO_C), ("qmix", NO_C))


def cells(settings: Settings) -> list[Cell]:
    """Per configuration and frozen graph: Bi-CL at the baseline comparisons' c, MAPPO, QMIX
    (each served by its configuration's group, :func:`groups`)."""
    n_graphs = _graphs(settings)
    out = []
    for density, robots, nodes in _graph_configs(settings):
        cfg_name = graph_config_name(density, robots, nodes)
        for i in range(n_graphs):
            for algo, c in _METHODS:
                meta = {
                    "density": density,
                    "robots": robots,
                    "nodes": nodes,
                    "graph": i,
                    "bench_group": f"graph/{cfg_name}",  # one benchmark per config
                }
                env = f"graph/{cfg_name}/{i}"
                out.append(_cell(settings, f"{cfg_name}-g{i:02d}-{algo}", env, algo, c, meta))
    return out


def groups(settings: Settings) -> list[Cell]:
    """Per configuration and method, one training of all its graphs x seeds in one program
    (the graphs as data, ``docs/training.md``): ``<config>-<algo>``, whose run directory serves
    that configuration's per-graph cells."""
    n_graphs = _graphs(settings)
    out = []
    for density, robots, nodes in _graph_configs(settings):
        cfg_name = graph_config_name(density, robots, nodes)
        if n_graphs == GRAPHS_PER_CONFIG:
            env = f"graph/{cfg_name}/*"
        else:
            env = ",".join(f"graph/{cfg_name}/{i}" for i in range(n_graphs))
        for algo, c in _METHODS:
            meta = {"density": density, "robots": robots, "nodes": nodes}
            out.append(_cell(settings, f"{cfg_name}-{algo}", env, algo, c, meta))
    return out


def table2_rows(rows: Sequence[dict]) -> list[dict]:
    """Aggregate the per-graph cells into one row per (configuration, method) of
    :data:`TABLE2_COLUMNS` (see the module docstring)."""
    out = []
    for density in GRAPH_DENSITIES:
        for robots, nodes in GRAPH_CONFIGS:
            for algo in TABLE2_ALGOS:
                mine = select(rows, density=density, robots=robots, nodes=nodes, algo=algo)
                if not mine:
                    continue
                per_graph = np.asarray([r["t_reward_mean"] for r in mine])
                all_runs = [v for r in mine for v in r["t_reward_per_seed"]]
                lo, hi = bootstrap_ci(per_graph)
                convs = [r["convergence_episode"] for r in mine]
                censored = [
                    r["episodes"] if v is None else v for r, v in zip(mine, convs, strict=True)
                ]
                opts = [r["optimum"] for r in mine if r["optimum"] is not None]
                gaps = [r["optimality_gap"] for r in mine if r["optimality_gap"] is not None]
                out.append(
                    {
                        "density": density,
                        "robots": robots,
                        "nodes": nodes,
                        "method": method_name(algo, BASELINE_C),
                        "graphs": len(mine),
                        "runs": len(all_runs),
                        "t_reward_mean": float(per_graph.mean()),
                        "t_reward_ci_lo": lo,
                        "t_reward_ci_hi": hi,
                        "t_reward_iqm": iqm(all_runs),
                        "convergence_mean": float(np.mean(censored)),
                        "converged_graphs": sum(v is not None for v in convs),
                        "optimum_mean": float(np.mean(opts)) if opts else None,
                        "optimality_gap_mean": float(np.mean(gaps)) if gaps else None,
                        "_algo": algo,
                        "_censored": any(v is None for v in convs),
                    }
                )
    return out


def _strict_best(rows: dict[str, dict], key: str, pick) -> str | None:
    """The algorithm whose ``key`` is strictly the best (``pick`` = max or min) among at least
    two, else None (a tie, e.g. nobody converged, is bolded for no one)."""
    if len(rows) < 2:
        return None
    best = pick(rows, key=lambda a: rows[a][key])
    others = [rows[a][key] for a in rows if a != best]
    return best if all(rows[best][key] != v for v in others) else None


def _by_config(agg: Sequence[dict]) -> Iterator[tuple[str, int, int, dict[str, dict]]]:
    """``(density, robots, nodes, {algo: row})`` per configuration with rows, in paper order."""
    for density in GRAPH_DENSITIES:
        for robots, nodes in GRAPH_CONFIGS:
            mine = {
                r["_algo"]: r
                for r in agg
                if (r["density"], r["robots"], r["nodes"]) == (density, robots, nodes)
            }
            if mine:
                yield density, robots, nodes, mine


def _conv_text(r: dict, digits: int = 2) -> str:
    text = f"{r['convergence_mean'] / 1000:.{digits}f}"
    return f">={text}" if r["_censored"] else text


def _table_entries(mine: dict[str, dict], t_text, c_text, none: str, bold) -> list[str]:
    """One table line's T-Reward then Converge entries per method (``none`` where a method has
    no row); ``bold`` marks the strict best of each."""
    best_t = _strict_best(mine, "t_reward_mean", max)
    best_c = _strict_best(mine, "convergence_mean", min)
    t_cells, c_cells = [], []
    for a in TABLE2_ALGOS:
        if a not in mine:
            t_cells.append(none)
            c_cells.append(none)
            continue
        t, cv = t_text(mine[a]), c_text(mine[a])
        t_cells.append(bold(t) if a == best_t else t)
        c_cells.append(bold(cv) if a == best_c else cv)
    return t_cells + c_cells


def table2_markdown(agg: Sequence[dict]) -> str:
    """Table II in the paper's layout: rows density x robots/nodes, columns T-Reward and
    Converge (x10^3 episodes) for Bi-CL, MAPPO, QMIX; bold: best per row."""
    names = [method_name(a, BASELINE_C) for a in TABLE2_ALGOS]
    lines = [
        "| Graph | Robots/Nodes | "
        + " | ".join(f"T-Reward {n}" for n in names)
        + " | "
        + " | ".join(f"Converge (x10^3) {n}" for n in names)
        + " |",
        "|---|---|" + "---:|" * (2 * len(names)),
    ]
    for density, robots, nodes, mine in _by_config(agg):
        entries = _table_entries(
            mine,
            lambda r: mean_ci(r, "t_reward"),
            lambda r: f"{_conv_text(r)} ({r['converged_graphs']}/{r['graphs']})",
            "—",
            lambda text: f"**{text}**",
        )
        lines.append(
            f"| {density.capitalize()} | *{robots}/{nodes}* | " + " | ".join(entries) + " |"
        )
    return "\n".join(lines) + "\n"


def table2_latex(agg: Sequence[dict]) -> str:
    """Table II as a booktabs LaTeX table in the paper's layout."""
    names = ["Bi-CL", "MAPPO", "QMIX"]
    head = [
        r"        \multirow{ 2}{*}{Graph} & "
        r"\multirow{ 2}{*}{\begin{tabular}{@{}c@{}}Robots/\\Nodes\end{tabular}}"
        r"  & \multicolumn{3}{c}{T-Reward} & \multicolumn{3}{c}{Converge ($\times 10^3$)}\\",
        r"        \cmidrule(rl){3-5} \cmidrule(rl){6-8} & & " + " & ".join(names + names) + r" \\",
    ]
    out: list[str] = []
    configs = list(_by_config(agg))
    for density in GRAPH_DENSITIES:
        present = [c for c in configs if c[0] == density]
        if not present:
            continue
        if present[0] is not configs[0]:
            out.append(r"        \midrule")
        out.append(f"        \\multirow{{{len(present)}}}{{*}}{{{density.capitalize()}}}")
        for _, robots, nodes, mine in present:
            entries = _table_entries(
                mine,
                lambda r: fmt(r["t_reward_mean"]),
                lambda r: _conv_text(r).replace(">=", r"$\geq$"),
                "--",
                lambda text: f"\\textbf{{{text}}}",
            )
            out.append(
                f"        & \\textit{{{robots}/{nodes}}}\n        & " + " & ".join(entries) + r" \\"
            )
    caption = (
        r"Comparison of Average Reward and Convergence time for Running Example (b) "
        r"(bicl reproduction; mean over graphs)"
    )
    return latex_table("ht", caption, "cccccccc", head, out, "table_results_alg_bicl")


def _side_by_side(agg: Sequence[dict]) -> list[str]:
    lines = [
        "| Graph | Robots/Nodes | method | T-Reward (ours) [95% CI over graphs] | IQM | "
        "T-Reward (paper) | Converge x10^3 (ours) | Converge x10^3 (paper) | "
        "optimum (mean) | optimality gap (mean) |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in agg:
        p = PAPER_TABLE2[(r["density"], r["robots"], r["nodes"])]
        lines.append(
            f"| {r['density']} | {r['robots']}/{r['nodes']} | {r['method']} | "
            f"{mean_ci(r, 't_reward')} | {fmt(r['t_reward_iqm'])} | "
            f"{fmt(p['t_reward'][r['_algo']])} | "
            f"{_conv_text(r)} ({r['converged_graphs']}/{r['graphs']}) | "
            f"{fmt(p['converge_k'][r['_algo']])} | {fmt(r['optimum_mean'])} | "
            f"{pct(r['optimality_gap_mean'])} |"
        )
    return lines


def write(results: Results, folder: Path) -> None:
    agg = results.table
    write_rows(folder, "table2_rows", agg, TABLE2_COLUMNS)
    atomic_write_text(folder / "table2.md", table2_markdown(agg))
    atomic_write_text(folder / "table2.tex", table2_latex(agg))


def section(results: Results, out: Path) -> list[str]:
    return [
        "Our Table II (paper layout; convergence: mean over graphs, '>=' where some did not "
        "converge within the budget, (converged/graphs)):",
        "",
        table2_markdown(results.table),
        "Beside the paper:",
        "",
        *_side_by_side(results.table),
        "",
    ]


def claims_table2(agg: Sequence[dict]) -> list[Claim]:
    """Table II claims (paper §V-B): Bi-CL's T-Reward comparable to MAPPO's and QMIX's, and
    fewer episodes to converge, per graph configuration."""
    same, faster = [], []
    ev_c, ev_f = [], []
    for density, robots, nodes, mine in _by_config(agg):
        if "bicl" not in mine:
            continue
        o = mine["bicl"]
        for b in ("mappo", "qmix"):
            if b not in mine:
                continue
            t = mine[b]
            name = f"{density} {robots}/{nodes} vs {t['method']}"
            same.append(comparable(o, t))
            ev_c.append(f"{name}: T {o['t_reward_mean']:.2f} vs {t['t_reward_mean']:.2f}")
            faster.append(o["convergence_mean"] < t["convergence_mean"])
            ev_f.append(f"{name}: converge {_conv_text(o)} vs {_conv_text(t)} x10^3 episodes")
    return [
        Claim(
            "table2",
            f"Bi-CL's T-Reward is comparable to MAPPO's and QMIX's (at most "
            f"{COMPARABLE_TOL:.0%} below, or CIs over graphs overlap)",
            verdict(same),
            ev_c,
        ),
        Claim(
            "table2",
            "Bi-CL needs fewer episodes to converge than MAPPO and QMIX",
            verdict(faster),
            ev_f,
        ),
    ]


TARGET = Target(
    name="table2",
    title="Table II: T-Reward and convergence of Bi-CL, MAPPO and QMIX on the graph task",
    paper="Table II",
    algos=TABLE2_ALGOS,
    episodes=GRAPH_EPISODES,
    build=cells,
    files={"table2_rows.csv": TABLE2_COLUMNS, "table2.md": (), "table2.tex": ()},
    write=write,
    section=section,
    claims=lambda results: claims_table2(results.table),
    aggregate=table2_rows,
    # a quick run trains a few of the 15 graphs per configuration
    full_scale=lambda settings: GRAPHS_PER_CONFIG / (settings.graphs or QUICK.graphs),
    groups=groups,
)
