"""Aggregation of a reproduction: per-cell CSV/JSON, the paper's tables (Markdown and LaTeX),
the figures, a marl-eval export, and ``REPORT.md`` with our numbers beside the paper's and a
verdict on every claim of `docs/reproduce.md`, computed from the cells (never written by hand).

Conventions (also in ``docs/reproduce.md``):

* a cell's numbers are taken at its **last evaluation point**; means and **95% percentile
  bootstrap CIs over seeds** (:func:`bicl.stats.bootstrap_ci`), with every seed's value listed;
* the **convergence episode** (`docs/training.md`, :func:`bicl.stats.convergence_episode`) is
  read from the
  seed-mean RL-Reward curve, as the paper does for Bi-CL ("the RL-Reward curve can represent the
  convergence"); for the baselines RL-Reward *is* their decentralised return. The T-Reward
  version is in ``t_convergence_episode``;
* the **start reward** is the mean of the seed-mean RL-Reward curve over the first 10% of the
  evaluation points (at least one: episode 0), the "starting reward" of the route comparison;
* Table II aggregates a configuration's graphs: the value of a graph is its seed mean, the row is
  the mean over graphs with a 95% bootstrap CI **over graphs**, and the IQM over all
  (graph, seed) runs; a graph that has not converged counts as the episode budget in the mean
  convergence (a lower bound, marked ``>=``) and is left out of ``converged_graphs``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bicl.reproduce.experiments import (
    BASELINE_C,
    CELL_COLUMNS,
    CURVE_COLUMNS,
    GRAPH_CONFIGS,
    GRAPH_DENSITIES,
    ORDER,
    ROUTE_EPISODES,
    ROUTE_PRESETS,
    TABLE1_C,
    TABLE2_COLUMNS,
    TARGETS,
    Cell,
    Settings,
    Target,
    method_name,
)
from bicl.reproduce.run import all_cells, equivalents, locate
from bicl.stats import bootstrap_ci, convergence_episode, iqm

# ---------------------------------------------------------------------------------------------
# the paper's numbers

#: Table I of the paper ("Average reward per episode of different c_k values"), copied from
#: the LaTeX source (paper/000_2776bf7f5aad95ef.txt, table ``table_results_cts``); columns
#: c = 0, 1, 5, 10, 50 (beta_c = 2e-3, h = 3000).
PAPER_TABLE1: dict[str, dict[str, tuple[float, ...]]] = {
    "N3_M3": {
        "t_reward": (51.83, 53.01, 53.44, 53.17, 52.13),
        "r_gap": (1.34, 0.73, 0.26, -0.45, -0.23),
    },
    "N4_M4": {
        "t_reward": (42.10, 42.03, 44.05, 47.38, 43.56),
        "r_gap": (3.98, 1.55, -0.87, -0.39, -0.11),
    },
    "N5_M4": {
        "t_reward": (56.31, 58.27, 59.68, 60.08, 59.46),
        "r_gap": (4.79, 4.45, 1.17, -0.04, -0.15),
    },
    "N5_M4*": {
        "t_reward": (50.67, 53.39, 54.09, 54.60, 54.20),
        "r_gap": (6.54, 3.84, 1.82, -0.59, 0.27),
    },
}
#: Table II of the paper ("Comparison of Average Reward and Convergence time for Running Example
#: (b)"), same source, table ``table_results_alg``: (density, robots, nodes) -> T-Reward and
#: convergence (in 10^3 episodes) of Bi-CL, MAPPO, QMIX.
PAPER_TABLE2: dict[tuple[str, int, int], dict[str, dict[str, float]]] = {
    ("sparse", 3, 5): {
        "t_reward": {"bicl": 83.16, "mappo": 82.08, "qmix": 78.82},
        "converge_k": {"bicl": 3.58, "mappo": 4.89, "qmix": 5.85},
    },
    ("sparse", 3, 10): {
        "t_reward": {"bicl": 64.86, "mappo": 65.39, "qmix": 64.97},
        "converge_k": {"bicl": 3.69, "mappo": 4.87, "qmix": 5.95},
    },
    ("sparse", 5, 10): {
        "t_reward": {"bicl": 54.91, "mappo": 50.33, "qmix": 55.21},
        "converge_k": {"bicl": 3.75, "mappo": 4.96, "qmix": 6.14},
    },
    ("sparse", 5, 15): {
        "t_reward": {"bicl": 51.37, "mappo": 33.14, "qmix": 49.67},
        "converge_k": {"bicl": 3.71, "mappo": 5.24, "qmix": 6.03},
    },
    ("dense", 3, 5): {
        "t_reward": {"bicl": 93.21, "mappo": 96.90, "qmix": 94.23},
        "converge_k": {"bicl": 3.63, "mappo": 4.95, "qmix": 6.19},
    },
    ("dense", 3, 10): {
        "t_reward": {"bicl": 73.41, "mappo": 60.89, "qmix": 71.08},
        "converge_k": {"bicl": 3.79, "mappo": 5.09, "qmix": 6.38},
    },
    ("dense", 5, 10): {
        "t_reward": {"bicl": 66.32, "mappo": 54.14, "qmix": 68.08},
        "converge_k": {"bicl": 3.80, "mappo": 4.94, "qmix": 6.29},
    },
    ("dense", 5, 15): {
        "t_reward": {"bicl": 60.08, "mappo": 47.82, "qmix": 58.16},
        "converge_k": {"bicl": 3.85, "mappo": 4.94, "qmix": 6.44},
    },
}
TABLE2_ALGOS: tuple[str, ...] = ("bicl", "mappo", "qmix")
#: "comparable" final reward (route comparison, Table II): at most this fraction of |baseline|
#: below the baseline, or overlapping 95% CIs
COMPARABLE_TOL = 0.05


# ---------------------------------------------------------------------------------------------
# loading cells


@dataclasses.dataclass
class CellData:
    """A finished cell: its run directory's summary, config and per-c learning curves.

    ``curves[c][name]`` is ``float[P, S]`` (evaluation points x seeds) for ``rl_reward``,
    ``t_reward`` and ``episode_length`` (NaN at episode 0, before any training episode).
    """

    cell: Cell
    run_dir: Path
    summary: dict
    config: dict
    episodes: np.ndarray
    curves: dict[float, dict[str, np.ndarray]]
    #: episode_length [P, R] of *every* run of the run directory (a reused directory may hold
    #: more c than the cell selects; its wall time covers them all)
    lengths: np.ndarray

    @property
    def reused(self) -> bool:
        """True when another cell's run directory serves this cell."""
        return self.run_dir.name != self.cell.name or self.run_dir.parent.name != self.cell.target


