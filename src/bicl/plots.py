"""Plots (matplotlib, Agg backend). A plain module of functions ``plot_*(..., path) -> path``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bicl.envs.route import RouteEnv, zone_risk  # noqa: E402


def _zone_depth(zones: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.sum((grid[:, None] >= zones[None, :, 0]) & (grid[:, None] <= zones[None, :, 2]), 1)


def draw_comm_network(ax, graph: np.ndarray, node_size: int = 420, font_size: int = 10) -> None:
    """Draw a fixed observation network on ``ax``: robots on a circle, an arrow ``i -> j`` for
    every ``graph[i, j]`` (robot ``i`` observes robot ``j``)."""
    import networkx as nx

    graph = np.asarray(graph, bool)
    g = nx.DiGraph()
    g.add_nodes_from(range(len(graph)))
    g.add_edges_from((int(i), int(j)) for i, j in zip(*np.nonzero(graph), strict=True))
    pos = nx.circular_layout(g)
    nx.draw_networkx_nodes(g, pos, ax=ax, node_size=node_size, node_color="#9ecae1")
    nx.draw_networkx_labels(g, pos, ax=ax, font_size=font_size)
    nx.draw_networkx_edges(
        g, pos, ax=ax, node_size=node_size, arrowsize=8, connectionstyle="arc3,rad=0.12"
    )
    ax.set_axis_off()
    ax.margins(0.2)


def plot_comm_networks(networks: dict[str, np.ndarray], path: str | Path) -> Path:
    """One panel per named network (``name -> bool[n, n]``), as :func:`draw_comm_network`."""
    fig, axes = plt.subplots(1, len(networks), figsize=(2.6 * len(networks), 2.9), squeeze=False)
    for ax, (name, graph) in zip(axes[0], networks.items(), strict=True):
        draw_comm_network(ax, graph)
        per = np.asarray(graph).sum(axis=1)
        each = f"{int(per[0])}" if np.all(per == per[0]) else f"{per.min()}-{per.max()}"
        ax.set_title(f"{name}\n{each} observed each, {int(per.sum())} links", fontsize=9)
    fig.suptitle("who observes whom: an arrow i -> j means robot i observes robot j", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_route_layout(env: RouteEnv, path: str | Path, title: str | None = None) -> Path:
    """Save a picture of a route layout: risk profile ``c_j(s)`` of each adversary along the
    route, the zones shaded (darker where they overlap, with the overlap depth underneath), the
    total risk, and the sensing radius (or the fixed communication graph) of the robots.
    """
    p = env.params
    zones = np.asarray(p.zones, np.float64)
    length = float(p.length)
    grid = np.linspace(0.0, length, 1201)
    risk = np.asarray(zone_risk(grid, np.asarray(p.zones)), np.float64)  # [G, m]
    colors = plt.get_cmap("tab10").colors

    fig, (ax, ax_depth) = plt.subplots(
        2, 1, figsize=(10.5, 4.4), sharex=True, gridspec_kw={"height_ratios": [4, 1]}
    )
    for j, (a, d, b, peak) in enumerate(zones):
        c = colors[j % len(colors)]
        ax.axvspan(a, b, color=c, alpha=0.12, lw=0)
        ax.plot(grid, risk[:, j], color=c, lw=2, label=f"adversary {j + 1}: [{a:g}, {b:g}]")
        ax.annotate(
            f"{peak:g}",
            (d, peak),
            textcoords="offset points",
            xytext=(0, 4),
            ha="center",
            fontsize=8,
            color=c,
        )
    if len(zones):
        ax.plot(grid, risk.sum(axis=1), color="black", lw=1, ls="--", label="total risk")
    peak_total = float(risk.sum(axis=1).max()) if len(zones) else 0.0
    top = peak_total if peak_total > 0 else 1.0
    # sensing radius: a robot (dot) at mid-route senses every robot within the bracket
    if p.comm_graph is None:
        r, mid, y0 = float(p.sensing_radius), length / 2, top * 1.12
        if math.isfinite(r):
            lo, hi = max(0.0, mid - r), min(length, mid + r)
            ax.annotate(
                "",
                xy=(hi, y0),
                xytext=(lo, y0),
                arrowprops=dict(arrowstyle="|-|", color="dimgray", lw=1.2),
            )
            label = f"sensing radius {r:g}: a robot here senses robots within the bracket"
        else:
            label = "sensing radius unlimited: every robot senses every other"
        ax.plot([mid], [y0], "o", color="dimgray", ms=5)
        ax.text(mid, y0 + top * 0.06, label, ha="center", va="bottom", fontsize=8, color="dimgray")
    else:  # the fixed network as an inset, above the route's start
        inset = ax.inset_axes([0.0, 0.62, 0.2, 0.38])
        draw_comm_network(inset, np.asarray(p.comm_graph), node_size=130, font_size=7)
        edges = int(np.asarray(p.comm_graph).sum())
        inset.set_title(f"who observes whom ({edges} links)", fontsize=7, color="dimgray")
    ax.set_ylim(0, top * 1.32)
    ax.set_ylabel("risk c_j(s)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.85)
    ax.set_title(title or f"route layout: {p.n_robots} robots, {len(zones)} adversaries")

    depth = _zone_depth(zones, grid) if len(zones) else np.zeros_like(grid)
    ax_depth.fill_between(grid, depth, step="mid", color="slategray", alpha=0.7)
    ax_depth.set_ylim(0, max(2, int(depth.max()) + 0.5))
    ax_depth.set_yticks(range(0, int(max(2, depth.max())) + 1))
    ax_depth.set_ylabel("zones\nhere", fontsize=8)
    ax_depth.set_xlabel(f"position s along the route (start 0, target {length:g})")
    ax_depth.set_xlim(0, length)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# training plots (run directories of ``bicl train``)

_GUARD_NONE_COLOUR = "#b0b0b0"


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    return _save(fig, path)


def _final_state(env, rollout):
    """States ``0..length`` of a rollout: the stored ones plus the state after the last step."""
    import jax

    length = int(rollout.length)
    states = jax.tree.map(lambda a: np.asarray(a), rollout.states)
    if length == 0:
        return jax.tree.map(lambda a: a[:1], states), 0
    last = jax.tree.map(lambda a: a[length - 1], states)
    after = env.transition(last, np.asarray(rollout.x)[length - 1])
    seq = jax.tree.map(
        lambda a, b: np.concatenate([a[:length], np.asarray(b)[None]], axis=0), states, after
    )
    return seq, length


def plot_route_trajectory(
    env: RouteEnv, rollout, path: str | Path, title: str | None = None
) -> Path:
    """Position against time of every robot in one route execution (``bicl.evaluation.rollout``),
    each step's segment coloured by the robot's guard target (grey: no guard; adversary ``j``:
    the colour :func:`plot_route_layout` gives it). Impact zones are shaded bands."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    p = env.params
    zones = np.asarray(p.zones, np.float64)
    colors = plt.get_cmap("tab10").colors
    seq, length = _final_state(env, rollout)
    pos = np.asarray(seq.pos, np.float64)  # [length + 1, n]
    y = np.asarray(rollout.y)[:length]  # [length, n]
    n = pos.shape[1]
    fig, ax = plt.subplots(figsize=(9.0, 4.8))
    for j, (a, _, b, _) in enumerate(zones):
        ax.axhspan(a, b, color=colors[j % len(colors)], alpha=0.08, lw=0)
        ax.text(
            length + 0.3,
            (a + b) / 2,
            f"zone {j + 1}",
            fontsize=7,
            va="center",
            color=colors[j % len(colors)],
        )
    steps = np.arange(length + 1)
    # thick lines first, thinner on top: robots that move together stay visible as stripes
    for i in range(n):
        segs = np.stack(
            [np.stack([steps[:-1], pos[:-1, i]], 1), np.stack([steps[1:], pos[1:, i]], 1)], 1
        )
        cols = [_GUARD_NONE_COLOUR if g == 0 else colors[(g - 1) % len(colors)] for g in y[:, i]]
        width = 1.5 + 2.5 * (n - 1 - i) / max(1, n - 1)
        ax.add_collection(LineCollection(segs, colors=cols, linewidths=width, capstyle="round"))
    # one label per distinct final position (robots that arrive together share it)
    ends: dict[float, list[str]] = {}
    for i in range(n):
        ends.setdefault(round(float(pos[-1, i]), 1), []).append(f"r{i + 1}")
    for end, names in ends.items():
        ax.annotate(
            ",".join(names),
            (length, end),
            xytext=(3, 0),
            textcoords="offset points",
            fontsize=7,
            va="center",
        )
    ax.set_xlim(0, max(1, length) + 2.5)
    ax.set_ylim(-0.5, float(p.length) + 0.5)
    ax.axhline(float(p.length), color="black", lw=0.8, ls=":")
    ax.set_xlabel("time step")
    ax.set_ylabel("position s")
    legend = [Line2D([], [], color=_GUARD_NONE_COLOUR, lw=3, label="no guard")] + [
        Line2D([], [], color=colors[j % len(colors)], lw=3, label=f"guards adversary {j + 1}")
        for j in range(len(zones))
    ]
    ax.legend(handles=legend, fontsize=7, loc="upper left")
    ret = float(rollout.ret)
    ax.set_title(title or f"decentralised execution: return {ret:.2f}, {length} steps")
    fig.tight_layout()
    return _save(fig, path)


