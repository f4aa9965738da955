"""Approximate lower level (``solve_guards(method="approx" | "auto")``) against the exact one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bicl
from bicl.bench.solver import sample_states
from bicl.solvers.alignment import alignment_penalty
from bicl.solvers.lower_level import AUTO_MAX_COMBOS, exact_combinations, solve_guards
from bicl.tasks.route.env import RouteState, make_route

SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])

N4 = bicl.make("route/N4_M4")
N20 = bicl.make("route/N20_M6")


# one compilation per method and env structure: the env is a pytree argument
_JIT = {
    m: jax.jit(
        lambda env, s, x, eta, c, m=m: solve_guards(env, s, x, eta, c, return_value=True, method=m)
    )
    for m in ("exact", "approx", "auto")
}


def _solve(env, method):
    return lambda s, x, eta, c: _JIT[method](env, s, x, eta, c)


def _objective(env, s, x, y, eta, c):
    """U(s, x, y) - c * sum_i H_i, computed directly."""
    return float(env.utility(s, x, y)) - c * float(jnp.sum(alignment_penalty(eta, y)))


def _route_state(pos):
    return RouteState(pos=jnp.asarray(pos, jnp.float32), t=jnp.zeros((), jnp.int32))


def _inputs(env):
    n, p = env.n_robots, env.params
    v = float(p.v_max)
    special = [0.0, float(p.length), *np.asarray(p.zones)[:, [0, 2]].ravel().tolist()]
    pos = st.lists(
        st.one_of(st.sampled_from(special), st.floats(0.0, float(p.length))),
        min_size=n,
        max_size=n,
    )
    vel = st.lists(st.one_of(st.just(0.0), st.floats(-v, v)), min_size=n, max_size=n)
    return pos, vel


# ----------------------------------------------------------------------------------------------
# feasibility


@SETTINGS
@given(data=st.data(), use_eta=st.booleans(), c=st.sampled_from([0.0, 1.0, 10.0]))
def test_approx_never_infeasible_and_value_is_its_objective(data, use_eta, c):
    env = N20
    pos_s, vel_s = _inputs(env)
    s = _route_state(data.draw(pos_s))
    x = jnp.asarray(data.draw(vel_s), jnp.float32)
    seed = data.draw(st.integers(0, 2**16))
    eta = jax.nn.softmax(3.0 * jax.random.normal(jax.random.PRNGKey(seed), (20, env.n_guards)))
    y, value = _solve(env, "approx")(s, x, eta if use_eta else None, c)
    mask = np.asarray(env.guard_mask(s, x))
    assert mask[np.arange(env.n_robots), np.asarray(y)].all()
    assert float(value) == pytest.approx(
        _objective(env, s, x, y, eta, c if use_eta else 0.0), rel=1e-5, abs=1e-5
    )
    # never worse than either start: no guard at all, or eta's most probable feasible guard
    none = jnp.zeros(env.n_robots, jnp.int32)
    assert float(value) >= _objective(env, s, x, none, eta, c if use_eta else 0.0) - 1e-4
    if use_eta:
        p = np.where(mask, np.asarray(eta), -1.0)
        y_eta = jnp.asarray(p.argmax(axis=1), jnp.int32)
        assert float(value) >= _objective(env, s, x, y_eta, eta, c) - 1e-4


def test_approx_feasible_on_visited_graph_states_and_64_robots():
    env = bicl.make("graph/dense_5_15/0")
    rng = np.random.default_rng(0)  # random joint nodes, random valid moves
    adj = np.asarray(env.params.adjacency) | np.eye(env.n_nodes, dtype=bool)
    nodes = rng.integers(0, env.n_nodes, (128, 5))
    moves = np.array([[rng.choice(np.flatnonzero(adj[v])) for v in row] for row in nodes])
    states = env.reset(jax.random.PRNGKey(0)).replace(
        node=jnp.asarray(nodes, jnp.int32), t=jnp.zeros(128, jnp.int32)
    )
    xs = jnp.asarray(moves, jnp.int32)
    y = jax.jit(jax.vmap(lambda s, x: solve_guards(env, s, x, method="approx")))(states, xs)
    mask = jax.vmap(env.guard_mask)(states, xs)
    assert bool(jnp.all(jnp.take_along_axis(mask, y[..., None], axis=-1)))
    big = bicl.make("route/N20_M6", n_robots=64)
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    pos = jnp.round(jax.random.uniform(k1, (16, 64), maxval=30.0))  # on zone edges too
    states = RouteState(pos=pos, t=jnp.zeros((16,), jnp.int32))
    xs = jax.random.uniform(k2, (16, 64), minval=-3.0, maxval=3.0)
    y = jax.jit(jax.vmap(lambda s, x: solve_guards(big, s, x, method="auto")))(states, xs)
    mask = jax.vmap(big.guard_mask)(states, xs)
    assert y.shape == (16, 64)
    assert bool(jnp.all(jnp.take_along_axis(mask, y[..., None], axis=-1)))


# ----------------------------------------------------------------------------------------------
# exactness where the problem separates over robots


def _one_robot_per_zone(env, pos) -> bool:
    z = np.asarray(env.params.zones)
    inside = (np.asarray(pos)[:, None] >= z[None, :, 0]) & (np.asarray(pos)[:, None] <= z[:, 2])
    return bool(np.all(inside.sum(axis=0) <= 1))


N3_ON_M4 = make_route(n_robots=3, zones=np.asarray(N4.params.zones).tolist())


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data(), c=st.sampled_from([0.0, 5.0]))
def test_approx_equals_exact_with_one_robot_per_zone(data, c):
    env = N3_ON_M4
    pos_s, vel_s = _inputs(env)
    pos = data.draw(pos_s.filter(lambda p: _one_robot_per_zone(env, p)))
    s, x = _route_state(pos), jnp.asarray(data.draw(vel_s), jnp.float32)
    eta = jax.nn.softmax(jax.random.normal(jax.random.PRNGKey(len(pos)), (3, env.n_guards)))
    _, v_exact = _solve(env, "exact")(s, x, eta, c)
    _, v_approx = _solve(env, "approx")(s, x, eta, c)
    assert float(v_approx) == pytest.approx(float(v_exact), rel=1e-6, abs=1e-6)


# ----------------------------------------------------------------------------------------------
# gap on visited states, auto


@pytest.mark.parametrize("name", ["route/N5_M4", "graph/dense_5_10/0"])
def test_gap_to_exact_is_small_on_visited_states(name):
    env = bicl.make(name)
    states, xs = sample_states(env, jax.random.PRNGKey(3), 192)
    ex = jax.jit(jax.vmap(lambda s, x: solve_guards(env, s, x, return_value=True)[1]))
    ap = jax.jit(
        jax.vmap(lambda s, x: solve_guards(env, s, x, return_value=True, method="approx")[1])
    )
    v_e, v_a = np.asarray(ex(states, xs)), np.asarray(ap(states, xs))
    assert np.all(v_a <= v_e + 1e-4)  # exact is an upper bound
    rel = (v_e - v_a) / np.maximum(np.abs(v_e), 1e-9)
    assert rel.mean() < 5e-3 and rel.max() < 0.1
    assert np.mean(rel < 1e-5) > 0.9  # exact on the vast majority of states


def test_auto_picks_exact_when_cheap_else_approx():
    assert exact_combinations(N4) <= AUTO_MAX_COMBOS < exact_combinations(N20)
    s = N4.reset(jax.random.PRNGKey(0)).replace(pos=jnp.asarray([9.0, 10.0, 16.0, 21.0]))
    x = jnp.asarray([0.0, 3.0, 1.0, 3.0])
    np.testing.assert_array_equal(
        _JIT["auto"](N4, s, x, None, 0.0)[0], _JIT["exact"](N4, s, x, None, 0.0)[0]
    )
    s20 = N20.reset(jax.random.PRNGKey(0)).replace(pos=jnp.linspace(0.0, 30.0, 20))
    x20 = jnp.full((20,), 1.0)
    with pytest.raises(bicl.TooLargeError):
        solve_guards(N20, s20, x20)  # the default stays exact
    np.testing.assert_array_equal(
        _JIT["auto"](N20, s20, x20, None, 0.0)[0], _JIT["approx"](N20, s20, x20, None, 0.0)[0]
    )
    with pytest.raises(bicl.InvalidParamError, match="method"):
        solve_guards(N4, s, x, method="greedy")


def test_solver_scaling_rows():
    from bicl.bench.solver_scaling import format_rows, solver_scaling

    rows = solver_scaling(team_sizes=(3, 12), batch=8, reps=1)
    small, big = rows
    assert small["combos"] == 27 and small["auto"] == "exact"
    assert small["gap_mean"] is not None and -1e-6 <= small["gap_mean"] <= small["gap_worst"]
    assert big["exact_solves_per_s"] is None and big["auto"] == "approx"
    assert all(r["approx_feasible"] and r["approx_solves_per_s"] > 0 for r in rows)
    assert len(format_rows(rows)) == 3
