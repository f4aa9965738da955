"""Graph traversal (paper §V-B, `docs/graph.md`): discrete move (next node), discrete guard (edge).

``n`` robots start at ``start`` and must reach ``goal`` on an undirected graph with ``V`` nodes and
``E`` edges; edge ``e = {u, v}`` costs ``edge_cost[e] > 0``. Each step robot ``i`` picks

* a **move** ``x^i`` = the id of its next node: a neighbour of its node, or its node (staying);
  a robot at the goal may only stay (``move_mask``);
* a **guard** ``y^i`` = ``0`` (none) or ``e + 1`` for an edge ``e`` that is guardable from its
  *new* node ``x^i`` (``guardable[x^i, e]``; ``guard_mask``).

Team reward of one step (arrival measured at ``s``, before the move)::

    U(s, x, y) = - sum_{i not arrived} [prod_{k != i} alpha^{i,k}] c(s^i, x^i)
                 - delta * [some robot has not arrived]

with ``alpha^{i,k} = alpha_star`` when robot ``k`` guards the edge robot ``i`` traverses and 1
otherwise; staying costs nothing. The goal bonus is paid once, by ``goal_bonus(s, s')``, on the
step where the last robot arrives; ``utility`` excludes it.

Invalid inputs (the learners never produce them: they respect the masks):

* a move outside ``move_mask`` (not adjacent, out of range, or leaving the goal) is treated as
  **staying** by ``transition``, ``utility`` and ``guard_mask`` alike, so the three agree;
* an infeasible guard (edge not guardable from the new node, or out of range) counts as no guard.

Arrived robots may still guard edges guardable from the goal: a robot that went ahead can cover
its team-mates' last edge. The observation and the other conventions are in ``docs/graph.md``.
"""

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
from flax import struct

from bicl.envs.observation import comm_network, paper_neighbours, with_observation
from bicl.envs.params import INT32_MAX, bool_matrix, int_table, integer, matrix, number
from bicl.envs.protocol import DiscreteMoves, Environment, ExactSpace
from bicl.errors import InvalidParamError, UnknownEnvError
from bicl.files import atomic_write_text


class GraphFormatError(InvalidParamError):
    """A malformed graph (file or arguments): the message names the problem."""


@struct.dataclass
class GraphParams:
    """Graph task parameters. Static fields fix shapes; the rest are pytree leaves."""

    n_robots: int = struct.field(pytree_node=False)
    n_nodes: int = struct.field(pytree_node=False)
    n_edges: int = struct.field(pytree_node=False)
    max_steps: int = struct.field(pytree_node=False)
    guard_bound: int = struct.field(pytree_node=False)  # 1 + most edges guardable from a node
    reward_scale: float = struct.field(pytree_node=False)
    edges: jax.Array  # int32[E, 2], undirected, u != v
    edge_cost: jax.Array  # float32[E] > 0
    guardable: jax.Array  # bool[V, E]: node v can guard edge e
    start: jax.Array  # int32
    goal: jax.Array  # int32
    alpha_star: jax.Array  # cost factor per other robot guarding the traversed edge
    delta: jax.Array  # time penalty per step while any robot has not arrived
    goal_bonus: jax.Array  # paid once when the whole team has arrived
    shaping_coef: jax.Array  # potential-based shaping on shortest-path distance to the goal
    sensing_hops: jax.Array  # float32: i observes j within this many hops (inf = everyone)
    # derived from the above by make_graph (kept as leaves so nothing is recomputed per step)
    adjacency: jax.Array  # bool[V, V]
    edge_id: jax.Array  # int32[V, V]: edge between u and v, -1 if none
    cost_matrix: jax.Array  # float32[V, V]: edge cost between u and v, 0 if none
    dist_to_goal: jax.Array  # float32[V]: cheapest path cost to the goal (inf if unreachable)
    next_hop: jax.Array  # int32[V]: next node on the cheapest path (the node itself at the goal)
    hop_dist: jax.Array  # float32[V, V]: hop distance (inf if disconnected)
    comm_graph: jax.Array | None  # bool[n, n] fixed observation graph; None = sensing_hops


@struct.dataclass
class GraphState:
    node: jax.Array  # int32[n]: each robot's node
    t: jax.Array  # int32 step counter


