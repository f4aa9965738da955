"""Exact optimum: against an independent exhaustive search, symmetry reduction, replay, limits."""

from __future__ import annotations

import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bicl
from bicl.analysis.optimum import count_states, exact_optimum, is_symmetric
from bicl.tasks.graph import RelevantGuardsGraph, make_graph
from bicl.tasks.route.env import DominantGuardsRoute, RouteEnv, make_route

# ----------------------------------------------------------------------------------------------
# independent reference: memoised exhaustive search over *ordered* joint states, every move of
# the action set (arrived robots included) and every feasible joint guard of all Y^n


def brute_force(env, moves_of) -> float:
    """Best undiscounted return from reset; ``moves_of(state) -> per-robot lists of moves``."""
    n, n_guards = env.n_robots, env.n_guards
    all_y = jnp.asarray(list(itertools.product(range(n_guards), repeat=n)), jnp.int32)
    rows = jnp.arange(n)[None, :]

    def outcome(s, x):  # best reward over every feasible joint guard, and the successor
        feasible = jnp.all(env.guard_mask(s, x)[rows, all_y], axis=1)
        u = jax.vmap(lambda y: env.utility(s, x, y))(all_y)
        nxt = env.transition(s, x)
        return jnp.max(jnp.where(feasible, u, -jnp.inf)) + env.goal_bonus(s, nxt), nxt

    outcomes = jax.jit(jax.vmap(outcome, in_axes=(None, 0)))
    done = jax.jit(env.done)
    s0 = env.reset(jax.random.PRNGKey(0))

    @functools.cache
    def expand(skey):  # every joint move of one state at once
        s = _unkey(s0, skey)
        xs = list(itertools.product(*moves_of(s)))
        r, nxt = outcomes(s, jnp.asarray(xs))
        leaves = [np.asarray(v) for v in jax.tree.leaves(nxt)]
        keys = [tuple(tuple(v[k].reshape(-1).tolist()) for v in leaves) for k in range(len(xs))]
        return np.asarray(r, np.float64), keys

    @functools.cache
    def value(skey, left):
        if left == 0 or bool(done(_unkey(s0, skey))):
            return 0.0
        r, keys = expand(skey)
        return max(float(ri) + value(k, left - 1) for ri, k in zip(r, keys, strict=True))

    return value(_key(s0), env.max_steps)


def _key(state):
    return tuple(tuple(np.asarray(v).reshape(-1).tolist()) for v in jax.tree.leaves(state))


def _unkey(template, key):
    leaves, tree = jax.tree.flatten(template)
    return jax.tree.unflatten(
        tree,
        [
            jnp.asarray(np.asarray(k, dtype=leaf.dtype).reshape(leaf.shape))
            for leaf, k in zip(leaves, key, strict=True)
        ],
    )


def route_moves(env):
    vels = [float(v) for v in range(int(env.params.v_max) + 1)]
    return lambda s: [vels] * env.n_robots


def graph_moves(env):
    mask_fn = jax.jit(env.move_mask)
    return lambda s: [list(np.flatnonzero(row)) for row in np.asarray(mask_fn(s))]


def replay(env, result):
    """Roll the optimal moves and guards through ``bicl.step``; return rewards and final state."""
    s = env.reset(jax.random.PRNGKey(0))
    rewards, positions = [], [np.asarray(_local(s))]
    for x, y in zip(result.moves, result.guards, strict=True):
        out = bicl.step(env, s, jnp.asarray(x), jnp.asarray(y))
        rewards.append(np.float32(out.reward))
        s = out.next_state
        positions.append(np.asarray(_local(s)))
    return np.asarray(rewards, np.float32), np.stack(positions), s


def _local(s):
    return s.pos if hasattr(s, "pos") else s.node


# ----------------------------------------------------------------------------------------------
# tiny instances

TINY_ROUTE = dict(
    n_robots=2,
    length=6.0,
    v_max=2.0,
    zones=[[1.0, 2.0, 4.0, 2.0], [3.0, 4.0, 5.0, 1.0]],
    max_steps=6,
    goal_bonus=10.0,
)


