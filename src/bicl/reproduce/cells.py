"""A finished cell as the report reads it: its learning curves, its per-c numbers and the files
every target writes from them (``cells.csv``/``.json``, ``curves.csv``, ``marl_eval.json``).

Conventions (also in ``docs/reproduce.md``):

* a cell's numbers are taken at its **last evaluation point**; means and **95% percentile
  bootstrap CIs over seeds** (:func:`bicl.analysis.stats.bootstrap_ci`), with every seed's value
  listed;
* the **convergence episode** (`docs/training.md`, :func:`bicl.analysis.stats.convergence_episode`)
is
  read from the seed-mean RL-Reward curve, as the paper does for Bi-CL ("the RL-Reward curve can
  represent the convergence"); for the baselines RL-Reward *is* their decentralised return. The
  T-Reward version is in ``t_convergence_episode``;
* the **start reward** is the mean of the seed-mean RL-Reward curve over the first 10% of the
  evaluation points (at least one: episode 0), the "starting reward" of the route comparison.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bicl.analysis.optimum import optimality_gap
from bicl.analysis.stats import bootstrap_ci, convergence_episode
from bicl.experiments.rundir import read_json, read_metrics_jsonl
from bicl.reproduce.experiments import Cell, method_name
from bicl.reproduce.extras import extras_key

#: columns of cells.csv / keys of each record of cells.json: one row per (cell, c)
CELL_COLUMNS: tuple[str, ...] = (
    "target",
    "cell",
    "env",
    "algo",
    "method",
    "c",
    "seeds",
    "episodes",
    "t_reward_mean",
    "t_reward_ci_lo",
    "t_reward_ci_hi",
    "t_reward_per_seed",
    "rl_reward_mean",
    "rl_reward_ci_lo",
    "rl_reward_ci_hi",
    "rl_reward_per_seed",
    "r_gap_mean",
    "r_gap_ci_lo",
    "r_gap_ci_hi",
    "r_gap_per_seed",
    "start_reward_mean",
    "convergence_episode",
    "convergence_per_seed",
    "t_convergence_episode",
    "optimum",
    "optimality_gap",
    "naive",
    "wall_s",
    "run_episodes_per_s",
    "env_steps_per_s",
    "params_sha256",
    "run_dir",
    "density",
    "robots",
    "nodes",
    "graph",
    "preset",
)
#: columns of curves.csv: the seed-mean learning curves behind the figures
CURVE_COLUMNS: tuple[str, ...] = (
    "cell",
    "method",
    "c",
    "episode",
    "rl_reward_mean",
    "rl_reward_lo",
    "rl_reward_hi",
    "t_reward_mean",
    "t_reward_lo",
    "t_reward_hi",
)
#: the files every target writes (relative to ``OUT/<target>/``) with their columns
COMMON_OUTPUTS: dict[str, tuple[str, ...]] = {
    "cells.csv": CELL_COLUMNS,
    "cells.json": CELL_COLUMNS,
    "marl_eval.json": (),
}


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


def _row_c(row: dict) -> float:
    # a baseline's run may record no c (it takes none): it is the cell's c = 0
    return float(row.get("c") or 0.0)


def load_cell(cell: Cell, run_dir: Path) -> CellData:
    """The curves of ``cell``'s runs in the finished ``run_dir`` that serves it (its own or an
    equivalent cell's: :func:`bicl.reproduce.run.locate`)."""
    summary = read_json(run_dir / "summary.json", "run summary")
    config = read_json(run_dir / "config.json", "run configuration")
    rows = read_metrics_jsonl(run_dir / "metrics.jsonl")
    episodes = np.asarray(sorted({int(r["episode"]) for r in rows}))
    index = {int(e): k for k, e in enumerate(episodes)}
    curves: dict[float, dict[str, np.ndarray]] = {}
    for c in cell.c:
        # a group's run directory (its runs name their env) serves each member's cell
        mine = [r for r in rows if _row_c(r) == c and r.get("env", cell.env) == cell.env]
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


def start_reward(curve: np.ndarray) -> float:
    """Mean of a seed-mean curve over its first 10% of evaluation points (at least one)."""
    k = max(1, int(round(0.1 * len(curve))))
    return float(np.mean(curve[:k]))


def throughput(d: CellData) -> tuple[float | None, float | None]:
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


def _mean_ci(prefix: str, values: np.ndarray) -> dict:
    lo, hi = bootstrap_ci(values)
    return {
        f"{prefix}_mean": float(np.mean(values)),
        f"{prefix}_ci_lo": lo,
        f"{prefix}_ci_hi": hi,
        f"{prefix}_per_seed": [float(v) for v in values],
    }


def cell_entries(d: CellData, extras: dict, out: Path) -> list[dict]:
    """One row of :data:`CELL_COLUMNS` per c of the cell; ``extras``: ``extras.json``'s
    entries (:mod:`bicl.reproduce.extras`)."""

    cell = d.cell
    env_extra = extras.get(extras_key(cell), {})
    reference = d.summary.get("reference") or {}
    reference = reference.get("members", {}).get(cell.env, reference)  # a group's member
    # the run's own summary has the optimum when it was known at training time (table or small)
    optimum = env_extra.get("optimum", reference.get("optimum"))
    naive = reference.get("naive", env_extra.get("naive"))
    eps_per_s, steps_per_s = throughput(d)
    rows = []
    for c in cell.c:
        a = d.curves[c]
        rl, t = a["rl_reward"], a["t_reward"]
        rl_f, t_f = rl[-1], t[-1]
        conv_seed = [convergence_episode(rl[:, s], d.episodes) for s in range(rl.shape[1])]
        stats = {
            **_mean_ci("t_reward", t_f),
            **_mean_ci("rl_reward", rl_f),
            **_mean_ci("r_gap", rl_f - t_f),
        }
        row = {
            "target": cell.target,
            "cell": cell.name,
            "env": cell.env,
            "algo": cell.algo,
            "method": method_name(cell.algo, c),
            "c": c,
            "seeds": int(rl.shape[1]),
            "episodes": int(d.episodes[-1]),
            **stats,
            "start_reward_mean": start_reward(rl.mean(axis=1)),
            "convergence_episode": convergence_episode(rl.mean(axis=1), d.episodes),
            "convergence_per_seed": conv_seed,
            "t_convergence_episode": convergence_episode(t.mean(axis=1), d.episodes),
            "optimum": optimum,
            "optimality_gap": optimality_gap(optimum, stats["t_reward_mean"]),
            "naive": naive,
            "wall_s": float(d.summary.get("wall_s", float("nan"))),
            "run_episodes_per_s": eps_per_s,
            "env_steps_per_s": steps_per_s,
            "params_sha256": d.summary.get("params_sha256"),
            "run_dir": str(d.run_dir.relative_to(out)) if d.run_dir.is_relative_to(out) else "",
            **{k: cell.meta.get(k) for k in ("density", "robots", "nodes", "graph", "preset")},
        }
        assert tuple(row) == CELL_COLUMNS  # the declared columns, in order
        rows.append(row)
    return rows


def curve_rows(datas: Sequence[CellData]) -> list[dict]:
    """Rows of :data:`CURVE_COLUMNS`: seed mean and min/max over seeds at every point."""
    rows = []
    for d in datas:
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
