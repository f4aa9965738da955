"""Drawings of graph-task environments (networkx + matplotlib, Agg canvas: no display needed).

Nodes are laid out by a seeded spring layout so a drawing is reproducible. Edge labels are edge
costs; the start is green, the goal gold; a dashed green arrow from node ``v`` to the middle of
edge ``e`` means ``v`` can guard ``e``. Robots of an optional state are shown as counts.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import jax
import networkx as nx
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch

from bicl.tasks.draw import final_states
from bicl.tasks.graph.env import GraphEnv, GraphState

START_COLOUR, GOAL_COLOUR, NODE_COLOUR = "#4caf50", "#ffc107", "#e0e0e0"
GUARD_COLOUR = "#2e7d32"


def graph_of(env: GraphEnv) -> nx.Graph:
    """The environment's graph as networkx, with ``weight`` = edge cost and ``index`` = edge id."""
    p = env.params
    g = nx.Graph()
    g.add_nodes_from(range(p.n_nodes))
    edges, cost = np.asarray(p.edges), np.asarray(p.edge_cost)
    for e, (u, v) in enumerate(edges):
        g.add_edge(int(u), int(v), weight=float(cost[e]), index=e)
    return g


def draw_graph(
    env: GraphEnv,
    ax,
    *,
    title: str | None = None,
    state: GraphState | None = None,
    show_guards: bool = True,
    layout_seed: int = 0,
) -> dict[int, np.ndarray]:
    """Draw ``env`` on a matplotlib axes; returns the node positions used."""
    p = env.params
    g = graph_of(env)
    pos = nx.spring_layout(g, seed=layout_seed, weight=None)
    start, goal = int(p.start), int(p.goal)
    colours = [START_COLOUR if v == start else GOAL_COLOUR if v == goal else NODE_COLOUR for v in g]
    nx.draw_networkx_edges(g, pos, ax=ax, edge_color="#757575", width=1.5)
    costs = {(u, v): f"{d['weight']:g}" for u, v, d in g.edges(data=True)}
    nx.draw_networkx_edge_labels(g, pos, edge_labels=costs, ax=ax, font_size=7)
    nx.draw_networkx_nodes(g, pos, ax=ax, node_color=colours, node_size=320, edgecolors="#424242")
    nx.draw_networkx_labels(g, pos, ax=ax, font_size=8)
    if show_guards:
        edges = np.asarray(p.edges)
        for v, e in zip(*np.nonzero(np.asarray(p.guardable)), strict=True):
            a, b = edges[e]
            mid = (pos[int(a)] + pos[int(b)]) / 2
            ax.add_patch(
                FancyArrowPatch(
                    pos[int(v)],
                    mid,
                    arrowstyle="-|>",
                    mutation_scale=8,
                    linestyle="--",
                    color=GUARD_COLOUR,
                    alpha=0.7,
                    shrinkA=8,
                    shrinkB=2,
                    connectionstyle="arc3,rad=0.2",
                )
            )
    if state is not None:
        counts = np.bincount(np.asarray(state.node), minlength=p.n_nodes)
        for v in np.flatnonzero(counts):
            x, y = pos[int(v)]
            ax.annotate(
                f"{counts[v]} robot{'s' if counts[v] > 1 else ''}",
                (x, y),
                xytext=(0, 12),
                textcoords="offset points",
                ha="center",
                fontsize=7,
                color="#c62828",
            )
    if title:
        ax.set_title(title, fontsize=9)
    ax.set_axis_off()
    return pos


def plot_graph(
    env: GraphEnv,
    path: str | os.PathLike | None = None,
    *,
    title: str | None = None,
    state: GraphState | None = None,
    show_guards: bool = True,
    layout_seed: int = 0,
    size: tuple[float, float] = (5.0, 4.0),
) -> Figure:
    """Draw one graph environment; save it to ``path`` (PNG, SVG, ... by suffix) if given."""
    return plot_graphs(
        [env],
        path,
        titles=[title] if title else None,
        states=[state] if state is not None else None,
        show_guards=show_guards,
        layout_seed=layout_seed,
        ncols=1,
        size=size,
    )


def plot_graphs(
    envs: Sequence[GraphEnv],
    path: str | os.PathLike | None = None,
    *,
    titles: Sequence[str] | None = None,
    states: Sequence[GraphState] | None = None,
    show_guards: bool = True,
    layout_seed: int = 0,
    ncols: int = 2,
    size: tuple[float, float] = (5.0, 4.0),
) -> Figure:
    """Draw several graph environments in a grid (a legend explains the marks)."""
    n = len(envs)
    ncols = max(1, min(ncols, n))
    nrows = -(-n // ncols)
    fig = Figure(figsize=(size[0] * ncols, size[1] * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for k, env in enumerate(envs):
        draw_graph(
            env,
            axes[k],
            title=titles[k] if titles else None,
            state=states[k] if states else None,
            show_guards=show_guards,
            layout_seed=layout_seed,
        )
    for ax in axes[n:]:
        ax.set_axis_off()
    from matplotlib.lines import Line2D

    legend = [
        Line2D([], [], marker="o", ls="", color=START_COLOUR, label="start"),
        Line2D([], [], marker="o", ls="", color=GOAL_COLOUR, label="goal"),
        Line2D([], [], ls="--", color=GUARD_COLOUR, label="node can guard edge"),
    ]
    fig.legend(handles=legend, loc="outside lower center", ncols=3, fontsize=8, frameon=False)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_graph_execution(
    env, rollout, path: str | Path, title: str | None = None, max_panels: int = 8
) -> Path:
    """One graph-task execution as a strip of graph drawings
    (:func:`bicl.tasks.graph.draw.plot_graphs`)
    at evenly spaced time steps, each titled with the robots' guarded edges that step."""
    seq, length = final_states(env, rollout)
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


def plot_execution(env: GraphEnv, rollout, path, title: str) -> str:
    """The graph task's drawing of one episode (Drawable): the robots on the graph, step
    by step."""
    plot_graph_execution(env, rollout, path, title=title)
    return "Decentralised graph execution"
