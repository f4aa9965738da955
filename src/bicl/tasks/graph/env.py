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

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from bicl.errors import InvalidParamError
from bicl.tasks.protocol import DiscreteMoves, Environment, ExactSpace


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