def load_cell(
    cell: Cell, out: Path, settings: Settings, others: Sequence[Cell] | None = None
) -> CellData | None:
    """The data serving ``cell`` (its own run directory or an equivalent cell's, ``others``:
    see :func:`bicl.reproduce.run.locate`), or None."""
    from bicl.training.rundir import read_json, read_metrics_jsonl

    run_dir = locate(cell, out, settings, others)
    if run_dir is None:
        return None
    summary = read_json(run_dir / "summary.json", "run summary")
    config = read_json(run_dir / "config.json", "run configuration")
    rows = read_metrics_jsonl(run_dir / "metrics.jsonl")
    episodes = np.asarray(sorted({int(r["episode"]) for r in rows}))
    index = {int(e): k for k, e in enumerate(episodes)}
    curves: dict[float, dict[str, np.ndarray]] = {}
    for c in cell.c:
        mine = [r for r in rows if float(r["c"]) == c]
        n_seeds = 1 + max(int(r["seed_index"]) for r in mine)
        arrays = {
            k: np.full((len(episodes), n_seeds), np.nan)
            for k in ("rl_reward", "t_reward", "episode_length")
        }
        for r in mine:
            for k, a in arrays.items():
                v = r.get(k)
                a[index[int(r["episode"])], int(r["seed_index"])] = np.nan if v is None else v
        curves[c] = arrays
    n_runs = 1 + max(int(r["run"]) for r in rows)
    lengths = np.full((len(episodes), n_runs), np.nan)
    for r in rows:
        if r.get("episode_length") is not None:
            lengths[index[int(r["episode"])], int(r["run"])] = r["episode_length"]
    return CellData(cell, run_dir, summary, config, episodes, curves, lengths)


def load_target(target: Target, out: Path, settings: Settings) -> list[CellData]:
    """Every cell of ``target`` that has results (missing cells are left out)."""
    cells = target.cells(settings)
    same = equivalents(cells, all_cells(settings))
    data = [load_cell(cell, out, settings, same[cell.path]) for cell in cells]
    return [d for d in data if d is not None]


# ---------------------------------------------------------------------------------------------
# per-cell numbers


def _ci(values) -> tuple[float, float]:
    return bootstrap_ci(values)


def start_reward(curve: np.ndarray) -> float:
    """Mean of a seed-mean curve over its first 10% of evaluation points (at least one)."""
    k = max(1, int(round(0.1 * len(curve))))
    return float(np.mean(curve[:k]))


def _throughput(d: CellData) -> tuple[float | None, float | None]:
    """(run-episodes/s, training env steps/s) of the run directory's whole program,
    compilation and evaluation included, from its wall time. Point ``k > 0`` holds the mean
    length of the ``eval_every`` training episodes of interval ``k``."""
    wall = float(d.summary.get("wall_s") or 0.0)
    if wall <= 0:
        return None, None
    runs = d.lengths.shape[1]
    every = int(d.config["train"]["eval_every"])
    steps = float(np.nansum(d.lengths[1:])) * every
    return int(d.summary["episodes"]) * runs / wall, (steps / wall if steps else None)


def cell_entries(d: CellData, extras: dict, out: Path) -> list[dict]:
    """One row of :data:`CELL_COLUMNS` per c of the cell."""
    from bicl.optimum import optimality_gap

    cell = d.cell
    env_extra = extras.get(extras_key(cell), {})
    reference = d.summary.get("reference") or {}
    # the run's own summary has the optimum when it was known at training time (table or small)
    optimum = env_extra.get("optimum", reference.get("optimum"))
    naive = reference.get("naive", env_extra.get("naive"))
    eps_per_s, steps_per_s = _throughput(d)
    rows = []
    for c in cell.c:
        a = d.curves[c]
        rl, t = a["rl_reward"], a["t_reward"]
        rl_f, t_f = rl[-1], t[-1]
        gap = rl_f - t_f
        conv_seed = [convergence_episode(rl[:, s], d.episodes) for s in range(rl.shape[1])]
        t_mean = float(np.mean(t_f))
        og = optimality_gap(optimum, t_mean)
        row = {
            "target": cell.target,
            "cell": cell.name,
            "env": cell.env,
            "algo": cell.algo,
            "method": method_name(cell.algo, c),
            "c": c,
            "seeds": int(rl.shape[1]),
            "episodes": int(d.episodes[-1]),
            "t_reward_mean": t_mean,
            "t_reward_ci_lo": _ci(t_f)[0],
            "t_reward_ci_hi": _ci(t_f)[1],
            "t_reward_per_seed": [float(v) for v in t_f],
            "rl_reward_mean": float(np.mean(rl_f)),
            "rl_reward_ci_lo": _ci(rl_f)[0],
            "rl_reward_ci_hi": _ci(rl_f)[1],
            "rl_reward_per_seed": [float(v) for v in rl_f],
            "r_gap_mean": float(np.mean(gap)),
            "r_gap_ci_lo": _ci(gap)[0],
            "r_gap_ci_hi": _ci(gap)[1],
            "r_gap_per_seed": [float(v) for v in gap],
            "start_reward_mean": start_reward(rl.mean(axis=1)),
            "convergence_episode": convergence_episode(rl.mean(axis=1), d.episodes),
            "convergence_per_seed": conv_seed,
            "t_convergence_episode": convergence_episode(t.mean(axis=1), d.episodes),
            "optimum": optimum,
            "optimality_gap": og,
            "naive": naive,
            "wall_s": float(d.summary.get("wall_s", float("nan"))),
            "run_episodes_per_s": eps_per_s,
            "env_steps_per_s": steps_per_s,
            "params_sha256": d.summary.get("params_sha256"),
            "run_dir": str(d.run_dir.relative_to(out)) if d.run_dir.is_relative_to(out) else "",
            "density": cell.meta.get("density"),
            "robots": cell.meta.get("robots"),
            "nodes": cell.meta.get("nodes"),
            "graph": cell.meta.get("graph"),
            "preset": cell.meta.get("preset"),
        }
        assert tuple(row) == CELL_COLUMNS  # the declared columns, in order
        rows.append(row)
    return rows


def curve_rows(d: CellData) -> list[dict]:
    """Rows of :data:`CURVE_COLUMNS`: seed mean and min/max over seeds at every point."""
    rows = []
    for c in d.cell.c:
        rl, t = d.curves[c]["rl_reward"], d.curves[c]["t_reward"]
        for k, ep in enumerate(d.episodes):
            rows.append(
                {
                    "cell": d.cell.name,
                    "method": method_name(d.cell.algo, c),
                    "c": c,
                    "episode": int(ep),
                    "rl_reward_mean": float(rl[k].mean()),
                    "rl_reward_lo": float(rl[k].min()),
                    "rl_reward_hi": float(rl[k].max()),
                    "t_reward_mean": float(t[k].mean()),
                    "t_reward_lo": float(t[k].min()),
                    "t_reward_hi": float(t[k].max()),
                }
            )
    return rows


# ---------------------------------------------------------------------------------------------
# extras: exact optimum, reference teams, env throughput (cached in OUT/extras.json)


def _env_fingerprint(env) -> str:
    import hashlib

    from bicl.training.runner import env_summary

    return hashlib.sha256(json.dumps(env_summary(env), sort_keys=True).encode()).hexdigest()[:16]


def extras_key(cell: Cell) -> str:
    """The key of a cell's environment in ``extras.json``: its name, plus its overrides."""
    if not cell.overrides:
        return cell.env
    return f"{cell.env} {json.dumps(dict(cell.overrides), sort_keys=True)}"


