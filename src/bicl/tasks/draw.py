"""Drawing helpers shared by the tasks' ``draw`` modules (matplotlib, Agg backend).

Nothing below the experiments layer imports a drawing module: tooling reaches a task's drawing
through :func:`bicl.tasks.registry.capability` or by importing it.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_figure(fig, path: str | Path) -> Path:
    """Write ``fig`` to the image ``path`` (its folder made) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def final_states(env, rollout):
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
    return save_figure(fig, path)
