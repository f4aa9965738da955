"""Plots (matplotlib, Agg backend). A plain module of functions ``plot_*(..., path) -> path``:
training curves and the reproduction's figures; the tasks draw themselves (``bicl.tasks.*.draw``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bicl.tasks.draw import save_figure  # noqa: E402
from bicl.tasks.graph import draw as graph_draw  # noqa: E402
from bicl.tasks.graph.env import GraphEnv  # noqa: E402
from bicl.tasks.protocol import Drawable, Environment  # noqa: E402
from bicl.tasks.registry import for_class  # noqa: E402
from bicl.tasks.route import draw as route_draw  # noqa: E402
from bicl.tasks.route.env import RouteEnv  # noqa: E402

# --------------------------------------------------------------------------------------------
# a task's drawing of one episode

#: the built-in tasks' drawings, by task class (their env modules do not import drawing); a
#: subclass gets its nearest base class's
BUILTIN_DRAWINGS = {RouteEnv: route_draw.plot_execution, GraphEnv: graph_draw.plot_execution}


def plot_execution(env: Environment, rollout, path: str | Path, title: str) -> str | None:
    """Draw one decentralised episode of ``env`` to ``path`` with the task's own drawing (its
    :class:`~bicl.tasks.protocol.Drawable` method, else a built-in task's ``draw`` module);
    the report's heading for it, or None when the task draws nothing."""
    if isinstance(env, Drawable):
        return env.plot_execution(rollout, path, title)
    found, draw = for_class(env, BUILTIN_DRAWINGS)
    return draw(env, rollout, path, title) if found else None


# --------------------------------------------------------------------------------------------
# training plots (run directories of ``bicl train``)