def plot_graph_execution(
    env, rollout, path: str | Path, title: str | None = None, max_panels: int = 8
) -> Path:
    """One graph-task execution as a strip of graph drawings (:func:`bicl.graph_plots.plot_graphs`)
    at evenly spaced time steps, each titled with the robots' guarded edges that step."""
    import jax

    from bicl.graph_plots import plot_graphs

    seq, length = _final_state(env, rollout)
    picks = np.unique(np.linspace(0, length, min(max_panels, length + 1)).round().astype(int))
    edges = np.asarray(env.params.edges)
    states, titles = [], []
    for t in picks:
        st = jax.tree.map(lambda a, t=t: a[t], seq)
        states.append(st)
        if t < length:
            g = np.asarray(
                env.guarded_edges(st, np.asarray(rollout.x)[t], np.asarray(rollout.y)[t])
            )
            guards = [f"r{i + 1}:{tuple(edges[e].tolist())}" for i, e in enumerate(g) if e >= 0]
            titles.append(f"t={t}  guards " + (" ".join(guards) if guards else "none"))
        else:
            titles.append(f"t={t}  end")
    fig = plot_graphs(
        [env] * len(states),
        None,
        titles=titles,
        states=states,
        ncols=min(4, len(states)),
        size=(4.0, 3.4),
    )
    fig.suptitle(
        title or f"decentralised execution: return {float(rollout.ret):.2f}, {length} steps"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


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
    return _save(fig, path)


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
    return _save(fig, path)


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
    return _save(fig, path)