def compute_extras(cells: Sequence[Cell], out: Path, enabled: bool = True) -> dict:
    """Per environment: the exact optimum (``bicl.optimum.optimum_return``; None when too large),
    the naive and random reference teams (``bicl.reference``) and, for one environment per route
    preset / graph configuration, the batched env's steps/s against the NumPy reference
    (``bicl.bench.env.bench_env``, small batch). Cached in ``OUT/extras.json``
    (recomputed when an environment's parameters change); ``enabled=False`` uses the cache
    only."""
    import time

    from bicl.training.rundir import atomic_write_json

    path = out / "extras.json"
    try:
        cache = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        cache = {}
    if not enabled:
        return cache
    import jax

    from bicl.envs.registry import make
    from bicl.envs.route import RouteEnv
    from bicl.optimum import optimum_return
    from bicl.reference import naive_team_return, random_team_return

    changed = False
    benched = {v["bench_group"] for v in cache.values() if "bench_group" in v}
    envs = {extras_key(c): (c.env, dict(c.overrides)) for c in cells}
    for name, (env_name, overrides) in envs.items():
        env = make(env_name, **overrides)
        fp = _env_fingerprint(env)
        if cache.get(name, {}).get("fingerprint") == fp:
            continue
        t0 = time.perf_counter()
        entry: dict[str, Any] = {"fingerprint": fp, "optimum": optimum_return(env)}
        entry["optimum_s"] = round(time.perf_counter() - t0, 2)
        key = jax.random.PRNGKey(0)
        entry["naive"] = naive_team_return(env, key, 30)[0]
        entry["random"] = random_team_return(env, key, 30)
        group = env_name if isinstance(env, RouteEnv) else env_name.rsplit("/", 1)[0]
        group += name[len(env_name) :]  # with the overrides, if any
        if group not in benched:  # one per route preset / graph configuration: cheap enough
            from bicl.bench.env import bench_env

            b = bench_env(env, batch=256, steps=100, reps=3, ref_time=0.2)
            entry["jax_steps_per_s"] = b["jax_steps_per_s"]
            entry["reference_steps_per_s"] = b["reference_steps_per_s"]
            entry["bench_group"] = group
            benched.add(group)
        cache[name] = entry
        changed = True
    if changed:
        atomic_write_json(path, cache)
    return cache


# ---------------------------------------------------------------------------------------------
# writers


