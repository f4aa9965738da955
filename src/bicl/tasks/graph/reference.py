"""The graph task (`docs/graph.md`) as a plain Python/NumPy Gymnasium env, for ``bicl bench``.

Written the way a Gymnasium user would write it: one environment object built from the graph's
JSON description (:func:`bicl.tasks.graph.spec.graph_to_dict`: lists of edges, costs and guardable
pairs, no environment arrays), neighbour sets and an edge-id dict, hop distances by breadth-first
search once in ``__init__``, and Python loops over robots and edges in ``step``. Same semantics as
:class:`bicl.tasks.graph.env.GraphEnv`: a move is the next node (a neighbour or staying; a robot at
the
goal only stays; anything else counts as staying), a guard is ``edge + 1`` for an edge guardable
from the robot's *new* node (anything else counts as no guard), a traversed edge's cost is
multiplied by ``alpha_star`` per *other* robot guarding it, staying costs nothing, arrived robots
accrue nothing, ``delta`` while some robot has not arrived, the goal bonus once.
"""

from __future__ import annotations

import math
from collections import deque

import gymnasium as gym
import numpy as np

from bicl.tasks.graph.env import GraphEnv
from bicl.tasks.graph.spec import graph_to_dict


class NumpyGraphEnv(gym.Env):
    """Reference graph task in plain Python, one environment, loops over robots and edges.

    The action is ``(moves[n], guards[n])``; ``step`` returns the observation (``float32[n, V +
    n V + n]``, the layout of ``GraphEnv.observe``), the reward (``U`` plus the goal bonus, as
    ``bicl.step(...).reward``), ``terminated`` and ``truncated``.
    """

    def __init__(self, env: GraphEnv, seed: int = 0):
        spec = graph_to_dict(env)
        self.n = int(spec["n_robots"])
        self.V = int(spec["n_nodes"])
        self.E = len(spec["edges"])
        self.cost = [float(c) for c in spec["edge_cost"]]
        self.start, self.goal = int(spec["start"]), int(spec["goal"])
        self.alpha = float(spec["alpha_star"])
        self.delta = float(spec["delta"])
        self.bonus = float(spec["goal_bonus"])
        # unused under a fixed network, which graph_to_dict then writes instead
        self.hops = float(spec.get("sensing_hops", "inf"))
        self.max_steps = int(spec["max_steps"])
        comm = spec.get("comm_graph")
        self.comm = None if comm is None else [[bool(c) for c in row] for row in comm]
        self.nbr: list[set[int]] = [set() for _ in range(self.V)]
        self.eid: dict[tuple[int, int], int] = {}
        for e, (u, v) in enumerate(spec["edges"]):
            self.nbr[u].add(v)
            self.nbr[v].add(u)
            self.eid[(u, v)] = self.eid[(v, u)] = e
        self.guardable: list[set[int]] = [set() for _ in range(self.V)]
        for v, e in spec["guardable"]:
            self.guardable[v].add(e)
        # what an agent may do from each node (sorted, for sampling): moves, and guards y
        self.moves_from = [sorted(self.nbr[v] | {v}) for v in range(self.V)]
        self.moves_from[self.goal] = [self.goal]
        self.guards_from = [[0] + sorted(e + 1 for e in self.guardable[v]) for v in range(self.V)]
        self.hop = [self._bfs(v) for v in range(self.V)]
        width = self.V + self.n * self.V + self.n
        self.observation_space = gym.spaces.Box(0.0, 1.0, (self.n, width), np.float32)
        self.action_space = gym.spaces.Tuple(
            (
                gym.spaces.MultiDiscrete([self.V] * self.n),
                gym.spaces.MultiDiscrete([self.E + 1] * self.n),
            )
        )
        self.rng = np.random.default_rng(seed)
        self.nodes = [self.start] * self.n
        self.t = 0

    def _bfs(self, src: int) -> list[float]:
        dist = [math.inf] * self.V
        dist[src] = 0
        queue = deque([src])
        while queue:
            u = queue.popleft()
            for v in self.nbr[u]:
                if dist[v] == math.inf:
                    dist[v] = dist[u] + 1
                    queue.append(v)
        return dist

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.nodes = [self.start] * self.n
        self.t = 0
        return self._observe(), {}

    def random_action(self, rng: np.random.Generator) -> tuple[list[int], list[int]]:
        """A uniformly random valid move per robot, then a uniformly random feasible guard from
        the robot's new node (the distribution of ``move_mask`` / ``guard_mask`` sampling)."""
        u = rng.random(2 * self.n).tolist()
        moves, guards = [], []
        for i in range(self.n):
            options = self.moves_from[self.nodes[i]]
            x = options[int(u[i] * len(options))]
            feasible = self.guards_from[x]
            moves.append(x)
            guards.append(feasible[int(u[self.n + i] * len(feasible))])
        return moves, guards

    def _observe(self) -> np.ndarray:
        nodes, obs = self.nodes, []
        for i in range(self.n):
            row = [0.0] * self.V
            row[nodes[i]] = 1.0
            mask = []
            for j in range(self.n):
                if self.comm is not None:
                    sees = i != j and self.comm[i][j]
                else:
                    sees = i != j and self.hop[nodes[i]][nodes[j]] <= self.hops
                seen = [0.0] * self.V
                if sees:
                    seen[nodes[j]] = 1.0
                row += seen
                mask.append(1.0 if sees else 0.0)
            obs.append(row + mask)
        return np.asarray(obs, np.float32)  # what the Box observation space holds

    def step(self, action):
        moves, guards = action
        old = self.nodes
        arrived = [s == self.goal for s in old]
        new = []
        for i in range(self.n):
            x = int(moves[i])
            valid = not arrived[i] and (x == old[i] or x in self.nbr[old[i]])
            new.append(x if valid else old[i])  # an invalid move means staying
        guarded = []
        for k in range(self.n):
            y = int(guards[k])
            ok = 1 <= y <= self.E and (y - 1) in self.guardable[new[k]]
            guarded.append(y - 1 if ok else -1)  # an infeasible guard means none
        cost = 0.0
        for i in range(self.n):
            if arrived[i] or new[i] == old[i]:
                continue  # staying (and being at the goal) costs nothing
            e = self.eid[(old[i], new[i])]
            factor = 1.0
            for k in range(self.n):
                if k != i and guarded[k] == e:
                    factor *= self.alpha
            cost += factor * self.cost[e]
        reward = -cost - (0.0 if all(arrived) else self.delta)
        self.nodes = new
        self.t += 1
        terminated = all(s == self.goal for s in new)
        if terminated and not all(arrived):
            reward += self.bonus
        truncated = self.t >= self.max_steps and not terminated
        return self._observe(), reward, terminated, truncated, {}