def tiny_graph(**kw):
    # 5 nodes: two routes from 0 to 4, a cheap risky one (0-1-4) and a guardable detour
    spec = dict(
        n_nodes=5,
        edges=[[0, 1], [1, 4], [0, 2], [2, 3], [3, 4], [1, 2]],
        edge_cost=[2, 6, 1, 2, 3, 1],
        guardable=[[1, 1], [2, 1], [4, 1], [3, 4], [2, 0], [1, 2]],
        start=0,
        goal=4,
        n_robots=2,
        alpha_star=0.3,
        max_steps=6,
    )
    return make_graph(**{**spec, **kw})


def test_route_equals_brute_force():
    env = make_route(**TINY_ROUTE)
    res = exact_optimum(env)
    assert res.team_return == pytest.approx(brute_force(env, route_moves(env)), abs=1e-4)
    assert res.terminated  # crossing pays here: a real trajectory, not "stay put"


@settings(max_examples=2, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    a=st.integers(0, 3),
    w=st.integers(1, 3),
    peak=st.integers(1, 4),
    bonus=st.sampled_from([0.0, 10.0]),
    beta=st.sampled_from([0.3, 0.8]),
)
def test_route_random_layouts_equal_brute_force(a, w, peak, bonus, beta):
    zones = [[a, a + w / 2, a + w, peak], [a + 1, a + 2, min(a + 1 + w, 6), peak]]
    env = make_route(**{**TINY_ROUTE, "zones": zones, "goal_bonus": bonus, "beta": beta})
    res = exact_optimum(env)
    assert res.team_return == pytest.approx(brute_force(env, route_moves(env)), abs=1e-4)


def test_graph_equals_brute_force():
    env = tiny_graph()
    res = exact_optimum(env)
    assert res.team_return == pytest.approx(brute_force(env, graph_moves(env)), abs=1e-4)


def test_frozen_graph_equals_brute_force():
    env = bicl.make("graph/sparse_3_5/0")
    res = exact_optimum(env)
    assert res.team_return == pytest.approx(brute_force(env, graph_moves(env)), abs=1e-4)


# ----------------------------------------------------------------------------------------------
# symmetry


def test_symmetry_reduction_equals_unreduced_search():
    env = make_route(
        n_robots=3, length=8.0, v_max=2.0, max_steps=9,
        zones=[[1.0, 3.0, 5.0, 2.0], [4.0, 5.0, 7.0, 2.0]],
    )  # fmt: skip
    sym, full = exact_optimum(env, symmetric=True), exact_optimum(env, symmetric=False)
    assert sym.symmetric and not full.symmetric
    assert sym.n_states == count_states(9, 3) == math.comb(11, 3) < full.n_states == 9**3
    assert sym.team_return == pytest.approx(full.team_return, abs=1e-4)
    g = tiny_graph(n_robots=3, max_steps=5)
    assert exact_optimum(g, symmetric=True).team_return == pytest.approx(
        exact_optimum(g, symmetric=False).team_return, abs=1e-4
    )


class _Skewed(RouteEnv):
    """Robot 0 is penalised for its position: robots are no longer interchangeable."""

    def utility(self, state, x, y):
        return super().utility(state, x, y) - 0.5 * state.pos[0]


def test_asymmetric_task_is_detected_and_searched_unreduced():
    base = make_route(**TINY_ROUTE)
    env = _Skewed(params=base.params)
    assert is_symmetric(base) and not is_symmetric(env)
    with pytest.raises(bicl.InvalidParamError, match="not symmetric"):
        exact_optimum(env, symmetric=True)
    res = exact_optimum(env)  # falls back to ordered joint states
    assert not res.symmetric
    assert res.team_return == pytest.approx(brute_force(env, route_moves(env)), abs=1e-4)


# ----------------------------------------------------------------------------------------------
# replay, lower bounds, limits


@functools.cache
def _preset_optimum(name):
    return exact_optimum(bicl.make(name))