def _csv_text(rows: Sequence[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        out = []
        for k in columns:
            v = r.get(k)
            if v is None:
                out.append("")
            elif isinstance(v, list):
                out.append(json.dumps(v))  # per-seed values: a JSON list in one cell
            elif isinstance(v, float):
                out.append(repr(v))
            else:
                out.append(str(v))
        w.writerow(out)
    return buf.getvalue()


def _write_rows(folder: Path, stem: str, rows: Sequence[dict], columns: Sequence[str]) -> None:
    from bicl.training.rundir import atomic_write_json, atomic_write_text

    atomic_write_text(folder / f"{stem}.csv", _csv_text(rows, columns))
    if stem == "cells":
        atomic_write_json(folder / f"{stem}.json", [{k: r.get(k) for k in columns} for r in rows])


def marl_eval_export(datas: Sequence[CellData]) -> dict:
    """The cells in marl-eval's raw-data layout (instadeepai/marl-eval README, "Data Structure
    for Raw Experiment data")::

        {env: {task: {algorithm: {run: {"step_<k>": {"step_count": int, metric: [..]},
                                        ..., "absolute_metrics": {metric: [..]}}}}}}

    env = the task family (``route``/``graph``), task = the preset or frozen graph
    (``N4_M4``, ``sparse_3_5/0``), algorithm = ``bicl_c<c>`` or the baseline's name, run =
    ``seed_<i>``, one ``step_<k>`` per evaluation point with ``step_count`` = training episodes
    so far. Metrics: ``return`` (T-Reward, the decentralised return), ``rl_reward``, ``r_gap``,
    each a one-element list (the mean over that point's executions, which marl-eval accepts for
    metrics computed over several episodes). ``absolute_metrics`` holds the final evaluation
    (we keep no separate best-policy evaluation).
    """
    export: dict = {}
    for d in datas:
        family, _, task = d.cell.env.partition("/")
        for c in d.cell.c:
            algo = f"bicl_c{c:g}" if d.cell.algo == "bicl" else d.cell.algo
            a = d.curves[c]
            runs = {}
            for s in range(a["t_reward"].shape[1]):
                steps = {}
                for k, ep in enumerate(d.episodes):
                    t, rl = float(a["t_reward"][k, s]), float(a["rl_reward"][k, s])
                    steps[f"step_{k}"] = {
                        "step_count": int(ep),
                        "return": [t],
                        "rl_reward": [rl],
                        "r_gap": [rl - t],
                    }
                last = steps[f"step_{len(d.episodes) - 1}"]
                steps["absolute_metrics"] = {k: v for k, v in last.items() if k != "step_count"}
                runs[f"seed_{s}"] = steps
            export.setdefault(family, {}).setdefault(task, {})[algo] = runs
    return export


def _f(v: float | None, digits: int = 2) -> str:
    return (
        "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"
    )


def _mci(r: dict, metric: str) -> str:
    """``mean [lo, hi]`` of ``metric`` in a row."""
    return f"{_f(r[f'{metric}_mean'])} [{_f(r[f'{metric}_ci_lo'])}, {_f(r[f'{metric}_ci_hi'])}]"


def _pct(v: float | None) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.1%}"


def _by(rows: Sequence[dict], **where) -> list[dict]:
    return [r for r in rows if all(r.get(k) == v for k, v in where.items())]


# ----- Table I


def table1_markdown(rows: Sequence[dict]) -> str:
    """Table I in the paper's layout: rows environment x {T-Reward, R-Gap}, columns c; mean
    with the 95% CI over seeds; bold: best T-Reward and smallest |R-Gap| per environment."""
    cs = list(TABLE1_C)
    head = "| Environments | Metric | " + " | ".join(f"c={c:g}" for c in cs) + " |"
    lines = [head, "|---|---|" + "---:|" * len(cs)]
    for preset in ROUTE_PRESETS:
        mine = _by(rows, preset=preset)
        if not mine:
            continue
        by_c = {r["c"]: r for r in mine}
        for metric, label in (("t_reward", "T-Reward"), ("r_gap", "R-Gap")):
            vals = {c: by_c[c][f"{metric}_mean"] for c in cs if c in by_c}
            best = (
                max(vals, key=vals.get)
                if metric == "t_reward"
                else min(vals, key=lambda c: abs(vals[c]))
            )
            cells = []
            for c in cs:
                if c not in by_c:
                    cells.append("—")
                    continue
                r = by_c[c]
                text = _mci(r, metric)
                cells.append(f"**{text}**" if c == best else text)
            env = f"*{preset}*" if metric == "t_reward" else ""
            lines.append(f"| {env} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _tex(preset: str) -> str:
    return preset.replace("_", r"\_").replace("*", "*")


def table1_latex(rows: Sequence[dict]) -> str:
    """Table I as a booktabs LaTeX table in the paper's layout (CI in small type under each
    mean)."""
    cs = list(TABLE1_C)
    out = [
        r"\begin{table}[b]",
        r"    \centering",
        r"    \caption{Average reward per episode of different $c_k$ values (bicl reproduction; "
        r"mean over seeds, 95\% bootstrap CI)}",
        r"    \small",
        r"    \setlength{\tabcolsep}{2.5pt}",
        r"    \begin{tabular}{cc" + "c" * len(cs) + "}",
        r"        \toprule",
        r"        \multirow{2}{*}{Environments} & \multirow{2}{*}{Metric} & "
        r"\multirow{2}{*}{\(c_k=0\)} & \multicolumn{"
        + str(len(cs) - 1)
        + r"}{c}{\(\beta=2e^{-3}\)}\\",
        r"         \cmidrule(rl){4-"
        + str(3 + len(cs) - 1)
        + "} &  &  & "
        + " & ".join(f"\\(c={c:g}\\)" for c in cs[1:])
        + r"\\",
        r"        \midrule",
    ]
    first = True
    for preset in ROUTE_PRESETS:
        mine = _by(rows, preset=preset)
        if not mine:
            continue
        if not first:
            out.append(r"        \midrule")
        first = False
        by_c = {r["c"]: r for r in mine}
        for metric, label in (("t_reward", "T-Reward"), ("r_gap", "R-Gap")):
            vals = {c: by_c[c][f"{metric}_mean"] for c in cs if c in by_c}
            best = (
                max(vals, key=vals.get)
                if metric == "t_reward"
                else min(vals, key=lambda c: abs(vals[c]))
            )
            cells = []
            for c in cs:
                if c not in by_c:
                    cells.append("--")
                    continue
                r = by_c[c]
                mean = _f(r[f"{metric}_mean"])
                mean = f"\\textbf{{{mean}}}" if c == best else mean
                ci = f"{_f(r[f'{metric}_ci_lo'])}, {_f(r[f'{metric}_ci_hi'])}"
                cells.append(
                    f"\\begin{{tabular}}{{@{{}}c@{{}}}}{mean}\\\\[-2pt]"
                    f"{{\\tiny [{ci}]}}\\end{{tabular}}"
                )
            env = (
                f"\\multirow{{2}}{{*}}{{\\textit{{{_tex(preset)}}}}}"
                if metric == "t_reward"
                else ""
            )
            out.append(f"        {env}\n        & {label} & " + " & ".join(cells) + r" \\")
    out += [
        r"        \bottomrule",
        r"    \end{tabular}",
        r"    \label{table_results_cts_bicl}",
        r"\end{table}",
    ]
    return "\n".join(out) + "\n"


# ----- Table II


def table2_rows(rows: Sequence[dict]) -> list[dict]:
    """Aggregate the per-graph cells into one row per (configuration, method) of
    :data:`TABLE2_COLUMNS` (see the module docstring)."""
    out = []
    for density in GRAPH_DENSITIES:
        for robots, nodes in GRAPH_CONFIGS:
            for algo in TABLE2_ALGOS:
                mine = _by(rows, density=density, robots=robots, nodes=nodes, algo=algo)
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


def _conv_text(r: dict, digits: int = 2) -> str:
    text = f"{r['convergence_mean'] / 1000:.{digits}f}"
    return f">={text}" if r["_censored"] else text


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
    for density in GRAPH_DENSITIES:
        for robots, nodes in GRAPH_CONFIGS:
            mine = {
                r["_algo"]: r
                for r in agg
                if (r["density"], r["robots"], r["nodes"]) == (density, robots, nodes)
            }
            if not mine:
                continue
            best_t = _strict_best(mine, "t_reward_mean", max)
            best_c = _strict_best(mine, "convergence_mean", min)
            t_cells, c_cells = [], []
            for a in TABLE2_ALGOS:
                if a not in mine:
                    t_cells.append("—")
                    c_cells.append("—")
                    continue
                r = mine[a]
                t = _mci(r, "t_reward")
                cv = f"{_conv_text(r)} ({r['converged_graphs']}/{r['graphs']})"
                t_cells.append(f"**{t}**" if a == best_t else t)
                c_cells.append(f"**{cv}**" if a == best_c else cv)
            lines.append(
                f"| {density.capitalize()} | *{robots}/{nodes}* | "
                + " | ".join(t_cells + c_cells)
                + " |"
            )
    return "\n".join(lines) + "\n"


def table2_latex(agg: Sequence[dict]) -> str:
    """Table II as a booktabs LaTeX table in the paper's layout."""
    names = ["Bi-CL", "MAPPO", "QMIX"]
    out = [
        r"\begin{table}[ht]",
        r"    \centering",
        r"    \caption{Comparison of Average Reward and Convergence time for Running Example (b) "
        r"(bicl reproduction; mean over graphs)}",
        r"    \small",
        r"    \setlength{\tabcolsep}{2.5pt}",
        r"    \begin{tabular}{cccccccc}",
        r"        \toprule",
        r"        \multirow{ 2}{*}{Graph} & "
        r"\multirow{ 2}{*}{\begin{tabular}{@{}c@{}}Robots/\\Nodes\end{tabular}}"
        r"  & \multicolumn{3}{c}{T-Reward} & \multicolumn{3}{c}{Converge ($\times 10^3$)}\\",
        r"        \cmidrule(rl){3-5} \cmidrule(rl){6-8} & & " + " & ".join(names + names) + r" \\",
        r"        \midrule",
    ]
    first = True
    for density in GRAPH_DENSITIES:
        present = [
            (r, n)
            for r, n in GRAPH_CONFIGS
            if any((a["density"], a["robots"], a["nodes"]) == (density, r, n) for a in agg)
        ]
        if not present:
            continue
        if not first:
            out.append(r"        \midrule")
        first = False
        out.append(f"        \\multirow{{{len(present)}}}{{*}}{{{density.capitalize()}}}")
        for robots, nodes in present:
            mine = {
                r["_algo"]: r
                for r in agg
                if (r["density"], r["robots"], r["nodes"]) == (density, robots, nodes)
            }
            best_t = _strict_best(mine, "t_reward_mean", max)
            best_c = _strict_best(mine, "convergence_mean", min)
            t_cells, c_cells = [], []
            for a in TABLE2_ALGOS:
                if a not in mine:
                    t_cells.append("--")
                    c_cells.append("--")
                    continue
                t = _f(mine[a]["t_reward_mean"])
                cv = _conv_text(mine[a]).replace(">=", r"$\geq$")
                t_cells.append(f"\\textbf{{{t}}}" if a == best_t else t)
                c_cells.append(f"\\textbf{{{cv}}}" if a == best_c else cv)
            out.append(
                f"        & \\textit{{{robots}/{nodes}}}\n        & "
                + " & ".join(t_cells + c_cells)
                + r" \\"
            )
    out += [
        r"        \bottomrule",
        r"    \end{tabular}",
        r"    \label{table_results_alg_bicl}",
        r"\end{table}",
    ]
    return "\n".join(out) + "\n"


# ----- figures


def _panel_series(d: CellData, c: float, metric: str, label: str, ls: str = "-") -> dict:
    a = d.curves[c][metric]
    return {
        "label": label,
        "episodes": d.episodes,
        "mean": a.mean(axis=1),
        "lo": a.min(axis=1),
        "hi": a.max(axis=1),
        "ls": ls,
    }


def plot_alignment(datas: Sequence[CellData], path: Path) -> Path | None:
    from bicl import plots

    if not datas:
        return None
    d = datas[0]
    panels = []
    for c in d.cell.c:
        a = d.curves[c]
        panels.append(
            {
                "c": c,
                "episodes": d.episodes,
                "rl_mean": a["rl_reward"].mean(axis=1),
                "rl_lo": a["rl_reward"].min(axis=1),
                "rl_hi": a["rl_reward"].max(axis=1),
                "t_mean": a["t_reward"].mean(axis=1),
                "t_final": float(a["t_reward"][-1].mean()),
            }
        )
    seeds = d.curves[d.cell.c[0]]["rl_reward"].shape[1]
    return plots.plot_alignment_panels(
        panels,
        path,
        title=f"Bi-CL on {d.cell.env}: RL-Reward (mean of {seeds} seeds, band: range) and "
        "T-Reward (red dashes) per alignment penalty c",
    )


def plot_route_baselines(datas: Sequence[CellData], path: Path) -> Path | None:
    from bicl import plots

    panels = []
    for preset in ROUTE_PRESETS:
        mine = [d for d in datas if d.cell.meta.get("preset") == preset]
        if not mine:
            continue
        series = []
        for d in mine:
            c = d.cell.c[0]
            name = method_name(d.cell.algo, c)
            if d.cell.algo == "bicl":
                series.append(_panel_series(d, c, "rl_reward", f"{name} RL-Reward"))
                series.append(_panel_series(d, c, "t_reward", f"{name} T-Reward", "--"))
            else:
                series.append(_panel_series(d, c, "t_reward", name))
        panels.append({"title": f"route/{preset}", "series": series})
    if not panels:
        return None
    return plots.plot_method_panels(
        panels, path, title="Bi-CL vs baselines (mean over seeds, band: range over seeds)"
    )


# ---------------------------------------------------------------------------------------------
# claims (`docs/reproduce.md`): verdicts computed from the rows


@dataclasses.dataclass
class Claim:
    """One checked claim: ``verdict`` is ``held``, ``partly held (k/n)``, ``did not hold`` or
    ``not checked`` (with why); ``evidence`` lists the numbers the verdict rests on."""

    target: str
    claim: str
    verdict: str
    evidence: list[str]


def _verdict(results: Sequence[bool]) -> str:
    if not results:
        return "not checked"
    k = sum(bool(r) for r in results)
    if k == len(results):
        return "held"
    if k == 0:
        return "did not hold"
    return f"partly held ({k}/{len(results)})"


def _overlap(a: dict, b: dict, metric: str = "t_reward") -> bool:
    return not (
        a[f"{metric}_ci_hi"] < b[f"{metric}_ci_lo"] or b[f"{metric}_ci_hi"] < a[f"{metric}_ci_lo"]
    )


def _comparable(ours: dict, base: dict) -> bool:
    """Bi-CL's final T-Reward is not clearly below the baseline's (see COMPARABLE_TOL)."""
    slack = COMPARABLE_TOL * abs(base["t_reward_mean"])
    return ours["t_reward_mean"] >= base["t_reward_mean"] - slack or _overlap(ours, base)


def _conv(v: int | None) -> float:
    return math.inf if v is None else float(v)


def claims_table1(rows: Sequence[dict]) -> list[Claim]:
    """Table I claims of `docs/reproduce.md`, each checked per route preset."""
    per_env = {}
    for preset in ROUTE_PRESETS:
        by_c = {r["c"]: r for r in _by(rows, preset=preset, target="table1")}
        if set(TABLE1_C) <= set(by_c):
            per_env[preset] = by_c
    if not per_env:
        why = "not checked (no complete Table I cell: all five c values are needed)"
        return [
            Claim("table1", text, why, [])
            for text in (
                "R-Gap shrinks as c grows",
                "c = 0 gives the worst T-Reward",
                "the best T-Reward is at a moderate c (5-10)",
                "very large c (50) hurts training",
            )
        ]
    shrink, worst0, moderate, large = [], [], [], []
    ev_s, ev_w, ev_m, ev_l = [], [], [], []
    for preset, by_c in per_env.items():
        cs = sorted(by_c)
        gaps = [by_c[c]["r_gap_mean"] for c in cs]
        rho = _spearman(cs, gaps)
        ok = gaps[-1] < gaps[0] and rho < 0
        shrink.append(ok)
        sep = by_c[cs[-1]]["r_gap_ci_hi"] < by_c[cs[0]]["r_gap_ci_lo"]
        ev_s.append(
            f"{preset}: R-Gap c=0 {gaps[0]:.2f} -> c=50 {gaps[-1]:.2f}, Spearman(c, R-Gap) "
            f"{rho:+.2f}{', CIs separated' if sep else ', CIs overlap'}"
        )
        t = {c: by_c[c]["t_reward_mean"] for c in cs}
        lowest = min(t, key=t.get)
        worst0.append(lowest == 0.0)
        ev_w.append(
            f"{preset}: lowest T-Reward at c={lowest:g} ({t[lowest]:.2f}; c=0 {t[0.0]:.2f})"
        )
        best = max(t, key=t.get)
        moderate.append(best in (5.0, 10.0))
        ev_m.append(f"{preset}: best T-Reward at c={best:g} ({t[best]:.2f})")
        best_mod = max(t[5.0], t[10.0])
        rl50, rl10 = by_c[50.0]["rl_reward_mean"], by_c[10.0]["rl_reward_mean"]
        large.append(t[50.0] < best_mod and rl50 < rl10)
        ev_l.append(
            f"{preset}: c=50 T {t[50.0]:.2f} vs best of c=5/10 {best_mod:.2f}; "
            f"RL c=50 {rl50:.2f} vs c=10 {rl10:.2f}"
        )
    return [
        Claim(
            "table1",
            "R-Gap shrinks as c grows (R-Gap at c=50 below c=0 and a negative rank correlation)",
            _verdict(shrink),
            ev_s,
        ),
        Claim("table1", "c = 0 gives the worst T-Reward", _verdict(worst0), ev_w),
        Claim("table1", "the best T-Reward is at a moderate c (5 or 10)", _verdict(moderate), ev_m),
        Claim(
            "table1",
            "very large c (50) hurts training: T-Reward and RL-Reward below c = 5/10",
            _verdict(large),
            ev_l,
        ),
    ]


def _ranks(v: Sequence[float]) -> np.ndarray:
    """Ranks with ties averaged (R-Gaps are often exactly equal, e.g. 0 once aligned)."""
    v = np.asarray(v, np.float64)
    order = np.argsort(v, kind="stable")
    ranks = np.empty(len(v))
    ranks[order] = np.arange(len(v), dtype=np.float64)
    for value in np.unique(v):
        tie = v == value
        ranks[tie] = ranks[tie].mean()
    return ranks


def _spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (0 when either side is constant)."""
    rx, ry = _ranks(x), _ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])


def claims_alignment(rows: Sequence[dict]) -> list[Claim]:
    """The alignment figure's reading (N4_M4): with small c the training reward overstates the
    decentralised one, and the gap closes as c grows."""
    by_c = {r["c"]: r for r in _by(rows, target="fig-alignment")}
    if not set(TABLE1_C) <= set(by_c):
        return [
            Claim(
                "fig-alignment",
                "R-Gap is large for small c and diminishes as c grows",
                "not checked (cell missing)",
                [],
            )
        ]
    cs = sorted(by_c)
    small, big = by_c[cs[0]], by_c[cs[-1]]
    ok = [small["r_gap_ci_lo"] > 0, abs(big["r_gap_mean"]) < abs(small["r_gap_mean"])]
    ev = [
        f"c=0: RL {small['rl_reward_mean']:.2f}, T {small['t_reward_mean']:.2f}, R-Gap "
        f"{small['r_gap_mean']:.2f} [{small['r_gap_ci_lo']:.2f}, {small['r_gap_ci_hi']:.2f}]",
        f"c=50: R-Gap {big['r_gap_mean']:.2f} [{big['r_gap_ci_lo']:.2f}, {big['r_gap_ci_hi']:.2f}]",
        "R-Gap by c: " + ", ".join(f"c={c:g} {by_c[c]['r_gap_mean']:.2f}" for c in cs),
    ]
    return [
        Claim(
            "fig-alignment",
            "R-Gap is large (CI above 0) at c = 0 and smaller in magnitude at c = 50",
            _verdict([all(ok)]),  # one claim, both conditions
            ev,
        )
    ]


def claims_route_baselines(rows: Sequence[dict]) -> list[Claim]:
    """Route comparison claims (`docs/reproduce.md`): Bi-CL c = 10 vs MADDPG, QMIX, per preset."""
    comparable, faster, higher = [], [], []
    ev_c, ev_f, ev_h = [], [], []
    mine = _by(rows, target="fig-route-baselines")
    for preset in ROUTE_PRESETS:
        ours = _by(mine, preset=preset, algo="bicl")
        for b in ("maddpg", "qmix"):
            theirs = _by(mine, preset=preset, algo=b)
            if not ours or not theirs:
                continue
            o, t = ours[0], theirs[0]
            name = f"{preset} vs {t['method']}"
            comparable.append(_comparable(o, t))
            ev_c.append(f"{name}: T {o['t_reward_mean']:.2f} vs {t['t_reward_mean']:.2f}")
            faster.append(_conv(o["convergence_episode"]) < _conv(t["convergence_episode"]))
            ev_f.append(
                f"{name}: converged at {_ep(o['convergence_episode'])} vs "
                f"{_ep(t['convergence_episode'])}"
            )
            higher.append(o["start_reward_mean"] > t["start_reward_mean"])
            ev_h.append(
                f"{name}: start {o['start_reward_mean']:.2f} vs {t['start_reward_mean']:.2f}"
            )
    return [
        Claim(
            "fig-route-baselines",
            f"comparable final reward (T-Reward at most {COMPARABLE_TOL:.0%} below, or CIs "
            "overlap)",
            _verdict(comparable),
            ev_c,
        ),
        Claim(
            "fig-route-baselines",
            "faster convergence (earlier convergence episode; not converged counts as never)",
            _verdict(faster),
            ev_f,
        ),
        Claim(
            "fig-route-baselines",
            "higher starting reward (RL-Reward over the first 10% of the evaluation points)",
            _verdict(higher),
            ev_h,
        ),
    ]


def _ep(v: int | None) -> str:
    return "not converged" if v is None else f"episode {v}"


def claims_table2(agg: Sequence[dict]) -> list[Claim]:
    """Table II claims (paper §V-B): Bi-CL's T-Reward comparable to MAPPO's and QMIX's, and
    fewer episodes to converge, per graph configuration."""
    comparable, faster = [], []
    ev_c, ev_f = [], []
    for density in GRAPH_DENSITIES:
        for robots, nodes in GRAPH_CONFIGS:
            mine = {
                r["_algo"]: r
                for r in agg
                if (r["density"], r["robots"], r["nodes"]) == (density, robots, nodes)
            }
            if "bicl" not in mine:
                continue
            o = mine["bicl"]
            for b in ("mappo", "qmix"):
                if b not in mine:
                    continue
                t = mine[b]
                name = f"{density} {robots}/{nodes} vs {t['method']}"
                comparable.append(_comparable(o, t))
                ev_c.append(f"{name}: T {o['t_reward_mean']:.2f} vs {t['t_reward_mean']:.2f}")
                faster.append(o["convergence_mean"] < t["convergence_mean"])
                ev_f.append(f"{name}: converge {_conv_text(o)} vs {_conv_text(t)} x10^3 episodes")
    return [
        Claim(
            "table2",
            f"Bi-CL's T-Reward is comparable to MAPPO's and QMIX's (at most "
            f"{COMPARABLE_TOL:.0%} below, or CIs over graphs overlap)",
            _verdict(comparable),
            ev_c,
        ),
        Claim(
            "table2",
            "Bi-CL needs fewer episodes to converge than MAPPO and QMIX",
            _verdict(faster),
            ev_f,
        ),
    ]


# ---------------------------------------------------------------------------------------------
# REPORT.md


def _versions(datas: Sequence[CellData]) -> str:
    for d in datas:
        v = d.config.get("versions")
        if v:
            return ", ".join(f"{k} {val}" for k, val in v.items())
    return "unknown"


def _side_by_side_table1(rows: Sequence[dict]) -> list[str]:
    lines = [
        "| Env | c | T-Reward (ours) [95% CI] | T-Reward (paper) | R-Gap (ours) [95% CI] | "
        "R-Gap (paper) | optimum | optimality gap | naive team |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for preset in ROUTE_PRESETS:
        for r in sorted(_by(rows, preset=preset), key=lambda r: r["c"]):
            k = TABLE1_C.index(r["c"]) if r["c"] in TABLE1_C else None
            paper = PAPER_TABLE1[preset]
            lines.append(
                f"| {preset} | {r['c']:g} | {_f(r['t_reward_mean'])} [{_f(r['t_reward_ci_lo'])}, "
                f"{_f(r['t_reward_ci_hi'])}] | {'—' if k is None else _f(paper['t_reward'][k])} | "
                f"{_f(r['r_gap_mean'])} [{_f(r['r_gap_ci_lo'])}, {_f(r['r_gap_ci_hi'])}] | "
                f"{'—' if k is None else _f(paper['r_gap'][k])} | {_f(r['optimum'])} | "
                f"{_pct(r['optimality_gap'])} | {_f(r['naive'])} |"
            )
    return lines


def _cost_lines(datas: Sequence[CellData], out: Path, extras: dict) -> list[str]:
    """Wall time and throughput of each run directory behind ``datas`` (a reused directory is
    listed once, with the cells it serves)."""
    lines = [
        "| run directory | serves | runs | episodes | wall (s) | run-episodes/s | "
        "training env steps/s |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    by_dir: dict[Path, list[CellData]] = {}
    for d in datas:
        by_dir.setdefault(d.run_dir, []).append(d)
    for run_dir, ds in by_dir.items():
        d = ds[0]
        eps_s, steps_s = _throughput(d)
        rel = run_dir.relative_to(out) if run_dir.is_relative_to(out) else run_dir
        lines.append(
            f"| {rel} | {', '.join(x.cell.path for x in ds)} | {d.lengths.shape[1]} | "
            f"{int(d.summary['episodes'])} | {_f(float(d.summary.get('wall_s', 0.0)), 0)} | "
            f"{_f(eps_s, 1)} | {_f(steps_s, 0)} |"
        )
    total = sum(float(ds[0].summary.get("wall_s", 0.0)) for ds in by_dir.values())
    lines += ["", f"Total training wall time of these run directories: {total:.0f} s."]
    bench = [(k, v) for k, v in extras.items() if v.get("jax_steps_per_s")]
    if bench:
        lines += [
            "",
            "Raw environment throughput (`bicl.bench.env`, batch 256 x 100 steps, random actions; "
            "NumPy/Gymnasium reference for comparison):",
            "",
            "| env | batched JAX steps/s | NumPy reference steps/s |",
            "|---|---:|---:|",
        ]
        lines += [
            f"| {k} | {v['jax_steps_per_s']:.3g} | {v['reference_steps_per_s']:.3g} |"
            for k, v in bench
        ]
    return lines


def projection(datas: Sequence[CellData], settings: Settings) -> list[dict]:
    """Projected wall time of each trained run directory at full settings, from its measured
    rates: compile time (wall at the first training chunk minus one steady chunk) plus the
    steady seconds per run-episode times the full run-episodes (paper budget, 3 seeds per c,
    Table II scaled to its 15 graphs per configuration). Assumes the cost grows linearly with the
    number of runs (on 2 cores vmapping leaves little parallel slack) and ignores the change in
    evaluation frequency and executions."""
    from bicl.reproduce.experiments import GRAPH_EPISODES, GRAPHS_PER_CONFIG, QUICK
    from bicl.training.rundir import read_metrics_jsonl

    out = []
    for d in datas:
        if d.reused:
            continue
        rows = read_metrics_jsonl(d.run_dir / "metrics.jsonl")
        walls = {int(r["episode"]): float(r["wall_s"]) for r in rows}
        eps = sorted(walls)
        if len(eps) < 4:
            continue
        runs = d.lengths.shape[1]
        steady = (walls[eps[-1]] - walls[eps[2]]) / ((eps[-1] - eps[2]) * runs)
        compile_s = max(0.0, walls[eps[1]] - steady * (eps[1] - eps[0]) * runs)
        table2 = d.cell.target == "table2"
        full_eps = GRAPH_EPISODES if table2 else ROUTE_EPISODES
        full_runs = 3 * len(d.config["c"])
        scale = GRAPHS_PER_CONFIG / (settings.graphs or QUICK.graphs) if table2 else 1.0
        out.append(
            {
                "cell": d.cell.path,
                "compile_s": compile_s,
                "s_per_run_episode": steady,
                "full_s": scale * (compile_s + steady * full_eps * full_runs),
            }
        )
    return out


def _image(out: Path, rel: str, alt: str) -> list[str]:
    """A Markdown image line for ``rel`` if that figure has been drawn."""
    return [f"![{alt}]({rel})", ""] if (out / rel).exists() else []


def report_markdown(
    per_target: dict[str, dict], settings: Settings, out: Path, run_info: dict | None
) -> str:
    """The text of ``REPORT.md`` from the per-target results (see :func:`build_report`)."""
    datas = [d for t in per_target.values() for d in t["data"]]
    lines = ["# bicl reproduction report", ""]
    if settings.quick:
        lines += [
            "> **Quick smoke run (`--quick`), not the reproduction.** A few hundred episodes or "
            "fewer, 2 seeds, few graphs: these numbers show that the pipeline works end to end; "
            "they say nothing about the paper's claims. The verdicts below are computed the same "
            "way as for a full run, on these tiny trainings.",
            "",
        ]
    if run_info:
        lines += [
            f"Command: `{run_info.get('command', '')}`  ",
            f"Finished: {run_info.get('finished', '')}, "
            f"grid wall time {run_info.get('wall_s', 0):.0f} s (this invocation).  ",
        ]
    lines += [
        f"Settings: seeds {settings.resolved_seeds()} (base seed {settings.seed}), "
        f"episodes {settings.episodes or ('quick' if settings.quick else 'paper budget')}, "
        f"quick {settings.quick}.  ",
        f"Versions: {_versions(datas)}.",
        "",
        "Numbers: values at the last evaluation point; mean over seeds with the 95% percentile "
        "bootstrap CI over seeds in brackets. T-Reward = decentralised execution (moves + "
        "imitation guards, no optimiser), RL-Reward = moves + the optimiser's guards, R-Gap = "
        "RL - T. Returns are undiscounted and unshaped, goal bonus included. Our route and graph "
        "layouts are our own (the paper publishes none), so absolute values differ from the "
        "paper's; directions and gaps are what we compare. Optimum = exact centralised optimum "
        "(`bicl.optimum`; route: over integer velocities, a lower bound on the true optimum), "
        "optimality gap = (optimum - T-Reward) / |optimum|; naive team = all robots at the best "
        "constant speed with greedy guards (`bicl.reference`).",
        "",
    ]
    claims: list[Claim] = []
    for name in ORDER:
        t = TARGETS[name]
        info = per_target.get(name)
        lines += [f"## {t.title}", "", f"Paper: {t.paper}. Files: `{name}/`.", ""]
        if info is None or not info["rows"]:
            lines += ["Not run yet (no finished cell).", ""]
            continue
        rows = info["rows"]
        n_cells, n_have = info["n_cells"], len(info["data"])
        if n_have < n_cells:
            lines += [f"**Incomplete: {n_have} of {n_cells} cells have results.**", ""]
        if name == "table1":
            lines += [
                "Our Table I (paper layout):",
                "",
                table1_markdown(rows),
                "Beside the paper:",
                "",
            ]
            lines += _side_by_side_table1(rows) + [""]
            claims += claims_table1(rows)
        elif name == "fig-alignment":
            lines += _image(out, "fig-alignment/fig_alignment.png", "alignment figure")
            lines += (
                [
                    "| c | RL-Reward | T-Reward | R-Gap [95% CI] |",
                    "|---:|---:|---:|---:|",
                ]
                + [
                    f"| {r['c']:g} | {_f(r['rl_reward_mean'])} | {_f(r['t_reward_mean'])} | "
                    f"{_f(r['r_gap_mean'])} [{_f(r['r_gap_ci_lo'])}, {_f(r['r_gap_ci_hi'])}] |"
                    for r in rows
                ]
                + [""]
            )
            claims += claims_alignment(rows)
        elif name == "fig-route-baselines":
            lines += _image(out, "fig-route-baselines/fig_route_baselines.png", "route baselines")
            lines += (
                [
                    "| preset | method | final T-Reward [95% CI] | start reward | converged at | "
                    "optimum | optimality gap |",
                    "|---|---|---:|---:|---:|---:|---:|",
                ]
                + [
                    f"| {r['preset']} | {r['method']} | {_mci(r, 't_reward')} | "
                    f"{_f(r['start_reward_mean'])} | {_ep(r['convergence_episode'])} | "
                    f"{_f(r['optimum'])} | {_pct(r['optimality_gap'])} |"
                    for r in rows
                ]
                + [""]
            )
            claims += claims_route_baselines(rows)
        elif name == "table2":
            agg = info["agg"]
            lines += [
                "Our Table II (paper layout; convergence: mean over graphs, '>=' where some "
                "did not "
                "converge within the budget, (converged/graphs)):",
                "",
                table2_markdown(agg),
                "Beside the paper:",
                "",
            ]
            lines += [
                "| Graph | Robots/Nodes | method | T-Reward (ours) [95% CI over graphs] | IQM | "
                "T-Reward (paper) | Converge x10^3 (ours) | Converge x10^3 (paper) | "
                "optimum (mean) | optimality gap (mean) |",
                "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
            ]
            for r in agg:
                p = PAPER_TABLE2[(r["density"], r["robots"], r["nodes"])]
                gap = r["optimality_gap_mean"]
                lines.append(
                    f"| {r['density']} | {r['robots']}/{r['nodes']} | {r['method']} | "
                    f"{_mci(r, 't_reward')} | {_f(r['t_reward_iqm'])} | "
                    f"{_f(p['t_reward'][r['_algo']])} | "
                    f"{_conv_text(r)} ({r['converged_graphs']}/{r['graphs']}) | "
                    f"{_f(p['converge_k'][r['_algo']])} | {_f(r['optimum_mean'])} | "
                    f"{_pct(gap)} |"
                )
            lines.append("")
            claims += claims_table2(agg)
        lines += ["Cost (training wall time of each run directory, compilation included):", ""]
        lines += _cost_lines(info["data"], out, info["extras"]) + [""]
        if info["diverged"]:
            lines += (
                ["Cells that diverged or failed (left out):", ""]
                + [f"- {k}: {v}" for k, v in info["diverged"].items()]
                + [""]
            )
    lines += [
        "## Claims (`docs/reproduce.md` and the paper's text)",
        "",
        "| target | claim | verdict | evidence |",
        "|---|---|---|---|",
    ]
    for cl in claims:
        lines.append(
            f"| {cl.target} | {cl.claim} | **{cl.verdict}** | {'<br>'.join(cl.evidence) or '—'} |"
        )
    lines.append("")
    if settings.quick:
        proj = projection(datas, settings)
        if proj:
            own = proj
            total = sum(p["full_s"] for p in own)
            lines += (
                [
                    "## Projected full run (from this quick run's measured rates)",
                    "",
                    "Per cell: compile time + steady seconds per run-episode x full run-episodes "
                    "(paper budget, 3 seeds, 15 graphs per Table II configuration), assuming cost "
                    "linear in runs; measured on this machine under its load at the time.",
                    "",
                    "| cell | compile (s) | s per run-episode | projected full (h) |",
                    "|---|---:|---:|---:|",
                ]
                + [
                    f"| {p['cell']} | {p['compile_s']:.0f} | {p['s_per_run_episode']:.4f} | "
                    f"{p['full_s'] / 3600:.2f} |"
                    for p in own
                ]
                + [
                    "",
                    "Total (cells trained here, reused ones counted once): "
                    f"**{total / 3600:.1f} h**.",
                    "",
                ]
            )
    return "\n".join(lines)


def build_report(
    out: str | Path,
    settings: Settings,
    *,
    targets: Sequence[Target] | None = None,
    extras: bool = True,
    run_info: dict | None = None,
    diverged: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Write every target's files (``Target.outputs``) for the cells that have results, and
    ``OUT/REPORT.md`` over all targets. ``targets``: which targets' files to (re)write (default
    all that have any results); REPORT.md always covers every target. ``extras``: compute the
    exact optimum, reference teams and env throughput of each environment (cached in
    ``OUT/extras.json``); False uses only what the cache holds. Returns ``{target: {"rows",
    "data", ...}}`` plus ``"REPORT.md"``: its path."""
    from bicl.training.rundir import atomic_write_json, atomic_write_text

    out = Path(out)
    write = {t.name for t in targets} if targets is not None else set(ORDER)
    per_target: dict[str, dict] = {}
    loaded = {name: load_target(TARGETS[name], out, settings) for name in ORDER}
    cells = [d.cell for name in ORDER for d in loaded[name]]
    extra = compute_extras(cells, out, enabled=extras) if cells else {}
    for name in ORDER:
        datas = loaded[name]
        if not datas:
            continue
        t = TARGETS[name]
        rows = [r for d in datas for r in cell_entries(d, extra, out)]
        info = {
            "rows": rows,
            "data": datas,
            "n_cells": len(t.cells(settings)),
            "extras": {k: v for k, v in extra.items() if k in {extras_key(d.cell) for d in datas}},
            "diverged": {k: v for k, v in (diverged or {}).items() if k.startswith(f"{name}/")},
        }
        if name == "table2":
            info["agg"] = table2_rows(rows)
        per_target[name] = info
        if name not in write:
            continue
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        _write_rows(folder, "cells", rows, CELL_COLUMNS)
        atomic_write_json(folder / "marl_eval.json", marl_eval_export(datas))
        if name == "table1":
            atomic_write_text(folder / "table1.md", table1_markdown(rows))
            atomic_write_text(folder / "table1.tex", table1_latex(rows))
        elif name == "fig-alignment":
            _write_rows(folder, "curves", [r for d in datas for r in curve_rows(d)], CURVE_COLUMNS)
            plot_alignment(datas, folder / "fig_alignment.png")
        elif name == "fig-route-baselines":
            _write_rows(folder, "curves", [r for d in datas for r in curve_rows(d)], CURVE_COLUMNS)
            plot_route_baselines(datas, folder / "fig_route_baselines.png")
        elif name == "table2":
            agg = info["agg"]
            _write_rows(folder, "table2_rows", agg, TABLE2_COLUMNS)
            atomic_write_text(folder / "table2.md", table2_markdown(agg))
            atomic_write_text(folder / "table2.tex", table2_latex(agg))
    path = atomic_write_text(
        out / "REPORT.md", report_markdown(per_target, settings, out, run_info)
    )
    return {**per_target, "REPORT.md": path}