def plot_training_curves(
    episodes,
    rl_reward,
    t_reward,
    group_of_run,
    path: str | Path,
    title: str | None = None,
    references: dict[str, float] | None = None,
) -> Path:
    """RL-Reward (solid) and T-Reward (dashed) against the training episode, one colour per
    group of runs: the seed mean, with the seeds' min-max range of T-Reward shaded.

    ``rl_reward`` and ``t_reward`` are ``[P, R]`` (evaluation points x runs); ``group_of_run``
    is ``[R]``: each run's group, a label (``"c=10"``, ``"maddpg"``) or a number (a c value,
    shown as ``c=<value>``); ``references`` (label -> return, e.g. the naive team) are drawn as
    grey horizontal lines.
    """
    ep = np.asarray(episodes)
    rl, t = np.asarray(rl_reward, np.float64), np.asarray(t_reward, np.float64)
    groups = [g if isinstance(g, str) else f"c={float(g):g}" for g in group_of_run]
    values = list(dict.fromkeys(groups))
    cmap = plt.get_cmap("viridis" if len(values) > 3 else "tab10")
    fig, ax = plt.subplots(figsize=(8.0, 4.6))
    for k, g in enumerate(values):
        colour = cmap(k / max(1, len(values) - 1)) if len(values) > 3 else cmap(k)
        sel = np.asarray([x == g for x in groups])
        n = int(sel.sum())
        ax.plot(ep, rl[:, sel].mean(axis=1), color=colour, lw=2, label=f"{g} RL-Reward")
        ax.plot(ep, t[:, sel].mean(axis=1), color=colour, lw=2, ls="--", label=f"{g} T-Reward")
        if n > 1:
            ax.fill_between(
                ep, t[:, sel].min(axis=1), t[:, sel].max(axis=1), color=colour, alpha=0.12, lw=0
            )
    for k, (label, value) in enumerate((references or {}).items()):
        ax.axhline(value, color="dimgray", lw=1, ls=(0, (1, 1 + k)), label=f"{label} {value:.2f}")
    ax.set_xlabel("training episode")
    ax.set_ylabel("return (undiscounted, unshaped)")
    seeds = int(len(groups) // max(1, len(values)))
    ax.set_title(title or f"learning curves (mean of {seeds} seed(s); band: T-Reward range)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncols=2 if len(values) > 1 else 1, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, path)


# ---------------------------------------------------------------------------------------------
# reproduction figures (bicl.reproduce.report)


def plot_metric_panels(
    series: dict[str, dict],
    panels: Sequence[tuple[str, str]],
    xlabel: str,
    path: str | Path,
    title: str | None = None,
) -> Path:
    """One panel per ``(metric, label)`` of ``panels``, a line per named series with its
    confidence band as error bars. Each series is ``{"x": [...], metric: (mean, lo, hi)}``."""
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.6), squeeze=False)
    for ax, (metric, label) in zip(axes[0], panels, strict=True):
        for k, (name, s) in enumerate(series.items()):
            x = np.asarray(s["x"], np.float64) + 0.06 * (k - (len(series) - 1) / 2)  # no overlap
            mean, lo, hi = (np.asarray(v, np.float64) for v in s[metric])
            err = np.stack([mean - lo, hi - mean])
            ax.errorbar(x, mean, yerr=np.nan_to_num(err), marker="o", ms=4, capsize=3, label=name)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(label)
        ax.set_xticks(sorted({int(v) for s in series.values() for v in s["x"]}))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_alignment_panels(panels: list[dict], path: str | Path, title: str | None = None) -> Path:
    """The paper's alignment figure: one panel per ``c`` in a row (shared y axis), the seed-mean
    RL-Reward curve (solid, its seeds' min-max range shaded) and the T-Reward as red dashes: the
    T-Reward curve (thin) and its final value as a horizontal line ("the height of red dash
    lines determines implementation performance").

    Each panel is a dict: ``c``, ``episodes [P]``, ``rl_mean``, ``rl_lo``, ``rl_hi``, ``t_mean``
    (each ``[P]``) and ``t_final`` (float).
    """
    n = max(1, len(panels))
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.3), sharey=True, squeeze=False)
    for ax, p in zip(axes[0], panels, strict=False):
        ep = np.asarray(p["episodes"])
        ax.plot(ep, p["rl_mean"], color="tab:blue", lw=1.8, label="RL-Reward")
        ax.fill_between(ep, p["rl_lo"], p["rl_hi"], color="tab:blue", alpha=0.15, lw=0)
        ax.plot(ep, p["t_mean"], color="tab:red", lw=0.9, ls="--", alpha=0.6, label="T-Reward")
        ax.axhline(
            p["t_final"], color="tab:red", lw=1.6, ls="--", label=f"final T {p['t_final']:.2f}"
        )
        ax.set_title(f"c = {p['c']:g}", fontsize=10)
        ax.set_xlabel("training episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    axes[0][0].set_ylabel("return per episode")
    for ax in axes[0][len(panels) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_method_panels(
    panels: list[dict], path: str | Path, title: str | None = None, ncols: int = 2
) -> Path:
    """Learning curves of several methods, one panel per task (e.g. the four route presets).

    Each panel is a dict ``title`` and ``series``: a list of dicts ``label``, ``episodes``,
    ``mean``, ``lo``, ``hi`` (the seeds' range, shaded) and optional ``ls`` (line style).
    Series with the same label share a colour across panels.
    """
    n = max(1, len(panels))
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.4 * nrows), squeeze=False)
    colours: dict[str, tuple] = {}
    palette = plt.get_cmap("tab10").colors
    for k, p in enumerate(panels):
        ax = axes[k // ncols][k % ncols]
        for s in p["series"]:
            base = s["label"].split(" (")[0]  # "Bi-CL (c=10) T-Reward" and RL share a colour
            colour = colours.setdefault(base, palette[len(colours) % len(palette)])
            ep = np.asarray(s["episodes"])
            ax.plot(ep, s["mean"], color=colour, lw=1.6, ls=s.get("ls", "-"), label=s["label"])
            ax.fill_between(ep, s["lo"], s["hi"], color=colour, alpha=0.12, lw=0)
        ax.set_title(p["title"], fontsize=10)
        ax.set_xlabel("training episode")
        ax.set_ylabel("return per episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    for k in range(len(panels), nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)