@pytest.mark.parametrize("name", ["route/N3_M3", "graph/dense_3_10/0"])
def test_optimal_trajectory_replays_to_team_return(name):
    env = bicl.make(name)
    res = _preset_optimum(name)
    rewards, positions, final = replay(env, res)
    np.testing.assert_array_equal(rewards, res.rewards)
    assert math.fsum(float(r) for r in rewards) == res.team_return
    assert res.team_return == pytest.approx(res.dp_value, abs=1e-4)  # the table agrees
    np.testing.assert_array_equal(positions, res.positions)
    assert bool(env.done(final)) == res.terminated
    if not res.terminated:
        assert res.steps == env.max_steps
    # every guard is feasible and exact for its step
    s = env.reset(jax.random.PRNGKey(0))
    for x, y in zip(res.moves, res.guards, strict=True):
        x = jnp.asarray(x)
        mask = np.asarray(env.guard_mask(s, x))
        assert mask[np.arange(env.n_robots), y].all()
        s = env.transition(s, x)


def test_route_optimum_beats_constant_integer_speeds():
    env = bicl.make("route/N3_M3")
    res = _preset_optimum("route/N3_M3")
    play = jax.jit(lambda s, x: bicl.step(env, s, x, bicl.solve_guards(env, s, x)))
    for v in range(1, int(env.params.v_max) + 1):
        s, total = env.reset(jax.random.PRNGKey(0)), 0.0
        for _ in range(env.max_steps):
            out = play(s, jnp.full((env.n_robots,), float(v)))
            total, s = total + float(out.reward), out.next_state
            if bool(out.terminated):
                break
        assert res.team_return >= total - 1e-4
    stay = -env.params.delta * env.max_steps
    assert res.team_return > stay  # the presets make crossing worth it


def test_too_large_raises_naming_the_size():
    with pytest.raises(bicl.TooLargeError, match="joint states"):
        exact_optimum(bicl.make("route/N10_M4"))
    with pytest.raises(bicl.TooLargeError, match="state-move pairs"):
        exact_optimum(bicl.make("route/N5_M4"))
    with pytest.raises(bicl.TooLargeError, match="max_pairs=1,000"):
        exact_optimum(bicl.make("route/N3_M3"), max_pairs=1000)
    assert issubclass(bicl.TooLargeError, ValueError)


def test_random_start_is_rejected():
    with pytest.raises(bicl.InvalidParamError, match="start_spread"):
        exact_optimum(bicl.make("route/N3_M3", start_spread=2.0))


def test_non_integer_length_and_speed():
    # lattice {0..6, 6.5}, velocities {0, 1}: still exact against the brute force
    env = make_route(**{**TINY_ROUTE, "length": 6.5, "v_max": 1.5, "max_steps": 8})
    res = exact_optimum(env)
    assert res.n_local == 8 and res.n_moves == 2
    assert res.team_return == pytest.approx(brute_force(env, route_moves(env)), abs=1e-4)


# ----------------------------------------------------------------------------------------------
# value helpers, reference entry, command and plots


def test_optimum_return_and_gap():
    from bicl.analysis.optimum import optimality_gap, optimum_return

    env = make_route(**TINY_ROUTE)
    v = optimum_return(env)
    assert v == exact_optimum(env).team_return
    assert bicl.exact_optimum(env).team_return == v  # the top-level export is the same solver
    assert optimum_return(bicl.make("route/N10_M4")) is None  # too large
    assert optimum_return(bicl.make("route/N3_M3", start_spread=1.0)) is None  # random start
    assert optimality_gap(-20.0, -25.0) == pytest.approx(0.25)
    assert optimality_gap(None, -25.0) is None


def test_shipped_table_matches_the_solver():
    from bicl.analysis.optimum import known_optimum, optima_table, params_digest

    table = optima_table()
    # every key is the digest of the instance it names, so a lookup finds exactly that instance
    for digest, entry in table.items():
        assert params_digest(bicl.make(entry["name"])) == digest, entry["name"]
    for name in ("route/N3_M3", "graph/dense_3_5/0", "graph/sparse_3_5/1"):
        env = bicl.make(name)
        assert known_optimum(env) == pytest.approx(exact_optimum(env).team_return, abs=1e-4)
    # any changed parameter misses the table
    assert known_optimum(bicl.make("route/N3_M3", max_steps=59)) is None
    assert known_optimum(bicl.make("route/N3_M3", goal_bonus=9.0)) is None


def test_reference_reports_the_optimum():
    from bicl.analysis.reference import reference

    env = make_route(**TINY_ROUTE)
    out = reference(env, jax.random.PRNGKey(0), episodes=2)
    assert out["optimum"] == exact_optimum(env).team_return >= out["naive"] - 1e-4
    assert reference(env, jax.random.PRNGKey(0), episodes=2, optimum=False)["optimum"] is None


