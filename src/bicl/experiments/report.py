"""Final numbers of a training run: ``summary.json``, ``report.md`` and the rich table.

Numbers are taken at the last evaluation point. Means and 95% bootstrap CIs are over seeds (per
``c`` for Bi-CL); the convergence episode (`docs/training.md`) is read from the seed-mean
RL-Reward curve of each ``c``. With one ``c`` the top-level fields are that ``c``'s; with several
they pool every run and ``per_c`` holds the per-``c`` entries (the meaningful ones). A baseline's
runs have no ``c``: its summary has neither ``c`` nor ``per_c``, the top level is over its seeds.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from rich.table import Table

from bicl.analysis.optimum import optimality_gap
from bicl.analysis.stats import bootstrap_ci, convergence_episode, iqm
from bicl.experiments.config import run_groups
from bicl.experiments.rundir import atomic_write_text


def params_sha256(params: Any) -> str:
    """sha256 over the raw bytes of every leaf of ``params`` in tree order (C-contiguous)."""
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(params):
        digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return digest.hexdigest()


def curves(history: Sequence[dict], name: str) -> np.ndarray:
    """float[P, R] of metric ``name`` over the evaluation points (NaN where missing)."""
    n_runs = len(next(iter(history[0]["metrics"].values())))
    out = np.full((len(history), n_runs), np.nan)
    for p, point in enumerate(history):
        if name in point["metrics"]:
            out[p] = np.asarray(point["metrics"][name], np.float64)
    return out


def _stats(rl_final, t_final, rl_curve, episodes, optimum: float | None = None) -> dict:
    gap = rl_final - t_final
    return {
        "t_reward_mean": float(np.mean(t_final)),
        "t_reward_ci95": list(bootstrap_ci(t_final)),
        "t_reward_iqm": iqm(t_final),
        "rl_reward_mean": float(np.mean(rl_final)),
        "rl_reward_ci95": list(bootstrap_ci(rl_final)),
        "r_gap_mean": float(np.mean(gap)),
        "r_gap_ci95": list(bootstrap_ci(gap)),
        "convergence_episode": convergence_episode(np.mean(rl_curve, axis=1), episodes),
        # (optimum - T-Reward) / |optimum| of the mean T-Reward; None without an optimum
        "optimality_gap": optimality_gap(optimum, float(np.mean(t_final))),
    }


def summarize(
    history: Sequence[dict],
    run_info: Sequence[dict],
    *,
    env: str,
    algo: str,
    wall_s: float,
    sha256: str,
    plots: dict[str, str] | None = None,
    reference: dict | None = None,
) -> dict:
    """The ``summary.json`` content from the metrics history and the runs' identities.

    ``reference`` (naive, random, optimum) comes from the runner; with an ``optimum`` every
    T-Reward also gets its ``optimality_gap``. A group's runs (``env`` in ``run_info``) are
    measured against their own environment's optimum (``reference["members"]``); the top
    level against the mean of the members' optima (the gap of the means)."""
    optimum = None if reference is None else reference.get("optimum")
    members = None if reference is None else reference.get("members")

    def optimum_of(infos: Sequence[dict]) -> float | None:
        if members is None:
            return optimum
        values = [members[i["env"]].get("optimum") for i in infos]
        return None if any(v is None for v in values) else float(np.mean(values))

    episodes = np.asarray([point["episode"] for point in history])
    rl, t = curves(history, "rl_reward"), curves(history, "t_reward")
    entries = []  # one per c (and group member); a baseline's runs are one group without c
    for ident, sel in run_groups(run_info):
        opt = optimum_of([run_info[i] for i in sel])
        stats = _stats(rl[-1, sel], t[-1, sel], rl[:, sel], episodes, opt)
        entries.append({**ident, "seeds": len(sel), **stats})
    top = entries[0] if len(entries) == 1 else _stats(rl[-1], t[-1], rl, episodes, optimum)
    top = {k: v for k, v in top.items() if k not in ("c", "seeds")}
    with_c = "c" in entries[0] or "env" in entries[0]
    runs = [
        {
            **info,
            "t_reward": float(t[-1, i]),
            "rl_reward": float(rl[-1, i]),
            "r_gap": float(rl[-1, i] - t[-1, i]),
            "convergence_episode": convergence_episode(rl[:, i], episodes),
            "optimality_gap": optimality_gap(optimum_of([info]), float(t[-1, i])),
        }
        for i, info in enumerate(run_info)
    ]
    return {
        "env": env,
        "algo": algo,
        **({"c": list(dict.fromkeys(e["c"] for e in entries))} if "c" in entries[0] else {}),
        "seeds": int(len(run_info) // max(1, len(entries))),
        **top,
        "optimum": optimum,
        "episodes": int(episodes[-1]),
        "eval_points": len(history),
        "wall_s": float(wall_s),
        "params_sha256": sha256,
        **({"per_c": entries} if with_c else {}),
        "runs": runs,
        "reference": reference,
        "plots": dict(plots or {}),
    }


def _fmt(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


HEADERS = ("c", "seeds", "T-Reward", "95% CI", "RL-Reward", "R-Gap", "opt. gap", "converged at")
#: the extra first column of a group's table
ENV_HEADER = "env"


def _entries(summary: dict) -> list[dict]:
    """The table's groups: one per c (``per_c``), or the whole summary of a baseline. Only a
    group member's entry names an ``env``; the top level's ``env`` is the run's task."""
    if "per_c" in summary:
        return summary["per_c"]
    return [{k: v for k, v in summary.items() if k != "env"}]


def headers(summary: dict) -> tuple[str, ...]:
    """The table's columns; a baseline's table has no ``c``, a group's starts with ``env``."""
    entries = _entries(summary)
    cols = HEADERS if "c" in entries[0] else HEADERS[1:]
    return (ENV_HEADER, *cols) if "env" in entries[0] else cols


def table_rows(summary: dict) -> list[list[str]]:
    """Rows ``c, seeds, T-Reward mean, its 95% CI, RL-Reward, R-Gap, optimality gap,
    convergence episode`` (a baseline's without ``c``)."""
    rows = []
    for e in _entries(summary):
        lo, hi = e["t_reward_ci95"]
        conv = e["convergence_episode"]
        rows.append(
            ([e["env"]] if "env" in e else [])
            + ([f"{e['c']:g}"] if "c" in e else [])
            + [
                str(e["seeds"]),
                _fmt(e["t_reward_mean"]),
                f"[{_fmt(lo)}, {_fmt(hi)}]",
                _fmt(e["rl_reward_mean"]),
                _fmt(e["r_gap_mean"]),
                "n/a" if e.get("optimality_gap") is None else f"{100 * e['optimality_gap']:.1f}%",
                "not yet" if conv is None else f"episode {conv}",
            ]
        )
    return rows


def run_report_markdown(summary: dict, config: dict) -> str:
    """The text of ``report.md``: what ran, the summary table, links to the plots and files."""
    train = config["train"]
    cols = headers(summary)
    per = " per c" if "per_c" in summary else ""
    lines = [
        f"# Training report: {summary['algo']} on {summary['env']}",
        "",
        f"{summary['episodes']} episodes, {summary['seeds']} seed(s){per}, "
        f"{summary['eval_points']} evaluation points (every {train['eval_every']} episodes, "
        f"{train['eval_episodes']} executions each), training wall time "
        f"{summary['wall_s']:.1f} s.",
        "",
        (
            "T-Reward: greedy moves + greedy imitation guards, decentralised (the true "
            "performance); RL-Reward: greedy moves + the optimiser's guards; "
            "R-Gap = RL-Reward - T-Reward. "
            if "per_c" in summary or "c" in summary
            else "T-Reward: the greedy decentralised policy (moves and guards); this algorithm "
            "has no optimiser, so its RL-Reward is its T-Reward and R-Gap is 0. "
        )
        + "Returns are undiscounted and unshaped, goal bonus included; values at the last "
        "evaluation point, mean and 95% bootstrap CI over seeds.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "|".join("---:" for _ in cols) + "|",
    ]
    lines += ["| " + " | ".join(row) + " |" for row in table_rows(summary)]
    ref = summary.get("reference")
    if ref:
        if ref["naive"] is None:
            naive = "naive team: not defined by this task"
            versus = ""
        else:
            naive = (
                "naive team (the task's naive moves, best variant, greedy guards) "
                f"**{ref['naive']:.2f}**"
            )

            def naive_of(e: dict) -> float:  # a group member's own naive team
                return ref["members"][e["env"]]["naive"] if "env" in e else ref["naive"]

            versus = " " + " ".join(
                ("" if "env" not in e else f"{e['env']}: ")
                + ("" if "c" not in e else f"c={e['c']:g}: ")
                + f"T-Reward {e['t_reward_mean'] - naive_of(e):+.2f} vs naive."
                for e in _entries(summary)
            )
        optimum = ref.get("optimum")
        lines += [
            "",
            (
                f"Reference teams, means over the group's {len(ref['members'])} environments "
                "(each one's in summary.json)"
                if "members" in ref
                else "Reference teams on the same environment"
            )
            + f" ({ref['episodes']} episodes, "
            f"`bicl reference`): {naive}, random team **{ref['random']:.2f}**, exact "
            "centralised optimum (`bicl optimum`) "
            + (
                f"**{_fmt(optimum)}**; opt. gap = (optimum - T-Reward) / |optimum|."
                if optimum is not None
                else "not available (too large, a random start, or no exact_space() for this task)."
            )
            + versus,
        ]
    else:
        lines += ["", "Reference teams: not computed (`reference` is off for this run)."]
    lines += ["", f"`params_sha256`: `{summary['params_sha256']}`", ""]
    if summary.get("absent"):
        lines += [f"Not defined by this task: {', '.join(summary['absent'])}.", ""]
    if summary["plots"]:
        lines += ["## Plots", ""]
        for title, rel in summary["plots"].items():
            lines += [f"### {title}", "", f"![{title}]({rel})", ""]
    lines += [
        "## Files",
        "",
        "- [config.json](config.json): the resolved configuration",
        "- [metrics.csv](metrics.csv) / [metrics.jsonl](metrics.jsonl): every evaluation point",
        "- [summary.json](summary.json): these numbers, per run too",
        "- `tb/`: TensorBoard (`tensorboard --logdir tb`); `checkpoints/`: orbax checkpoints",
        "",
    ]
    return "\n".join(lines)


def rich_table(summary: dict) -> Table:
    """The summary table as a ``rich.table.Table`` (what ``bicl train`` prints at the end)."""
    table = Table(
        title=f"{summary['algo']} on {summary['env']}: {summary['episodes']} episodes, "
        f"{summary['wall_s']:.0f} s",
        title_justify="left",
    )
    for h in headers(summary):
        table.add_column(h, justify="right", no_wrap=True)
    for row in table_rows(summary):
        table.add_row(*row)
    ref = summary.get("reference")
    if ref:
        naive = "n/a" if ref["naive"] is None else f"{ref['naive']:.2f}"
        table.caption = (
            f"reference teams: naive {naive}, random {ref['random']:.2f}, "
            f"optimum {_fmt(ref.get('optimum'))}"
        )
        table.caption_justify = "left"
    return table


def write_report(run_dir: Path, summary: dict, config: dict) -> Path:
    """Write ``report.md`` atomically; returns its path."""
    return atomic_write_text(run_dir / "report.md", run_report_markdown(summary, config))
