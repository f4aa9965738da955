"""Independent plain-Python reference of the graph task (`docs/graph.md`), shared by the tests.

Loops over lists and dicts built from the JSON description only: no JAX, no environment arrays.
"""

from __future__ import annotations

import heapq
import math
from collections import deque

from bicl.tasks.graph import GRAPH_DEFAULTS


class RefGraph:
    """The task of `docs/graph.md` written as loops over lists and dicts."""

    def __init__(self, spec: dict, **over):
        cfg = {**GRAPH_DEFAULTS, **{k: v for k, v in spec.items() if k != "meta"}, **over}
        self.n = cfg["n_robots"]
        self.V = cfg["n_nodes"]
        self.edges = [tuple(e) for e in cfg["edges"]]
        self.E = len(self.edges)
        self.cost = [float(c) for c in cfg["edge_cost"]]
        self.start, self.goal = cfg["start"], cfg["goal"]
        self.alpha, self.delta = cfg["alpha_star"], cfg["delta"]
        self.bonus, self.hops = cfg["goal_bonus"], float(cfg["sensing_hops"])
        # a fixed network: explicit, or the ring "i observes i+1 .. i+k (mod n)"
        self.comm = cfg.get("comm_graph")
        if cfg.get("comm_neighbours") is not None:
            k = cfg["comm_neighbours"]
            self.comm = [[0 < (j - i) % self.n <= k for j in range(self.n)] for i in range(self.n)]
        self.coef = cfg["shaping_coef"]
        self.max_steps = cfg["max_steps"] or 3 * self.V
        self.nbr = {v: set() for v in range(self.V)}
        self.eid = {}
        for e, (u, v) in enumerate(self.edges):
            self.nbr[u].add(v)
            self.nbr[v].add(u)
            self.eid[frozenset((u, v))] = e
        self.guards = {v: set() for v in range(self.V)}
        for v, e in cfg["guardable"]:
            self.guards[v].add(e)
        self.dist = self._dijkstra(self.goal)

    def _dijkstra(self, src):
        dist = [math.inf] * self.V
        dist[src] = 0.0
        heap = [(0.0, src)]
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist[u]:
                continue
            for v in self.nbr[u]:
                nd = d + self.cost[self.eid[frozenset((u, v))]]
                if nd < dist[v]:
                    dist[v] = nd
                    heapq.heappush(heap, (nd, v))
        return dist

    def hop(self, a, b):
        seen, queue = {a: 0}, deque([a])
        while queue:
            u = queue.popleft()
            for v in self.nbr[u]:
                if v not in seen:
                    seen[v] = seen[u] + 1
                    queue.append(v)
        return seen.get(b, math.inf)

    def valid_moves(self, node):
        return {node} if node == self.goal else self.nbr[node] | {node}

    def new_node(self, node, x):
        return x if x in self.valid_moves(node) else node  # invalid move = stay

    def feasible(self, new, y):
        return y == 0 or (1 <= y <= self.E and (y - 1) in self.guards[new])

    def utility(self, nodes, xs, ys):
        new = [self.new_node(s, x) for s, x in zip(nodes, xs, strict=True)]
        total = 0.0
        for i in range(self.n):
            if nodes[i] == self.goal or new[i] == nodes[i]:
                continue
            e = self.eid[frozenset((nodes[i], new[i]))]
            factor = 1.0
            for k in range(self.n):
                if k != i and self.feasible(new[k], ys[k]) and ys[k] == e + 1:
                    factor *= self.alpha
            total += factor * self.cost[e]
        pending = any(s != self.goal for s in nodes)
        return -total - (self.delta if pending else 0.0)

    def neighbours(self, nodes):
        if self.comm is not None:
            return [
                [i != j and bool(self.comm[i][j]) for j in range(self.n)] for i in range(self.n)
            ]
        return [
            [i != j and self.hop(nodes[i], nodes[j]) <= self.hops for j in range(self.n)]
            for i in range(self.n)
        ]

    def observe(self, nodes):
        nb = self.neighbours(nodes)
        out = []
        for i in range(self.n):
            row = [1.0 if v == nodes[i] else 0.0 for v in range(self.V)]
            for j in range(self.n):
                row += [1.0 if nb[i][j] and v == nodes[j] else 0.0 for v in range(self.V)]
            row += [1.0 if b else 0.0 for b in nb[i]]
            out.append(row)
        return out

    def toward(self, node):
        """A neighbour on a cheapest path to the goal (the node itself at the goal)."""
        if node == self.goal:
            return node
        return min(
            v
            for v in self.nbr[node]
            if self.cost[self.eid[frozenset((node, v))]] + self.dist[v] == self.dist[node]
        )

    def potential(self, nodes):
        return -self.coef * sum(self.dist[s] for s in nodes)


def greedy_guards(ref: RefGraph, nodes, xs) -> list[int]:
    """Sequential greedy guards (``bicl.analysis.reference``'s definition): robot i, in index
    order, takes
    the feasible guard that maximises U given robots 0..i-1's choices (later ones at none);
    ties go to the lowest guard index."""
    ys = [0] * ref.n
    for i in range(ref.n):
        new_i = ref.new_node(nodes[i], xs[i])
        best, best_val = 0, -math.inf
        for g in range(ref.E + 1):
            if not ref.feasible(new_i, g):
                continue
            val = ref.utility(nodes, xs, ys[:i] + [g] + ys[i + 1 :])
            if val > best_val:
                best, best_val = g, val
        ys[i] = best
    return ys


def naive_return(ref: RefGraph) -> float:
    """Return of the naive team (cheapest path together, greedy guards), goal bonus included."""
    nodes, total = [ref.start] * ref.n, 0.0
    for _ in range(ref.max_steps):
        xs = [ref.toward(s) for s in nodes]
        total += ref.utility(nodes, xs, greedy_guards(ref, nodes, xs))
        nodes = [ref.new_node(s, x) for s, x in zip(nodes, xs, strict=True)]
        if all(s == ref.goal for s in nodes):
            return total + ref.bonus
    return total