def _cli(argv):
    import argparse

    from bicl.commands import optimum as cmd

    parser = argparse.ArgumentParser()
    cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_command_json_and_plots(tmp_path, capsys):
    import json

    sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY_ROUTE.items()]
    png = tmp_path / "route.png"
    assert _cli(["optimum", "route", *sets, "--json", "--plot", str(png)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["team_return"] == exact_optimum(make_route(**TINY_ROUTE)).team_return
    assert len(data["moves"]) == data["steps"] == len(data["positions"]) - 1
    assert png.stat().st_size > 0 and data["plot"] == str(png)
    assert _cli(["optimum", "route", "--set=n_robots=1", "--set=length=2", "--set=zones=[]"]) == 0
    assert "team return" in capsys.readouterr().out
    with pytest.raises(bicl.TooLargeError):
        _cli(["optimum", "route/N3_M3", "--max-states", "10"])

    from bicl.experiments.optimum_plots import as_rollout, plot_optimum

    g = tiny_graph()
    res = exact_optimum(g)
    ro = as_rollout(g, res)
    assert int(ro.length) == res.steps and float(ro.ret) == pytest.approx(res.team_return)
    np.testing.assert_array_equal(np.asarray(ro.states.node), res.positions[:-1])
    assert plot_optimum(g, res, tmp_path / "graph.png").stat().st_size > 0


def test_shipped_plan_replays_to_the_solved_optimum(monkeypatch, capsys):
    import json

    import bicl.analysis.optimum as opt

    env = bicl.make("route/N3_M3")
    res = exact_optimum(env)
    entry = {"name": "route/N3_M3", "team_return": res.team_return, "plan": opt.plan_entry(res)}
    table = {opt.params_digest(env): json.loads(json.dumps(entry))}  # as read from the file
    monkeypatch.setattr(opt, "_TABLE", table)
    got = opt.shipped_optimum(env)
    for f in ("positions", "moves", "guards", "rewards"):
        np.testing.assert_array_equal(getattr(got, f), getattr(res, f), err_msg=f)
    for f in (*opt.PLAN_STATS, "terminated", "n_local", "n_moves", "action_set"):
        assert getattr(got, f) == getattr(res, f), f
    assert got.team_return == pytest.approx(res.team_return, abs=1e-9)
    assert opt.shipped_optimum(bicl.make("route/N4_M4")) is None  # not in this table
    # beyond the limits the command answers from the plan, and says so; never --executable
    assert _cli(["optimum", "route/N3_M3", "--max-states", "10", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["shipped"] and data["team_return"] == pytest.approx(res.team_return)
    assert data["moves"] == res.moves.tolist() and data["n_pairs"] == res.n_pairs
    with pytest.raises(bicl.TooLargeError, match="--executable needs it solved here"):
        _cli(["optimum", "route/N3_M3", "--max-states", "10", "--executable"])
    # a plan that no longer gives the table's value is refused
    table[opt.params_digest(env)]["plan"]["moves"][0] = [0, 0, 0]
    with pytest.raises(bicl.InvalidParamError, match="the task changed since it was solved"):
        opt.shipped_optimum(env)


def test_relevant_guard_pruning_keeps_the_guard_value():
    env = bicl.make("graph/dense_3_10/2")
    pruned = env.exact_guard_env()
    assert type(pruned) is not type(env)
    # random joint nodes and random valid moves (often onto shared edges: few nodes)
    rng = np.random.default_rng(0)
    adj = np.asarray(env.params.adjacency) | np.eye(env.n_nodes, dtype=bool)
    nodes = rng.integers(0, env.n_nodes, (512, 3))
    moves = np.array([[rng.choice(np.flatnonzero(adj[v])) for v in row] for row in nodes])
    states = env.reset(jax.random.PRNGKey(0)).replace(node=jnp.asarray(nodes, jnp.int32))
    states = states.replace(t=jnp.zeros(512, jnp.int32))
    xs = jnp.asarray(moves, jnp.int32)

    def value(e):
        return jax.jit(jax.vmap(lambda s, x: bicl.solve_guards(e, s, x, return_value=True)[1]))

    np.testing.assert_allclose(value(pruned)(states, xs), value(env)(states, xs), atol=1e-5)
    full = jax.vmap(env.guard_mask)(states, xs).sum()
    assert jax.vmap(pruned.guard_mask)(states, xs).sum() < full  # and it does prune


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), beta=st.sampled_from([0.05, 0.6, 0.95]))
def test_route_dominant_guards_keep_the_guard_value(seed, beta):
    # N5_M4's zones overlap two deep; positions on and off the lattice, zone borders and the
    # goal included, speeds in [-v_max, v_max] with full speed (no guard effect) often
    env = bicl.make("route/N5_M4", beta=beta)
    pruned = env.exact_guard_env()
    assert type(pruned) is not type(env)
    rng = np.random.default_rng(seed)
    b, n, vmax = 512, env.n_robots, float(env.params.v_max)
    marks = np.concatenate([np.asarray(env.params.zones)[:, [0, 2]].ravel(), [30.0]])
    pos = np.where(rng.random((b, n)) < 0.3, rng.choice(marks, (b, n)), rng.uniform(0, 30, (b, n)))
    pos = np.where(rng.random((b, n)) < 0.5, np.round(pos), pos)
    x = np.where(rng.random((b, n)) < 0.3, vmax, rng.uniform(-vmax, vmax, (b, n)))
    states = env.reset(jax.random.PRNGKey(0)).replace(pos=jnp.asarray(pos, jnp.float32))
    states = states.replace(t=jnp.zeros(b, jnp.int32))
    xs = jnp.asarray(x, jnp.float32)

    def value(e):
        return jax.jit(jax.vmap(lambda s, x: bicl.solve_guards(e, s, x, return_value=True)[1]))

    np.testing.assert_allclose(value(pruned)(states, xs), value(env)(states, xs), rtol=1e-6)
    m_full = jax.vmap(env.guard_mask)(states, xs)
    m_pruned = jax.vmap(pruned.guard_mask)(states, xs)
    assert np.all(m_pruned.sum(axis=-1) >= 1)  # every robot keeps an option
    assert np.all(~m_pruned | m_full)  # and only feasible ones
    assert m_pruned.sum() < m_full.sum()  # and it does prune


def test_bucketing_by_option_count_keeps_the_value(monkeypatch):
    import bicl.analysis.optimum as opt

    for env in (tiny_graph(),):  # pruned guards and per-k solvers together
        plain = exact_optimum(env)
        monkeypatch.setattr(opt, "_BUCKET_FROM", 0)  # force the per-k path on a tiny instance
        bucketed = exact_optimum(env)
        monkeypatch.undo()
        assert bucketed.team_return == pytest.approx(plain.team_return, abs=1e-5)
        assert bucketed.n_evals < plain.n_evals


def _bound_against_exact(env, benv, states, xs):
    """``env``'s exact best guards' utility on a batch (its own enumeration), and ``benv``'s
    ``guard_value_bound`` and exact flag there."""
    best = jax.vmap(lambda s, x: bicl.solve_guards(env, s, x, return_value=True)[1])(states, xs)
    bound, exact = jax.vmap(benv.guard_value_bound)(states, xs)
    return np.asarray(best), np.asarray(bound), np.asarray(exact)


def _graph_bound_cases(name, seed, alpha):
    """The graph's exact best guards' utility (the task's own enumeration, unpruned), its
    ``guard_value_bound`` and exact flag on 256 states, mostly crowded on three nodes."""
    env = bicl.make(name, alpha_star=alpha)
    rng = np.random.default_rng(seed)
    adj = np.asarray(env.params.adjacency) | np.eye(env.n_nodes, dtype=bool)
    few = rng.choice(env.n_nodes, 3, replace=False)  # few nodes: robots share edges and nodes
    nodes = rng.choice(few, (256, env.n_robots))
    nodes[:64] = rng.integers(0, env.n_nodes, (64, env.n_robots))
    moves = np.array([[rng.choice(np.flatnonzero(adj[v])) for v in row] for row in nodes])
    states = env.reset(jax.random.PRNGKey(0)).replace(node=jnp.asarray(nodes, jnp.int32))
    states = states.replace(t=jnp.zeros(256, jnp.int32))
    xs = jnp.asarray(moves, jnp.int32)
    return _bound_against_exact(env, env, states, xs)


def _route_bound_cases(name, seed, beta, pruned):
    """The route's exact best guards' utility, and the ``guard_value_bound`` and exact flag of
    the task (or of its pruned guards) on 256 states: positions in and between the zones
    (overlaps give robots several zones to choose from), on the zones' ends, some arrived."""
    env = bicl.make(name, beta=beta)
    benv = DominantGuardsRoute(params=env.params) if pruned else env
    rng = np.random.default_rng(seed)
    z = np.asarray(env.params.zones)
    pos = rng.uniform(z[:, 0].min(), z[:, 2].max(), (256, env.n_robots))
    ends = np.append(z[:, [0, 2]].ravel(), float(env.params.length))
    pos[:64] = rng.choice(ends, (64, env.n_robots))
    vmax = float(env.params.v_max)
    xs = rng.choice([0.0, vmax, -vmax, rng.uniform(-vmax, vmax)], (256, env.n_robots))
    xs[64:] = rng.uniform(-vmax, vmax, (192, env.n_robots))
    states = env.reset(jax.random.PRNGKey(0)).replace(
        pos=jnp.asarray(pos, jnp.float32), t=jnp.zeros(256, jnp.int32)
    )
    xs = jnp.asarray(xs, jnp.float32)
    return _bound_against_exact(env, benv, states, xs)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["graph/dense_5_10/0", "graph/dense_3_10/2", "graph/sparse_5_15/1"]),
    seed=st.integers(0, 2**31 - 1),
    alpha=st.sampled_from([0.1, 0.5, 1.0]),
)
def test_graph_guard_value_bound_bounds_the_exact_guards(name, seed, alpha):
    """The graph's ``guard_value_bound`` is never below the exact guards' utility and equals it
    wherever it says it is exact."""
    best, bound, exact = _graph_bound_cases(name, seed, alpha)
    assert np.all(bound >= best - 1e-5)
    np.testing.assert_allclose(bound[exact], best[exact], atol=1e-5)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["route/N5_M4", "route/N4_M4", "route/N3_M3"]),
    seed=st.integers(0, 2**31 - 1),
    beta=st.sampled_from([0.1, 0.6, 0.9]),
    pruned=st.booleans(),
)
def test_route_guard_value_bound_bounds_the_exact_guards(name, seed, beta, pruned):
    """The route's ``guard_value_bound`` (on the task and on its pruned guards) is never below
    the exact guards' utility and equals it wherever it says it is exact."""
    best, bound, exact = _route_bound_cases(name, seed, beta, pruned)
    assert np.all(bound >= best - 1e-4 * np.maximum(1.0, np.abs(best)))
    np.testing.assert_allclose(bound[exact], best[exact], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "cases",
    [
        functools.partial(_graph_bound_cases, "graph/dense_5_10/0", 0, 0.5),
        functools.partial(_graph_bound_cases, "graph/dense_3_10/2", 0, 0.1),
        functools.partial(_route_bound_cases, "route/N5_M4", 0, 0.6, True),
        functools.partial(_route_bound_cases, "route/N3_M3", 0, 0.6, False),
    ],
)
def test_guard_value_bound_cases_are_both_exact_and_not(cases):
    """The property tests' states exercise both of the bound's cases, exact and not (and the
    inexact bound is strictly above the maximum somewhere, so it is a bound, not the value)."""
    best, bound, exact = cases()
    assert exact.any() and not exact.all()
    assert np.any(bound[~exact] > best[~exact] + 1e-3)