class GraphEnv(Environment):
    """The graph traversal task. Build it with :func:`make_graph` or ``bicl.make``."""

    params: GraphParams

    # ---- static description ----------
    @property
    def n_robots(self) -> int:
        return self.params.n_robots

    @property
    def n_nodes(self) -> int:
        return self.params.n_nodes

    @property
    def n_edges(self) -> int:
        return self.params.n_edges

    @property
    def n_guards(self) -> int:
        return self.n_edges + 1

    @property
    def guard_options_bound(self) -> int:
        return self.params.guard_bound

    @property
    def move_space(self) -> DiscreteMoves:
        return DiscreteMoves(n=self.n_nodes)

    @property
    def max_steps(self) -> int:
        return self.params.max_steps

    @property
    def obs_dim(self) -> int:
        # own node one-hot, each robot's node one-hot (zero when unobserved), observed mask
        return self.n_nodes + self.n_robots * self.n_nodes + self.n_robots

    @property
    def state_dim(self) -> int:
        return self.n_robots * self.n_nodes + 1

    @property
    def time_feature(self) -> int:
        return self.state_dim - 1

    @property
    def reward_scale(self) -> float:
        return self.params.reward_scale

    # ---- dynamics ----------
    def reset(self, key: jax.Array) -> GraphState:
        """Every robot at ``start``, ``t = 0`` (deterministic; ``key`` is unused)."""
        del key
        node = jnp.full((self.n_robots,), self.params.start, jnp.int32)
        return GraphState(node=node, t=jnp.zeros((), jnp.int32))

    def arrived(self, state: GraphState) -> jax.Array:
        return state.node == self.params.goal

    def move_mask(self, state: GraphState) -> jax.Array:
        """bool[n, V]: neighbours of each robot's node plus staying; arrived robots only stay."""
        stay = state.node[:, None] == jnp.arange(self.n_nodes)[None, :]
        free = self.params.adjacency[state.node] | stay
        return jnp.where(self.arrived(state)[:, None], stay, free)

    def effective_moves(self, state: GraphState, x: jax.Array) -> jax.Array:
        """int32[n]: the node each robot ends up at; a move outside ``move_mask`` means staying."""
        x = jnp.asarray(x).astype(jnp.int32)
        xc = jnp.clip(x, 0, self.n_nodes - 1)
        ok = (x >= 0) & (x < self.n_nodes)
        ok &= jnp.take_along_axis(self.move_mask(state), xc[:, None], axis=1)[:, 0]
        return jnp.where(ok, xc, state.node)

    def transition(self, state: GraphState, x: jax.Array) -> GraphState:
        return GraphState(node=self.effective_moves(state, x), t=state.t + 1)

    def guard_mask(self, state: GraphState, x: jax.Array) -> jax.Array:
        """bool[n, E + 1]: column 0 (none) plus the edges guardable from each robot's new node."""
        new = self.effective_moves(state, x)
        return jnp.concatenate(
            [jnp.ones((self.n_robots, 1), bool), self.params.guardable[new]], axis=1
        )

    def guarded_edges(self, state: GraphState, x: jax.Array, y: jax.Array) -> jax.Array:
        """int32[n]: the edge each robot effectively guards, -1 for none or an infeasible guard."""
        y = jnp.asarray(y).astype(jnp.int32)
        yc = jnp.clip(y, 0, self.n_edges)
        ok = (y >= 0) & (y <= self.n_edges)
        ok &= jnp.take_along_axis(self.guard_mask(state, x), yc[:, None], axis=1)[:, 0]
        return jnp.where(ok, yc - 1, -1)

    def step_costs(self, state: GraphState, x: jax.Array, y: jax.Array) -> jax.Array:
        """float32[n]: each robot's discounted edge cost this step (0 when staying or arrived)."""
        p = self.params
        new = self.effective_moves(state, x)
        moving = (new != state.node) & ~self.arrived(state)
        edge = jnp.where(moving, p.edge_id[state.node, new], -1)
        base = jnp.where(moving, p.cost_matrix[state.node, new], 0.0)
        g = self.guarded_edges(state, x, y)
        n = self.n_robots
        # cover[k, i]: another robot k guards the edge robot i traverses
        cover = (g[:, None] == edge[None, :]) & (edge[None, :] >= 0) & ~jnp.eye(n, dtype=bool)
        factor = jnp.prod(jnp.where(cover, p.alpha_star, 1.0), axis=0)
        return base * factor

    def utility(self, state: GraphState, x: jax.Array, y: jax.Array) -> jax.Array:
        pending = ~jnp.all(self.arrived(state))
        return -jnp.sum(self.step_costs(state, x, y)) - self.params.delta * pending

    def truncated(self, state: GraphState) -> jax.Array:
        return state.t >= self.params.max_steps

    def goal_bonus(self, state: GraphState, next_state: GraphState) -> jax.Array:
        newly = self.done(next_state) & ~self.done(state)
        return self.params.goal_bonus * newly

    # ---- observation ----------
    def neighbours(self, state: GraphState) -> jax.Array:
        """bool[n, n]: fixed ``comm_graph`` if given, else robots within ``sensing_hops`` hops."""
        p = self.params
        if p.comm_graph is not None:
            adj = p.comm_graph
        else:
            adj = p.hop_dist[state.node[:, None], state.node[None, :]] <= p.sensing_hops
        return adj & ~jnp.eye(self.n_robots, dtype=bool)

    def _one_hot(self, node: jax.Array) -> jax.Array:
        return (node[..., None] == jnp.arange(self.n_nodes)).astype(jnp.float32)

    def observe(self, state: GraphState) -> jax.Array:
        """float[n, V + n V + n]: own one-hot node, every robot's one-hot node masked, the mask."""
        nb = self.neighbours(state)
        hot = self._one_hot(state.node)  # [n, V]
        seen = jnp.where(nb[:, :, None], hot[None, :, :], 0.0).reshape(self.n_robots, -1)
        return jnp.concatenate([hot, seen, nb.astype(jnp.float32)], axis=1)

    def state_vector(self, state: GraphState) -> jax.Array:
        """float[n V + 1]: every robot's one-hot node, then ``t / max_steps``."""
        t = (state.t / self.params.max_steps).astype(jnp.float32)[None]
        return jnp.concatenate([self._one_hot(state.node).reshape(-1), t])

    # ---- reference team and shaping ----------
    @property
    def n_naive_options(self) -> int:
        return 1

    def naive_moves(self, state: GraphState, option: jax.Array) -> jax.Array:
        """Every robot takes the next node of the cheapest path to the goal (one option)."""
        del option
        return jnp.where(self.arrived(state), state.node, self.params.next_hop[state.node])

    def potential(self, state: GraphState) -> jax.Array:
        """``phi(s) = -shaping_coef * sum_i dist_to_goal(s^i)`` (finite nodes only)."""
        d = self.params.dist_to_goal[state.node]
        return -self.params.shaping_coef * jnp.sum(jnp.where(jnp.isfinite(d), d, 0.0))

    # ---- optional capabilities ----------
    def exact_space(self) -> ExactSpace:
        """Every node, with every move of ``move_mask`` (the task's whole action set)."""
        s0 = self.reset(jax.random.PRNGKey(0))
        n_nodes = int(self.move_space.n)
        # each node's valid moves from the task's own mask (robot 0 at that node)
        masks = np.asarray(
            jax.vmap(lambda v: self.move_mask(s0.replace(node=jnp.full_like(s0.node, v)))[0])(
                jnp.arange(n_nodes)
            )
        )
        if not all(masks[v, v] for v in range(n_nodes)):
            raise InvalidParamError("the exact optimum needs staying to be a valid move everywhere")
        opts = [
            [v] + [int(u) for u in np.flatnonzero(masks[v]) if u != v]  # slot 0 = stay
            for v in range(n_nodes)
        ]
        d = max(len(o) for o in opts)
        cand = np.zeros((n_nodes, d), np.int32)
        ok = np.zeros((n_nodes, d), bool)
        for v, o in enumerate(opts):
            cand[v, : len(o)] = o
            ok[v, : len(o)] = True

        def make_state(idx):
            return s0.replace(node=idx.astype(s0.node.dtype))

        def local_index(state):
            return state.node.astype(jnp.int32)

        return ExactSpace(np.arange(n_nodes), cand, ok, make_state, local_index, "every valid move")

    def guard_value_bound(
        self, state: GraphState, x: jax.Array
    ) -> tuple[jax.Array, jax.Array] | None:
        """Every robot's edge discounted by every teammate that could guard it from its new
        node, as if each could guard all of them at once: an upper bound on the best guards'
        utility (a guard only ever multiplies a cost by ``alpha_star <= 1``). It is the maximum
        when no robot can guard two different edges that others traverse, since each then
        guards its one such edge. None (no bound) for a subclass with a utility of its own."""
        if type(self).utility is not GraphEnv.utility:
            return None
        p, n = self.params, self.n_robots
        new = self.effective_moves(state, x)
        moving = (new != state.node) & ~self.arrived(state)
        edge = jnp.where(moving, p.edge_id[state.node, new], -1)
        base = jnp.where(moving, p.cost_matrix[state.node, new], 0.0)
        # can[k, i]: robot k could guard the edge robot i traverses
        can = p.guardable[new][:, jnp.clip(edge, 0)] & (edge >= 0)[None, :]
        can &= ~jnp.eye(n, dtype=bool)
        bound = -jnp.sum(base * p.alpha_star ** jnp.sum(can, axis=0))
        bound -= p.delta * ~jnp.all(self.arrived(state))
        # robot k's distinct guardable edges: count each edge at its first robot only
        earlier = jnp.tril(edge[:, None] == edge[None, :], k=-1)  # [i, j]: j < i, same edge
        first = can & ~jnp.any(can[:, None, :] & earlier[None, :, :], axis=2)
        return bound, jnp.all(jnp.sum(first, axis=1) <= 1)

    def exact_guard_env(self) -> Environment:
        """:class:`RelevantGuardsGraph` over the same parameters (a subclass keeps its own)."""
        return RelevantGuardsGraph(params=self.params) if type(self) is GraphEnv else self

    def padded_to(self, group) -> GraphEnv:
        """This graph with as many edges and as large a guard bound as the largest of
        ``group`` (graphs with one node count, team and horizon): the extra edges join no
        nodes (no move uses them) and no node can guard them, so dynamics, rewards and every
        mask's true entries are unchanged; only the guard axis grows."""
        n_edges = max(g.n_edges for g in group)
        bound = max(g.params.guard_bound for g in group)
        p, extra = self.params, n_edges - self.n_edges
        if extra == 0 and bound == p.guard_bound:
            return self
        padded = p.replace(
            n_edges=n_edges,
            guard_bound=bound,
            edges=jnp.concatenate([p.edges, jnp.zeros((extra, 2), p.edges.dtype)]),
            edge_cost=jnp.concatenate([p.edge_cost, jnp.ones((extra,), p.edge_cost.dtype)]),
            guardable=jnp.concatenate([p.guardable, jnp.zeros((self.n_nodes, extra), bool)], 1),
        )
        return self.replace(params=padded)

    def dynamics_only(self) -> GraphEnv:
        """Observation parameters cleared: the instance's key for its exact optimum."""
        inf = jnp.asarray(jnp.inf, self.params.sensing_hops.dtype)
        return self.replace(params=self.params.replace(sensing_hops=inf, comm_graph=None))

    def plot_execution(self, rollout, path, title: str) -> str:
        """The robots on the graph, step by step (``bicl.plots``)."""
        from bicl.plots import plot_graph_execution

        plot_graph_execution(self, rollout, path, title=title)
        return "Decentralised graph execution"

    def reference_env(self, seed: int = 0):
        """:class:`bicl.bench.graph_reference.NumpyGraphEnv` built from this graph's
        description (:func:`graph_to_dict`)."""
        from bicl.bench.graph_reference import NumpyGraphEnv  # lazy: it imports this module

        return NumpyGraphEnv(self, seed=seed)


