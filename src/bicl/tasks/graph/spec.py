"""Graph descriptions: building a :class:`GraphEnv` from a specification (``make_graph``), its
JSON file format (``load_graph``, ``save_graph``), the frozen graphs shipped with the package and
the ``graph/...`` names of the registry."""

from __future__ import annotations

import json
import math
import os
import re
from importlib import resources
from typing import Any

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np

from bicl.errors import InvalidParamError, UnknownEnvError
from bicl.files import atomic_write_text
from bicl.tasks.graph.env import GraphEnv, GraphFormatError, GraphParams
from bicl.tasks.observation import comm_network, paper_neighbours, with_observation
from bicl.tasks.params import INT32_MAX, bool_matrix, int_table, integer, matrix, number
from bicl.tasks.registry import register

# --------------------------------------------------------------------------------------------
# construction and validation

#: Task defaults used when a graph file or ``make_graph`` call does not set them.
GRAPH_DEFAULTS: dict[str, Any] = dict(
    n_robots=3,
    alpha_star=0.5,
    delta=1.0,
    goal_bonus=10.0,
    max_steps=None,  # None = 3 * n_nodes
    sensing_hops=1,
    comm_graph=None,
    comm_neighbours=None,
    shaping_coef=0.2,
    reward_scale=1.0 / 20.0,
)
#: Keys every graph description must have.
GRAPH_REQUIRED = ("n_nodes", "edges", "edge_cost", "guardable", "start", "goal")
#: Validators raise this subclass of InvalidParamError for graphs.
_E = GraphFormatError


def _check_node(name: str, v: int, n_nodes: int) -> None:
    if not 0 <= v < n_nodes:
        raise GraphFormatError(f"{name} {v} is not a node (nodes are 0..{n_nodes - 1})")


def _guardable_matrix(value: Any, n_nodes: int, n_edges: int) -> np.ndarray:
    """bool[V, E] from ``[[node, edge], ...]`` pairs (or an already boolean ``[V, E]`` matrix)."""
    if isinstance(value, np.ndarray | jax.Array) and value.dtype == bool:
        what = f"a {n_nodes}x{n_edges} boolean matrix or a list of [node, edge_index] pairs"
        return bool_matrix("guardable", value, (n_nodes, n_edges), what=what, error=_E)
    pairs = int_table(
        "guardable", value, 2, what="a list of [node, edge_index] pairs of integers", error=_E
    )
    out = np.zeros((n_nodes, n_edges), bool)
    for k, (v, e) in enumerate(pairs):
        if not 0 <= v < n_nodes:
            raise GraphFormatError(
                f"guardable entry {k} names node {v}; nodes are 0..{n_nodes - 1}"
            )
        if not 0 <= e < n_edges:
            raise GraphFormatError(
                f"guardable entry {k} names edge {e}; edges are 0..{n_edges - 1}"
            )
        if out[v, e]:
            raise GraphFormatError(f"guardable entry {k} repeats [{v}, {e}]")
        out[v, e] = True
    return out