class _SkewedGraph(RelevantGuardsGraph):
    """A graph whose utility has a term of its own (robot 0 pays for its node's index)."""

    def utility(self, state, x, y):
        return super().utility(state, x, y) - 0.5 * state.node[0]


def test_guard_value_bound_steps_aside_for_a_utility_of_its_own():
    """A subclass with its own utility gets no bound (the DP then evaluates every pair)."""
    route = make_route(**TINY_ROUTE)
    graph = bicl.make("graph/dense_3_10/1")
    for plain, skewed in [
        (DominantGuardsRoute(params=route.params), _Skewed(params=route.params)),
        (graph, _SkewedGraph(params=graph.params)),
    ]:
        s = plain.reset(jax.random.PRNGKey(0))
        x = plain.naive_moves(s, jnp.asarray(0))
        assert plain.guard_value_bound(s, x) is not None
        assert skewed.guard_value_bound(s, x) is None


class _NoBoundRoute(DominantGuardsRoute):
    """The pruned route without its guard-value bound: the DP evaluates every pair."""

    def guard_value_bound(self, state, x):
        return None


class _NoBoundGraph(RelevantGuardsGraph):
    """The pruned graph without its guard-value bound: the DP evaluates every pair."""

    def guard_value_bound(self, state, x):
        return None


