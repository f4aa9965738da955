"""Drawings of route-task environments: the layout and one execution (matplotlib, Agg)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bicl.tasks.draw import draw_comm_network, final_states, save_figure  # noqa: E402
from bicl.tasks.route.env import RouteEnv, zone_risk  # noqa: E402

_GUARD_NONE_COLOUR = "#b0b0b0"


def _zone_depth(zones: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.sum((grid[:, None] >= zones[None, :, 0]) & (grid[:, None] <= zones[None, :, 2]), 1)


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


def plot_route_trajectory(
    env: RouteEnv, rollout, path: str | Path, title: str | None = None
) -> Path:
    """Position against time of every robot in one route execution (``bicl.rl.evaluation.rollout``),
    each step's segment coloured by the robot's guard target (grey: no guard; adversary ``j``:
    the colour :func:`plot_route_layout` gives it). Impact zones are shaded bands."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    p = env.params
    zones = np.asarray(p.zones, np.float64)
    colors = plt.get_cmap("tab10").colors
    seq, length = final_states(env, rollout)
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
    return save_figure(fig, path)


def plot_execution(env: RouteEnv, rollout, path, title: str) -> str:
    """The route task's drawing of one episode (Drawable): position against time, coloured
    by guard target."""
    plot_route_trajectory(env, rollout, path, title=title)
    return "Decentralised route execution"
