"""Random graphs for the graph task and the frozen test sets (`docs/graph.md`, paper §V-B).

A graph with ``V`` nodes is drawn as follows, deterministically from one integer seed:

* **edges**: ``m`` edges uniformly at random among connected graphs on ``V`` labelled nodes
  (``networkx.gnm_random_graph``, redrawn until connected, so every pair of nodes - in
  particular start and goal - is joined by a path). ``m`` depends on the density:

  - ``sparse``: a spanning tree plus ``ceil(V / 5)`` edges, ``m = V - 1 + ceil(V / 5)``
    (5, 11, 17 edges for 5, 10, 15 nodes; mean degree about 2.2);
  - ``dense``: a spanning tree plus 40% of the remaining node pairs,
    ``m = V - 1 + ceil(0.4 * (V (V - 1) / 2 - (V - 1)))`` (7, 24, 51 edges; mean degree 2.8-6.8).

* **edge costs**: integers uniform in ``1..10``.
* **start, goal**: a pair of nodes at the largest hop distance (uniform among such pairs).
* **guardable edges**: an edge ``{a, b}`` can only be guarded from the closed neighbourhood of
  its endpoints (``a``, ``b`` or a neighbour of either). Visiting the edges in random order:

  - ``sparse``: each edge is guardable with probability 1/2, from one such node; a node guards
    at most 2 edges;
  - ``dense``: every edge is guardable from two such nodes; a node guards at most 4 edges;

  a node already at its cap is skipped. Before that pass, one random edge of the cheapest
  start-goal path is made guardable from one random node near it (it counts towards that edge's
  quota), so guarding matters on every graph.

The caps keep ``guard_options_bound`` at most 3 (sparse) or 5 (dense), so the exact lower level
enumerates at most ``5^5 = 3125`` joint guards for five robots.

The frozen sets, ``graph/{density}_{robots}_{nodes}/{index}``, are 15 graphs per density and
configuration in ``CONFIGS``; graph ``name`` is drawn with seed ``zlib.crc32(name)``. Regenerate
them (they are package data and must not change silently) with::

    python -m bicl.tasks.graph.gen            # rewrite src/bicl/data/graphs
    python -m bicl.tasks.graph.gen --check    # exit 1 if the shipped files differ
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import zlib
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from bicl.errors import InvalidParamError
from bicl.tasks.graph.spec import CONFIGS, DENSITIES, N_FROZEN, dumps_graph, make_graph, save_graph

#: density -> (probability an edge is guardable, guard nodes per guardable edge, cap per node)
GUARD_RULES = {"sparse": (0.5, 1, 2), "dense": (1.0, 2, 4)}
COST_RANGE = (1, 10)
GENERATOR_VERSION = 1
#: Where the frozen sets live inside the source tree.
DATA_DIR = Path(__file__).resolve().parents[2] / "data" / "graphs"  # bicl/data/graphs


def n_edges_for(n_nodes: int, density: str) -> int:
    """Number of edges of a random ``density`` graph with ``n_nodes`` nodes (see module doc)."""
    tree = n_nodes - 1
    if density == "sparse":
        return tree + math.ceil(n_nodes / 5)
    if density == "dense":
        return tree + math.ceil(0.4 * (n_nodes * (n_nodes - 1) // 2 - tree))
    raise InvalidParamError(f"density must be 'sparse' or 'dense', got {density!r}")


def generate_graph(n_nodes: int, density: str, seed: int) -> dict[str, Any]:
    """A random graph description (the JSON keys of ``docs/graph.md``), deterministic in seed."""
    if n_nodes < 2:
        raise InvalidParamError(f"n_nodes must be >= 2, got {n_nodes}")
    m = min(n_edges_for(n_nodes, density), n_nodes * (n_nodes - 1) // 2)
    rng = np.random.default_rng(seed)
    while True:  # rejection: uniform over connected graphs with m edges
        g = nx.gnm_random_graph(n_nodes, m, seed=int(rng.integers(2**31)))
        if nx.is_connected(g):
            break
    edges = sorted((min(u, v), max(u, v)) for u, v in g.edges())
    lo, hi = COST_RANGE
    cost = [int(c) for c in rng.integers(lo, hi + 1, size=len(edges))]

    hops = dict(nx.all_pairs_shortest_path_length(g))
    far = max(hops[u][v] for u in g for v in g)
    pairs = [(u, v) for u in range(n_nodes) for v in range(n_nodes) if u < v and hops[u][v] == far]
    start, goal = pairs[int(rng.integers(len(pairs)))]
    if rng.random() < 0.5:
        start, goal = goal, start

    for (u, v), c in zip(edges, cost, strict=True):
        g[u][v]["weight"] = c
    path = nx.dijkstra_path(g, start, goal)
    on_path = [edges.index((min(a, b), max(a, b))) for a, b in itertools.pairwise(path)]

    p_guard, per_edge, cap = GUARD_RULES[density]
    load = np.zeros(n_nodes, int)
    guard: set[tuple[int, int]] = set()

    def room(e: int) -> list[int]:
        a, b = edges[e]
        near = {a, b, *g[a], *g[b]}
        return sorted(v for v in near if load[v] < cap and (v, e) not in guard)

    def add(v: int, e: int) -> None:
        guard.add((v, e))
        load[v] += 1

    # first, so that no cap gets in the way: guarding matters on the cheapest route
    e0 = on_path[int(rng.integers(len(on_path)))]
    near0 = room(e0)
    add(near0[int(rng.integers(len(near0)))], e0)
    for e in rng.permutation(len(edges)):
        e = int(e)
        if rng.random() >= p_guard:
            continue
        have = sum(1 for _, f in guard if f == e)
        for v in rng.permutation(room(e))[: max(0, per_edge - have)]:
            add(int(v), e)

    return {
        "n_nodes": n_nodes,
        "edges": [list(e) for e in edges],
        "edge_cost": cost,
        "guardable": [list(p) for p in sorted(guard)],
        "start": int(start),
        "goal": int(goal),
    }


def frozen_seed(name: str) -> int:
    """Seed of frozen graph ``name`` (``"sparse_3_10/7"``), stable across Python versions."""
    return zlib.crc32(name.encode("ascii"))


def frozen_spec(density: str, n_robots: int, n_nodes: int, index: int) -> dict[str, Any]:
    """The file contents of one frozen graph (graph, ``n_robots`` and generator metadata)."""
    name = f"{density}_{n_robots}_{n_nodes}/{index}"
    seed = frozen_seed(name)
    spec = generate_graph(n_nodes, density, seed)
    spec["n_robots"] = n_robots
    spec["meta"] = {
        "name": f"graph/{name}",
        "density": density,
        "seed": seed,
        "generator": f"bicl.envs.graph_gen v{GENERATOR_VERSION}",
    }
    return spec


def write_graph_json(spec: dict[str, Any], path: str | Path) -> None:
    """Validate a graph description (as ``make_graph`` would) and write it as JSON."""
    make_graph(**{k: v for k, v in spec.items() if k != "meta"})
    save_graph(spec, path)


def frozen_specs() -> dict[Path, dict[str, Any]]:
    """Relative path (``sparse_3_10/7.json``) -> description of every frozen graph."""
    out = {}
    for density in DENSITIES:
        for n_robots, n_nodes in CONFIGS:
            for i in range(N_FROZEN):
                rel = Path(f"{density}_{n_robots}_{n_nodes}") / f"{i}.json"
                out[rel] = frozen_spec(density, n_robots, n_nodes, i)
    return out


def regenerate_frozen(root: str | Path = DATA_DIR) -> list[Path]:
    """Write every frozen graph under ``root``; returns the paths written."""
    root = Path(root)
    written = []
    for rel, spec in frozen_specs().items():
        (root / rel.parent).mkdir(parents=True, exist_ok=True)
        write_graph_json(spec, root / rel)
        written.append(root / rel)
    return written


def check_frozen(root: str | Path = DATA_DIR) -> list[Path]:
    """Relative paths of frozen files under ``root`` that are missing or differ from a rebuild."""
    root = Path(root)
    bad = []
    for rel, spec in frozen_specs().items():
        f = root / rel
        if not f.is_file() or f.read_text(encoding="utf-8") != dumps_graph(spec):
            bad.append(rel)
    return bad


def main(argv: list[str] | None = None) -> int:
    """``python -m bicl.tasks.graph.gen [--out DIR] [--check]``."""
    ap = argparse.ArgumentParser(prog="python -m bicl.tasks.graph.gen", description=__doc__)
    ap.add_argument("--out", default=str(DATA_DIR), help="folder of the frozen sets")
    ap.add_argument("--check", action="store_true", help="compare instead of writing")
    args = ap.parse_args(argv)
    if args.check:
        bad = check_frozen(args.out)
        for rel in bad:
            print(f"differs: {rel}", file=sys.stderr)
        print(f"{len(bad)} of {N_FROZEN * len(CONFIGS) * len(DENSITIES)} frozen graphs differ")
        return 1 if bad else 0
    paths = regenerate_frozen(args.out)
    print(f"wrote {len(paths)} graphs under {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
