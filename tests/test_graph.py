"""Graph task: an independent plain-Python implementation checks the JAX one on random walks
through frozen graphs; generator, JSON format, validation and the exact guard solver."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest
from graph_reference import RefGraph  # tests/ is on sys.path
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bicl
from bicl.errors import InvalidParamError, UnknownEnvError
from bicl.tasks.graph import (
    CONFIGS,
    DENSITIES,
    GraphEnv,
    GraphFormatError,
    GraphState,
    frozen_names,
    frozen_text,
    graph_to_dict,
    load_graph,
    make_graph,
    save_graph,
)
from bicl.tasks.graph import gen as graph_gen
from bicl.tasks.protocol import shaping, step

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# a few graphs of every density and size (frozen graphs of one configuration share shapes, so
# jitted functions compile once per configuration and guard bound)
WALK_GRAPHS = [f"{d}_{r}_{v}/{i}" for d in DENSITIES for r, v in CONFIGS for i in (0, 7)]


def spec_of(name: str) -> dict:
    return json.loads(frozen_text(name))


@pytest.fixture(scope="module")
def probe():
    """Everything the walk test compares, one jitted call per step (env is an argument)."""

    @jax.jit
    def probe(env, state, x, y):
        out = step(env, state, x, y)
        return dict(
            move_mask=env.move_mask(state),
            guard_mask=env.guard_mask(state, x),
            utility=env.utility(state, x, y),
            next_node=out.next_state.node,
            t=out.next_state.t,
            reward=out.reward,
            terminated=out.terminated,
            truncated=out.truncated,
            obs=env.observe(state),
            neighbours=env.neighbours(state),
            state_vec=env.state_vector(state),
            shaping=shaping(env, state, out.next_state, out.terminated, 0.9),
            naive=env.naive_moves(state, 0),
        )

    return probe


# --------------------------------------------------------------------------------------------
# random walks: masks, utility, transition, observation against the reference


def _walk(probe, name: str, seed: int, greedy: float) -> bool:
    """Walk through ``name``, comparing every step with the reference; True if the team arrived.

    A move is a step along a cheapest path with probability ``greedy``, else mostly a random
    valid move and sometimes any integer (out of range or not adjacent: treated as staying).
    """
    spec = spec_of(name)
    hops = [0, 1, 2, math.inf][seed % 4]
    env = bicl.make(f"graph/{name}", sensing_hops=hops)
    ref = RefGraph(spec, sensing_hops=hops)
    rng = np.random.default_rng(seed)
    nodes = [ref.start] * ref.n
    state = env.reset(jax.random.PRNGKey(0))
    assert np.array_equal(np.asarray(state.node), nodes)
    for t in range(ref.max_steps):
        xs = []
        for s in nodes:
            r = rng.random()
            if r < greedy:
                xs.append(ref.toward(s))
            elif r < greedy + 0.85 * (1 - greedy):
                xs.append(int(rng.choice(sorted(ref.valid_moves(s)))))
            else:
                xs.append(int(rng.integers(-1, ref.V + 1)))
        new = [ref.new_node(s, x) for s, x in zip(nodes, xs, strict=True)]
        # guards: mostly feasible ones, sometimes any index (infeasible count as none)
        ys = []
        for v in new:
            options = [0] + [e + 1 for e in sorted(ref.guards[v])]
            if rng.random() < 0.8:
                ys.append(int(rng.choice(options)))
            else:
                ys.append(int(rng.integers(-1, ref.E + 2)))
        got = probe(env, state, jnp.asarray(xs, jnp.int32), jnp.asarray(ys, jnp.int32))

        want_moves = [[v in ref.valid_moves(s) for v in range(ref.V)] for s in nodes]
        assert np.array_equal(np.asarray(got["move_mask"]), want_moves)
        want_guards = [[ref.feasible(v, g) for g in range(ref.E + 1)] for v in new]
        assert np.array_equal(np.asarray(got["guard_mask"]), want_guards)
        u = ref.utility(nodes, xs, ys)
        assert float(got["utility"]) == pytest.approx(u, rel=1e-6, abs=1e-5)
        assert np.array_equal(np.asarray(got["next_node"]), new)
        assert int(got["t"]) == t + 1
        done_before = all(s == ref.goal for s in nodes)
        done_after = all(s == ref.goal for s in new)
        bonus = ref.bonus if done_after and not done_before else 0.0
        assert float(got["reward"]) == pytest.approx(u + bonus, rel=1e-6, abs=1e-5)
        assert bool(got["terminated"]) == done_after
        assert bool(got["truncated"]) == (t + 1 >= ref.max_steps and not done_after)
        assert np.array_equal(np.asarray(got["neighbours"]), ref.neighbours(nodes))
        assert np.array_equal(np.asarray(got["obs"]), ref.observe(nodes))
        want_sv = [1.0 if v == s else 0.0 for s in nodes for v in range(ref.V)] + [
            t / ref.max_steps
        ]
        np.testing.assert_allclose(np.asarray(got["state_vec"]), want_sv, rtol=1e-6)
        want_shaping = 0.9 * ref.potential(new) - ref.potential(nodes)
        assert float(got["shaping"]) == pytest.approx(want_shaping, rel=1e-5, abs=1e-5)
        # naive move: a neighbour on a cheapest path to the goal (or stay once there)
        for s, nxt in zip(nodes, np.asarray(got["naive"]).tolist(), strict=True):
            if s == ref.goal:
                assert nxt == s
            else:
                c = ref.cost[ref.eid[frozenset((s, nxt))]]
                assert c + ref.dist[nxt] == pytest.approx(ref.dist[s])
        nodes = new
        state = GraphState(node=got["next_node"], t=got["t"])
        if done_after:
            return True
    return False


@pytest.mark.parametrize("k, name", list(enumerate(WALK_GRAPHS)))
def test_walks_through_frozen_graphs(probe, k, name):
    greedy = [0.0, 0.6, 1.0][k % 3]
    arrived = _walk(probe, name, seed=k, greedy=greedy)
    if greedy == 1.0:
        assert arrived  # cheapest-path moves reach the goal within max_steps


@SETTINGS
@given(
    name=st.sampled_from(WALK_GRAPHS),
    seed=st.integers(0, 2**31 - 1),
    greedy=st.sampled_from([0.0, 0.5, 0.9]),
)
def test_random_walk_matches_reference(probe, name, seed, greedy):
    _walk(probe, name, seed, greedy)


def test_naive_team_follows_one_cheapest_path():
    env = bicl.make("graph/sparse_5_15/3")
    ref = RefGraph(spec_of("sparse_5_15/3"))
    state = env.reset(jax.random.PRNGKey(0))
    total, steps = 0.0, 0
    naive_step = jax.jit(
        lambda s: (env.naive_moves(s, 0), step(env, s, env.naive_moves(s, 0), 0 * s.node))
    )
    while not bool(env.done(state)):
        x, out = naive_step(state)
        assert len(set(np.asarray(x).tolist())) == 1  # the team moves together
        total, state, steps = total + float(out.reward), out.next_state, steps + 1
    want = -ref.n * ref.dist[ref.start] - ref.delta * steps + ref.bonus
    assert total == pytest.approx(want)
    assert 1 <= steps <= ref.V - 1  # a simple path


def test_guard_discounts_stack_and_guard_of_moving_robot_counts():
    # path 0-1-2 plus 1-3; node 1 and node 2 can both guard edge 0 (0-1)
    env = make_graph(
        n_robots=3,
        n_nodes=4,
        edges=[[0, 1], [1, 2], [1, 3]],
        edge_cost=[8, 4, 2],
        guardable=[[1, 0], [0, 0], [2, 1]],
        start=0,
        goal=2,
    )
    s = GraphState(node=jnp.array([0, 0, 1]), t=jnp.array(0))
    # robot 0 moves 0->1, robot 1 stays at 0 and guards edge 0, robot 2 stays at 1 and guards it
    x = jnp.array([1, 0, 1])
    assert float(env.utility(s, x, jnp.array([0, 1, 1]))) == pytest.approx(-8 * 0.25 - 1)
    # a robot's own guard does not discount its own edge
    assert float(env.utility(s, x, jnp.array([1, 0, 0]))) == pytest.approx(-8 - 1)
    # robots 0 and 1 cross together; robot 1's guard from its new node 1 covers robot 0 and
    # robot 0's covers robot 1
    x2 = jnp.array([1, 1, 1])
    assert float(env.utility(s, x2, jnp.array([1, 1, 0]))) == pytest.approx(-2 * 8 * 0.5 - 1)
    # the team has arrived: no cost, no time penalty
    done = GraphState(node=jnp.array([2, 2, 2]), t=jnp.array(3))
    assert float(env.utility(done, jnp.array([2, 2, 2]), jnp.zeros(3, int))) == 0.0
    assert env.move_mask(done).sum() == 3


def test_vmap_and_jit_agree_with_single_calls():
    env = bicl.make("graph/dense_5_10/4")
    key = jax.random.PRNGKey(3)
    nodes = jax.random.randint(key, (16, env.n_robots), 0, env.n_nodes)
    states = GraphState(node=nodes, t=jnp.zeros(16, jnp.int32))
    x = jax.vmap(env.naive_moves, in_axes=(0, None))(states, 0)
    y = jnp.ones((16, env.n_robots), jnp.int32)
    batched = jax.jit(jax.vmap(env.utility))(states, x, y)
    for b in range(16):
        s = GraphState(node=nodes[b], t=jnp.array(0))
        assert float(batched[b]) == pytest.approx(float(env.utility(s, x[b], y[b])))


# --------------------------------------------------------------------------------------------
# exact lower level against brute force


def _brute(ref, nodes, xs, probs=None, c=0.0, feasible_only=True):
    new = [ref.new_node(s, x) for s, x in zip(nodes, xs, strict=True)]
    if feasible_only:
        options = [[0] + [e + 1 for e in sorted(ref.guards[v])] for v in new]
    else:
        options = [range(ref.E + 1)] * ref.n
    best = -math.inf
    for ys in itertools.product(*options):
        val = ref.utility(nodes, xs, ys)
        if probs is not None:
            val -= c * sum(2.0 * (1.0 - probs[i][ys[i]]) for i in range(ref.n))
        best = max(best, val)
    return best


_solve = jax.jit(lambda env, s, x, p, c: bicl.solve_guards(env, s, x, p, c, return_value=True))


@SETTINGS
@given(
    name=st.sampled_from([f"{d}_{r}_{v}/{i}" for d in DENSITIES for r, v in CONFIGS for i in (2,)]),
    seed=st.integers(0, 2**31 - 1),
    penalised=st.booleans(),
)
def test_solve_guards_equals_brute_force(name, seed, penalised):
    env = bicl.make(f"graph/{name}")
    ref = RefGraph(spec_of(name))
    rng = np.random.default_rng(seed)
    nodes = [int(v) for v in rng.integers(0, ref.V, ref.n)]
    xs = [int(rng.choice(sorted(ref.valid_moves(s)))) for s in nodes]
    probs = rng.dirichlet(np.ones(ref.E + 1), size=ref.n) if penalised else None
    c = float(rng.choice([0.5, 5.0])) if penalised else 0.0
    state = GraphState(node=jnp.asarray(nodes, jnp.int32), t=jnp.array(0, jnp.int32))
    p_arg = None if probs is None else jnp.asarray(probs, jnp.float32)
    y, value = _solve(env, state, jnp.asarray(xs, jnp.int32), p_arg, c)
    y = np.asarray(y).tolist()
    new = [ref.new_node(s, x) for s, x in zip(nodes, xs, strict=True)]
    assert all(ref.feasible(v, g) for v, g in zip(new, y, strict=True)), "y* must be feasible"
    want = _brute(ref, nodes, xs, probs, c)
    assert float(value) == pytest.approx(want, rel=1e-5, abs=1e-4)
    got = ref.utility(nodes, xs, y)
    if probs is not None:
        got -= c * sum(2.0 * (1.0 - probs[i][y[i]]) for i in range(ref.n))
    assert got == pytest.approx(want, rel=1e-5, abs=1e-4)
    if ref.n == 3 and ref.V == 5 and not penalised:
        # over *all* joint guards (infeasible ones count as none) the optimum is the same
        assert _brute(ref, nodes, xs, feasible_only=False) == pytest.approx(want, abs=1e-4)


def test_guard_options_bound_is_tight():
    for name in frozen_names()[::7]:
        env = bicl.make(f"graph/{name}")
        ref = RefGraph(spec_of(name))
        most = max(len(g) for g in ref.guards.values())
        assert env.guard_options_bound == 1 + most
        # one robot on every node: the mask rows count each node's guard options
        wide = bicl.make(f"graph/{name}", n_robots=env.n_nodes)
        every = jnp.arange(env.n_nodes)
        per_node = wide.guard_mask(GraphState(node=every, t=jnp.array(0)), every).sum(axis=1)
        assert int(per_node.max()) == env.guard_options_bound


# --------------------------------------------------------------------------------------------
# generator


@pytest.mark.parametrize("density", DENSITIES)
@pytest.mark.parametrize("n_nodes", [5, 10, 15])
def test_generator_properties(density, n_nodes):
    p_guard, per_edge, cap = graph_gen.GUARD_RULES[density]
    for seed in range(12):
        spec = graph_gen.generate_graph(n_nodes, density, seed)
        assert spec == graph_gen.generate_graph(n_nodes, density, seed)  # deterministic
        g = nx.Graph()
        g.add_nodes_from(range(n_nodes))
        g.add_edges_from(map(tuple, spec["edges"]))
        assert nx.is_connected(g)
        assert g.number_of_edges() == len(spec["edges"]) == graph_gen.n_edges_for(n_nodes, density)
        assert nx.has_path(g, spec["start"], spec["goal"])
        hops = dict(nx.all_pairs_shortest_path_length(g))
        assert hops[spec["start"]][spec["goal"]] == max(max(r.values()) for r in hops.values())
        assert all(1 <= c <= 10 and isinstance(c, int) for c in spec["edge_cost"])
        load = np.zeros(n_nodes, int)
        per = np.zeros(len(spec["edges"]), int)
        for v, e in spec["guardable"]:
            a, b = spec["edges"][e]
            assert v in {a, b} | set(g[a]) | set(g[b])  # guard from near the edge only
            load[v] += 1
            per[e] += 1
        assert load.max() <= cap and per.max() <= per_edge
        # some guardable edge lies on a cheapest start-goal path
        for (u, v), c in zip(spec["edges"], spec["edge_cost"], strict=True):
            g[u][v]["weight"] = c
        ds = nx.single_source_dijkstra_path_length(g, spec["start"])
        dg = nx.single_source_dijkstra_path_length(g, spec["goal"])
        best = ds[spec["goal"]]

        on_cheapest = [
            min(ds[u] + c + dg[v], ds[v] + c + dg[u]) == best
            for (u, v), c in zip(spec["edges"], spec["edge_cost"], strict=True)
        ]
        assert any(on_cheapest[e] for _, e in spec["guardable"])
        make_graph(**spec)  # valid
    other = graph_gen.generate_graph(n_nodes, density, 999)
    assert other != graph_gen.generate_graph(n_nodes, density, 998)


def test_frozen_files_equal_regeneration(tmp_path):
    assert graph_gen.check_frozen() == []
    written = graph_gen.regenerate_frozen(tmp_path)
    assert len(written) == 120
    assert graph_gen.check_frozen(tmp_path) == []
    (tmp_path / "dense_5_15" / "3.json").write_text("{}")
    assert graph_gen.check_frozen(tmp_path) == [Path("dense_5_15/3.json")]
    assert graph_gen.main(["--check"]) == 0


def test_density_means_more_edges_and_guards():
    for r, v in CONFIGS:
        e = {d: [len(spec_of(f"{d}_{r}_{v}/{i}")["edges"]) for i in range(15)] for d in DENSITIES}
        gd = {
            d: [len(spec_of(f"{d}_{r}_{v}/{i}")["guardable"]) for i in range(15)] for d in DENSITIES
        }
        assert min(e["dense"]) > max(e["sparse"])
        assert np.mean(gd["dense"]) > 2 * np.mean(gd["sparse"])


# --------------------------------------------------------------------------------------------
# frozen sets, names and JSON


def test_all_frozen_graphs_load_by_name():
    names = frozen_names()
    assert len(names) == 120 and len(set(names)) == 120
    listed = set(bicl.list_envs())
    for name in names:
        env = bicl.make(f"graph/{name}")
        density, r, v = name.split("/")[0].split("_")
        assert isinstance(env, GraphEnv)
        assert env.n_robots == int(r) and env.n_nodes == int(v)
        assert env.max_steps == 3 * int(v)
        assert f"graph/{name}" in listed
    env = bicl.make("graph/sparse_3_10/7", n_robots=4, alpha_star=0.25, delta=2, goal_bonus=5)
    assert env.n_robots == 4 and float(env.params.alpha_star) == 0.25
    assert float(env.params.delta) == 2 and float(env.params.goal_bonus) == 5


@pytest.mark.parametrize(
    "name", ["graph/sparse_3_10/15", "graph/medium_3_10/0", "graph/sparse_4_10/0", "graph/x"]
)
def test_unknown_frozen_name(name):
    with pytest.raises(UnknownEnvError, match="unknown graph"):
        bicl.make(name)


def test_json_round_trip(tmp_path):
    env = bicl.make("graph/dense_5_15/9", sensing_hops=math.inf, alpha_star=0.3, delta=0.5)
    f = tmp_path / "g.json"
    save_graph(env, f)
    back = load_graph(f)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(env)
    for a, b in zip(jax.tree_util.tree_leaves(env), jax.tree_util.tree_leaves(back), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert graph_to_dict(back) == graph_to_dict(env)
    # a hand-written file with float costs and a fixed communication graph
    spec = dict(
        n_nodes=3,
        edges=[[0, 1], [1, 2]],
        edge_cost=[1.5, 0.1],
        guardable=[[1, 0]],
        start=0,
        goal=2,
        n_robots=2,
        comm_graph=[[0, 1], [0, 0]],
    )
    f2 = tmp_path / "h.json"
    f2.write_text(json.dumps(spec))
    env2 = bicl.make("graph", path=f2)
    d2 = graph_to_dict(env2)
    assert {k: d2[k] for k in spec} == spec
    save_graph(env2, f2)
    assert graph_to_dict(load_graph(f2)) == d2
    nb = env2.neighbours(env2.reset(jax.random.PRNGKey(0)))
    assert np.asarray(nb).tolist() == [[False, True], [False, False]]
    assert bicl.make("graph", path=f2, n_robots=3, comm_graph=None).n_robots == 3


GOOD = dict(
    n_nodes=4,
    edges=[[0, 1], [1, 2], [2, 3]],
    edge_cost=[1, 2, 3],
    guardable=[[1, 0], [2, 2]],
    start=0,
    goal=3,
)


def _with(**changes):
    spec = dict(GOOD)
    for k, v in changes.items():
        if v is None:
            spec.pop(k)
        else:
            spec[k] = v
    return spec


@pytest.mark.parametrize(
    "spec, message",
    [
        (_with(edges=None), "missing key 'edges'"),
        (_with(goal=None), "missing key 'goal'"),
        (_with(edges=[[0, 1], [1, 4], [2, 3]]), "edge 1 [1, 4] names node 4; nodes are 0..3"),
        (_with(edges=[[0, -1], [1, 2], [2, 3]]), "names node -1"),
        (_with(start=7), "start 7 is not a node"),
        (_with(goal=-1), "goal -1 is not a node"),
        (_with(guardable=[[4, 0]]), "guardable entry 0 names node 4"),
        (_with(guardable=[[0, 3]]), "guardable entry 0 names edge 3; edges are 0..2"),
        (_with(guardable=[[1, 0], [1, 0]]), "guardable entry 1 repeats [1, 0]"),
        (_with(edges=[[0, 1], [2, 2], [2, 3]]), "edge 1 is a self-loop at node 2"),
        (_with(edges=[[0, 1], [1, 2], [1, 0]]), "edge 2 [1, 0] duplicates edge 0"),
        (_with(edge_cost=[1, 0, 3]), "edge_cost of edge 1 must be a positive number, got 0"),
        (_with(edge_cost=[1, -2, 3]), "edge_cost of edge 1 must be a positive number"),
        (_with(edge_cost=[1, 2]), "edge_cost must have one number per edge (3)"),
        (_with(edges=[[0, 1], [1, 2], [0, 2]]), "no path from start 0 to goal 3"),
        (_with(goal=0), "start and goal must differ"),
        (_with(edges=[[0, 1.5], [1, 2], [2, 3]]), "edges must hold integers only"),
        (_with(edges=[0, 1, 2]), "edges must be a list of [u, v] pairs"),
        (_with(n_nodes="four"), "n_nodes must be a number"),
        (_with(alpha_star=1.5), "alpha_star must be in (0, 1]"),
        (_with(delta=-1), "delta must be a finite number >= 0"),
        (_with(colour="red"), "unknown graph parameter 'colour'"),
    ],
)
def test_malformed_file_refused(tmp_path, spec, message):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(spec))
    with pytest.raises(GraphFormatError) as err:
        bicl.make("graph", path=f)
    assert isinstance(err.value, ValueError) and isinstance(err.value, InvalidParamError)
    assert message in str(err.value)
    assert str(f) in str(err.value) and "\n" not in str(err.value)


def test_unreadable_files_refused(tmp_path):
    with pytest.raises(GraphFormatError, match="cannot read graph file"):
        bicl.make("graph", path=tmp_path / "nope.json")
    f = tmp_path / "x.json"
    f.write_text("{not json")
    with pytest.raises(GraphFormatError, match="is not valid JSON"):
        bicl.make("graph", path=f)
    f.write_text("[1, 2]")
    with pytest.raises(GraphFormatError, match="must hold a JSON object"):
        bicl.make("graph", path=f)
    f.write_text(json.dumps(GOOD))
    assert bicl.make("graph", path=f, n_robots=2).n_robots == 2
    with pytest.raises(InvalidParamError, match="n_robots must be >= 1"):
        bicl.make("graph", path=f, n_robots=0)
    with pytest.raises(InvalidParamError, match="not both"):
        bicl.make("graph/sparse_3_5/0", path=f)


def test_docs_json_example_loads(tmp_path):
    text = (Path(__file__).parent.parent / "docs" / "graph.md").read_text()
    block = text.split("```json\n", 1)[1].split("```", 1)[0]
    f = tmp_path / "doc.json"
    f.write_text(block)
    env = bicl.make("graph", path=f)
    assert env.n_nodes == 5 and env.n_edges == 5 and float(env.params.alpha_star) == 0.5
    assert env.guard_options_bound == 3  # node 4 guards two edges


def test_plot_graph_writes_png(tmp_path):
    from bicl.tasks.graph.draw import draw_graph, graph_of, plot_graph, plot_graphs

    env = bicl.make("graph/sparse_3_5/0")
    g = graph_of(env)
    assert g.number_of_edges() == env.n_edges
    assert all(g[u][v]["weight"] > 0 for u, v in g.edges())
    fig = plot_graph(env, tmp_path / "g.png", title="x", state=env.reset(None))
    assert (tmp_path / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pos = draw_graph(env, fig.axes[0])
    assert sorted(pos) == list(range(env.n_nodes))
    plot_graphs([env, bicl.make("graph/dense_3_5/1")], tmp_path / "two.png", titles=["a", "b"])
    assert (tmp_path / "two.png").stat().st_size > 1000