def _cheapest_next_hop(adj_cost: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Next node on a cheapest path to the goal; ties go to the smallest node id."""
    n = len(dist)
    nxt = np.arange(n)
    for v in range(n):
        if dist[v] == 0 or not np.isfinite(dist[v]):
            continue
        nbrs = np.flatnonzero(adj_cost[v] > 0)
        via = adj_cost[v, nbrs] + dist[nbrs]
        nxt[v] = nbrs[np.flatnonzero(via <= dist[v] + 1e-9 * max(1.0, dist[v]))[0]]
    return nxt


def make_graph(**spec: Any) -> GraphEnv:
    """Build and validate a graph environment.

    ``spec`` holds the graph (``n_nodes``, ``edges`` ``[[u, v], ...]``, ``edge_cost``,
    ``guardable`` ``[[node, edge_index], ...]``, ``start``, ``goal``) and optionally any key of
    ``GRAPH_DEFAULTS``. Raises :class:`GraphFormatError` (an ``InvalidParamError``) naming the
    first problem: missing or unknown keys, bad indices, self-loops, duplicate edges, non-positive
    costs, or no path from start to goal.
    """
    unknown = sorted(set(spec) - set(GRAPH_REQUIRED) - set(GRAPH_DEFAULTS))
    if unknown:
        known = ", ".join(sorted((*GRAPH_REQUIRED, *GRAPH_DEFAULTS)))
        raise GraphFormatError(f"unknown graph parameter {unknown[0]!r}; known: {known}")
    missing = [k for k in GRAPH_REQUIRED if k not in spec]
    if missing:
        raise GraphFormatError(f"missing key {missing[0]!r}")
    cfg = {**GRAPH_DEFAULTS, **spec}

    n_robots = integer("n_robots", cfg["n_robots"], low=1, high=INT32_MAX, error=_E)
    n_nodes = integer("n_nodes", cfg["n_nodes"], low=2, high=INT32_MAX, error=_E)

    edges = int_table("edges", cfg["edges"], 2, what="a list of [u, v] pairs of integers", error=_E)
    n_edges = len(edges)
    if n_edges == 0:
        raise GraphFormatError("edges must not be empty")
    seen: dict[tuple[int, int], int] = {}
    for e, (u, v) in enumerate(edges):
        for w in (u, v):
            if not 0 <= w < n_nodes:
                raise GraphFormatError(
                    f"edge {e} [{u}, {v}] names node {w}; nodes are 0..{n_nodes - 1}"
                )
        if u == v:
            raise GraphFormatError(f"edge {e} is a self-loop at node {u}")
        key = (min(u, v), max(u, v))
        if key in seen:
            raise GraphFormatError(f"edge {e} [{u}, {v}] duplicates edge {seen[key]}")
        seen[key] = e

    cost = matrix("edge_cost", cfg["edge_cost"], (None,), error=_E)
    if cost.shape != (n_edges,):
        raise GraphFormatError(f"edge_cost must have one number per edge ({n_edges})")
    for e, c in enumerate(cost):
        if not (math.isfinite(c) and c > 0):
            raise GraphFormatError(f"edge_cost of edge {e} must be a positive number, got {c}")

    guardable = _guardable_matrix(cfg["guardable"], n_nodes, n_edges)
    start, goal = integer("start", cfg["start"], error=_E), integer("goal", cfg["goal"], error=_E)
    _check_node("start", start, n_nodes)
    _check_node("goal", goal, n_nodes)
    if start == goal:
        raise GraphFormatError(f"start and goal must differ, both are {start}")

    g = nx.Graph()
    g.add_nodes_from(range(n_nodes))
    g.add_weighted_edges_from(
        (int(u), int(v), float(c)) for (u, v), c in zip(edges, cost, strict=True)
    )
    if not nx.has_path(g, start, goal):
        raise GraphFormatError(f"no path from start {start} to goal {goal}")

    alpha = number(
        "alpha_star", cfg["alpha_star"], low=0.0, high=1.0, low_inclusive=False, error=_E
    )
    delta = number("delta", cfg["delta"], low=0.0, what="a finite number >= 0", error=_E)
    bonus = number("goal_bonus", cfg["goal_bonus"], error=_E)
    max_steps = (
        3 * n_nodes  # None: the default horizon
        if cfg["max_steps"] is None
        else integer("max_steps", cfg["max_steps"], low=1, high=INT32_MAX, error=_E)
    )
    # infinity is meaningful here: every robot observes every other
    hops = number("sensing_hops", cfg["sensing_hops"], low=0.0, allow_inf=True, error=_E)
    shaping = number("shaping_coef", cfg["shaping_coef"], error=_E)
    scale = number("reward_scale", cfg["reward_scale"], low=0.0, low_inclusive=False, error=_E)
    comm = comm_network(cfg, set(spec), n_robots, "sensing_hops", _E)
    if comm is not None:  # None: neighbours within sensing_hops
        comm = jnp.asarray(comm)

    adj_cost = np.zeros((n_nodes, n_nodes))
    edge_id = np.full((n_nodes, n_nodes), -1, np.int32)
    for e, (u, v) in enumerate(edges):
        adj_cost[u, v] = adj_cost[v, u] = cost[e]
        edge_id[u, v] = edge_id[v, u] = e
    dist = np.full(n_nodes, np.inf)
    for v, d in nx.single_source_dijkstra_path_length(g, goal).items():
        dist[v] = d
    hop = np.full((n_nodes, n_nodes), np.inf)
    for u, row in nx.all_pairs_shortest_path_length(g):
        for v, d in row.items():
            hop[u, v] = d

    params = GraphParams(
        n_robots=n_robots,
        n_nodes=n_nodes,
        n_edges=n_edges,
        max_steps=max_steps,
        guard_bound=1 + int(guardable.sum(axis=1).max()),
        reward_scale=scale,
        edges=jnp.asarray(edges, jnp.int32),
        edge_cost=jnp.asarray(cost, jnp.float32),
        guardable=jnp.asarray(guardable),
        start=jnp.asarray(start, jnp.int32),
        goal=jnp.asarray(goal, jnp.int32),
        alpha_star=jnp.asarray(alpha, jnp.float32),
        delta=jnp.asarray(delta, jnp.float32),
        goal_bonus=jnp.asarray(bonus, jnp.float32),
        shaping_coef=jnp.asarray(shaping, jnp.float32),
        sensing_hops=jnp.asarray(hops, jnp.float32),
        adjacency=jnp.asarray(adj_cost > 0),
        edge_id=jnp.asarray(edge_id),
        cost_matrix=jnp.asarray(adj_cost, jnp.float32),
        dist_to_goal=jnp.asarray(dist, jnp.float32),
        next_hop=jnp.asarray(_cheapest_next_hop(adj_cost, dist), jnp.int32),
        hop_dist=jnp.asarray(hop, jnp.float32),
        comm_graph=comm,
    )
    return GraphEnv(params=params)


# --------------------------------------------------------------------------------------------
# JSON files

#: Optional top-level keys of a graph file besides the task parameters: free-form metadata.
JSON_EXTRA_KEYS = ("meta",)


def load_graph(path: str | os.PathLike, **overrides: Any) -> GraphEnv:
    """Load a graph JSON file (format in ``docs/graph.md``); ``overrides`` replace its keys.

    Every problem raises :class:`GraphFormatError` with the file name and the problem.
    """
    if not isinstance(path, str | os.PathLike):  # open() would take an int as a descriptor
        raise GraphFormatError(f"path must be a file name, got {path!r}")
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as err:
        raise GraphFormatError(f"cannot read graph file {path}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise GraphFormatError(f"graph file {path} is not UTF-8 text") from None
    return _from_text(text, str(path), overrides)


def _from_text(text: str, where: str, overrides: dict[str, Any], frozen: bool = False) -> GraphEnv:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise GraphFormatError(f"graph file {where} is not valid JSON: {err}") from None
    except RecursionError:
        raise GraphFormatError(f"graph file {where} is not valid JSON: nested too deeply") from None
    if not isinstance(data, dict):
        raise GraphFormatError(f"graph file {where} must hold a JSON object")
    for key in JSON_EXTRA_KEYS:
        data.pop(key, None)
    if frozen:  # the frozen sets observe through the paper presets' ring network
        try:
            n = integer("n_robots", overrides.get("n_robots", data.get("n_robots")), low=1)
            data["comm_neighbours"] = paper_neighbours(n)
        except InvalidParamError:  # make_graph below reports it
            pass
    try:
        return make_graph(**with_observation(data, overrides, "sensing_hops"))
    except InvalidParamError as err:  # GraphFormatError, or a validator's own error
        raise GraphFormatError(f"graph file {where}: {err}") from None


def graph_to_dict(env: GraphEnv, *, task_params: bool = True) -> dict[str, Any]:
    """The JSON description of ``env`` (``load_graph`` of it rebuilds an equal environment)."""
    p = env.params
    g = np.asarray(p.guardable)
    out: dict[str, Any] = {
        "n_nodes": p.n_nodes,
        "edges": np.asarray(p.edges).tolist(),
        "edge_cost": [_plain(c) for c in np.asarray(p.edge_cost)],
        "guardable": [[int(v), int(e)] for v, e in zip(*np.nonzero(g), strict=True)],
        "start": int(p.start),
        "goal": int(p.goal),
    }
    if task_params:
        out.update(
            n_robots=p.n_robots,
            alpha_star=_plain(p.alpha_star),
            delta=_plain(p.delta),
            goal_bonus=_plain(p.goal_bonus),
            max_steps=p.max_steps,
            shaping_coef=_plain(p.shaping_coef),
            reward_scale=p.reward_scale,
        )
        # one observation model: a fixed network, or the sensing range
        if p.comm_graph is not None:
            out["comm_graph"] = np.asarray(p.comm_graph).astype(int).tolist()
        else:
            out["sensing_hops"] = _plain(p.sensing_hops)
    return out


def _plain(x: Any) -> int | float | str:
    """A float32 leaf as the shortest JSON number that reads back to the same float32."""
    v = float(np.float32(x))
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v.is_integer():
        return int(v)
    return float(np.format_float_positional(np.float32(v), unique=True))


def dumps_graph(spec: dict[str, Any]) -> str:
    """JSON text of a graph description: one key per line, compact values (diff-friendly)."""
    sep = (", ", ": ")
    lines = [f"  {json.dumps(k)}: {json.dumps(v, separators=sep)}" for k, v in spec.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def save_graph(env_or_spec: GraphEnv | dict[str, Any], path: str | os.PathLike) -> None:
    """Write an environment (or a description dict) as a graph JSON file, atomically."""
    spec = graph_to_dict(env_or_spec) if isinstance(env_or_spec, GraphEnv) else env_or_spec
    atomic_write_text(path, dumps_graph(spec))


# --------------------------------------------------------------------------------------------
# frozen test sets (package data) and registration

#: Densities, (robots, nodes) configurations and set size of the frozen test graphs.
DENSITIES = ("sparse", "dense")
CONFIGS = ((3, 5), (3, 10), (5, 10), (5, 15))
N_FROZEN = 15
_FROZEN_RE = re.compile(r"^(sparse|dense)_(\d+)_(\d+)/(\d+)$")


def frozen_names() -> list[str]:
    """The 120 frozen graph names ``{density}_{robots}_{nodes}/{index}``."""
    return [f"{d}_{r}_{v}/{i}" for d in DENSITIES for r, v in CONFIGS for i in range(N_FROZEN)]


def frozen_text(name: str) -> str:
    """The JSON text of a frozen graph, e.g. ``"sparse_3_10/7"``."""
    m = _FROZEN_RE.match(name)
    if m is None or (int(m[2]), int(m[3])) not in CONFIGS or not int(m[4]) < N_FROZEN:
        configs = ", ".join(f"{d}_{r}_{v}" for d in DENSITIES for r, v in CONFIGS)
        raise UnknownEnvError(
            f"unknown graph {name!r}; frozen graphs are graph/{{config}}/{{0..{N_FROZEN - 1}}} "
            f"with config one of {configs}; or use graph with path=FILE"
        )
    folder = f"{m[1]}_{m[2]}_{m[3]}"
    data = resources.files("bicl").joinpath("data", "graphs", folder, f"{int(m[4])}.json")
    return data.read_text(encoding="utf-8")


def _graph_factory(preset: str | None, **overrides: Any) -> GraphEnv:
    if preset is None:
        path = overrides.pop("path", None)
        if path is None:
            return make_graph(**overrides)
        return load_graph(path, **overrides)
    if "path" in overrides:
        raise InvalidParamError("give either a frozen graph name or path=, not both")
    return _from_text(frozen_text(preset), f"graph/{preset}", overrides, frozen=True)


def _graph_names() -> list[str]:
    return [f"graph/{n}" for n in frozen_names()]


register("graph", _graph_factory, _graph_names)