@pytest.mark.parametrize(
    "name, fewer", [("graph/dense_3_10/1", 10), ("graph/sparse_3_10/4", 10), ("route/N3_M3", 5)]
)
def test_bounded_lazy_evaluation_equals_evaluating_every_pair(monkeypatch, name, fewer):
    """With the guard-value bound the DP enumerates guards only where a backup needs them: the
    same value tables at every horizon (to float32 rounding), the same plan, far fewer
    evaluations."""
    import bicl.analysis.optimum as opt

    monkeypatch.setattr(opt, "_BUCKET_FROM", 0)  # the per-k path, where the bound is used
    env = bicl.make(name)
    lazy, lazy_tables = opt.optimum_with_values(env)
    no_bound = _NoBoundRoute if name.startswith("route") else _NoBoundGraph
    full, full_tables = opt.optimum_with_values(no_bound(params=env.params))
    assert lazy.team_return == full.team_return and lazy.dp_value == full.dp_value
    np.testing.assert_array_equal(lazy.moves, full.moves)
    np.testing.assert_array_equal(lazy.guards, full.guards)
    assert len(lazy_tables.values) == len(full_tables.values) and lazy.backups == full.backups
    # the graph's bit for bit; the route's exact values come from a smaller enumeration,
    # rounded another way
    tol = 0.0 if name.startswith("graph") else 1e-6
    for a, b in zip(lazy_tables.values, full_tables.values, strict=True):
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol)
    assert lazy.n_evals < full.n_evals / fewer
    if not name.startswith("graph/sparse"):
        assert lazy.terminated  # a real crossing, not the stay-put optimum