class RelevantGuardsGraph(GraphEnv):
    """The graph task with a guard feasible only on an edge another robot traverses this step.

    Only such a guard changes ``utility`` (a guarded edge discounts the *other* robots on it),
    so every joint guard has a feasible twin here with the same utility (its irrelevant guards
    set to none): the maximum over guards is unchanged, while the exact lower level's
    enumeration shrinks from ``K^n`` to ``k^n`` with ``k`` the pair's own count.
    """

    def guard_mask(self, state, x):
        mask = super().guard_mask(state, x)
        p = self.params
        new = self.effective_moves(state, x)
        moving = (new != state.node) & ~self.arrived(state)
        edge = jnp.where(moving, p.edge_id[state.node, new], -1)  # [n]
        on = edge[None, :] == jnp.arange(self.n_edges)[:, None]  # [E, n]: robot i traverses e
        others = jnp.sum(on, axis=1)[None, :] - on.T  # [k, E]: robots other than k on e
        return mask.at[:, 1:].set(mask[:, 1:] & (others > 0))

    def reference_env(self, seed: int = 0):
        """None: the NumPy reference steps the plain graph task, whose guards differ."""
        return None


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


def _register() -> None:
    from bicl.envs.registry import register

    register("graph", _graph_factory, _graph_names)


_register()