def test_bounded_dp_in_small_blocks_equals_one_block(monkeypatch):
    """The backups and the lazy evaluations run in blocks of pairs to bound memory: backups in
    blocks of 97 pairs (across state boundaries) and lazy evaluations in blocks of 3 (this
    instance's backups make up to 15 bounds exact at once) give the tables, plan and
    evaluation count of blocks larger than the instance."""
    import bicl.analysis.optimum as opt

    monkeypatch.setattr(opt, "_BUCKET_FROM", 0)  # the per-k path, where the bound is used
    env = bicl.make("graph/dense_3_10/1")
    one, one_tables = opt.optimum_with_values(env)
    monkeypatch.setattr(opt, "_BACKUP_CHUNK", 97)
    monkeypatch.setattr(opt, "_RESOLVE_CHUNK", 3)
    small, small_tables = opt.optimum_with_values(env)
    assert one.n_pairs > 50 * 97  # the small blocks really do split it
    assert small.team_return == one.team_return and small.n_evals == one.n_evals
    np.testing.assert_array_equal(small.moves, one.moves)
    np.testing.assert_array_equal(small.guards, one.guards)
    assert len(small_tables.values) == len(one_tables.values)
    for a, b in zip(small_tables.values, one_tables.values, strict=True):
        np.testing.assert_array_equal(a, b)


def test_task_without_exact_space_has_no_optimum():
    from pathlib import Path

    from bicl.analysis.optimum import optimum_return
    from bicl.errors import InvalidParamError
    from bicl.tasks.protocol import exact_space

    example = Path(__file__).resolve().parents[1] / "examples" / "shield_corridor.py"
    env = bicl.make(f"{example}:make_corridor")
    assert exact_space(env) is None  # the capability's default: no exact optimum
    with pytest.raises(InvalidParamError, match="defines no exact_space"):
        bicl.exact_optimum(env)
    assert optimum_return(env) is None
