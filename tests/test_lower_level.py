"""Exact lower level ``solve_guards`` vs brute force over all (m+1)^n joint guards."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from route_reference import ref_utility

import bicl
from bicl.errors import BiclError, TooLargeError
from bicl.solvers.lower_level import exact_combinations, solve_guards
from bicl.tasks.route.env import RouteState, make_route

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])

N3 = bicl.make("route/N3_M3")
N5 = bicl.make("route/N5_M4")


def _state(pos) -> RouteState:
    return RouteState(pos=jnp.asarray(pos, jnp.float32), t=jnp.zeros((), jnp.int32))


def brute_force_loop(env, pos, x, eta=None, c=0.0):
    """Max over every joint guard of the plain-loop U minus c * sum_i 2 (1 - eta_i(y_i))."""
    n, m = env.n_robots, env.n_zones
    zones = np.asarray(env.params.zones)
    best = -np.inf
    for y in itertools.product(range(m + 1), repeat=n):
        if any(g > 0 and not zones[g - 1, 0] <= pos[i] <= zones[g - 1, 2] for i, g in enumerate(y)):
            continue  # infeasible
        v = ref_utility(env, pos, x, y)
        if eta is not None:
            v -= c * sum(2.0 * (1.0 - eta[i][g]) for i, g in enumerate(y))
        best = max(best, v)
    return best


_ALL = jnp.asarray(list(itertools.product(range(5), repeat=5)), jnp.int32)  # N5_M4: 5^5


@jax.jit
def brute_force_n5(env, state, x, eta, c):
    """Vectorised brute force over all 3125 joint guards of N5_M4 (U checked against the loop
    reference in test_route)."""
    mask = env.guard_mask(state, x)
    feasible = jnp.all(mask[jnp.arange(5)[None, :], _ALL], axis=1)
    u = jax.vmap(lambda y: env.utility(state, x, y))(_ALL)
    pen = c * jnp.sum(2.0 * (1.0 - eta[jnp.arange(5)[None, :], _ALL]), axis=1)
    return jnp.max(jnp.where(feasible, u - pen, -jnp.inf))


_solve = jax.jit(
    lambda env, s, x, eta, c: solve_guards(env, s, x, eta_probs=eta, c=c, return_value=True)
)
_solve_plain = jax.jit(lambda env, s, x: solve_guards(env, s, x, return_value=True))
_utility = jax.jit(lambda env, s, x, y: env.utility(s, x, y))


def positions(env):
    p = env.params
    special = sorted({0.0, float(p.length), *np.asarray(p.zones)[:, :3].ravel().tolist()})
    one = st.one_of(st.sampled_from(special), st.floats(0.0, float(p.length)))
    return st.lists(one, min_size=env.n_robots, max_size=env.n_robots).map(
        lambda v: np.asarray(v, np.float32)
    )


def moves(env):
    v = float(env.params.v_max)
    one = st.one_of(st.sampled_from([0.0, v]), st.floats(-v, v))
    return st.lists(one, min_size=env.n_robots, max_size=env.n_robots).map(
        lambda v: np.asarray(v, np.float32)
    )


def etas(env):
    n, y = env.n_robots, env.n_guards
    row = st.lists(st.floats(0.01, 1.0), min_size=y, max_size=y).map(lambda r: np.asarray(r))
    return st.lists(row, min_size=n, max_size=n).map(
        lambda rows: (np.stack(rows) / np.stack(rows).sum(1, keepdims=True)).astype(np.float32)
    )


def _check_feasible_and_value(env, pos, x, y, value, eta=None, c=0.0):
    y = np.asarray(y)
    mask = np.asarray(env.guard_mask(_state(pos), jnp.asarray(x)))
    assert mask[np.arange(env.n_robots), y].all(), f"infeasible y* {y} at {pos}"
    own = float(_utility(env, _state(pos), jnp.asarray(x), jnp.asarray(y)))
    if eta is not None:
        own -= c * float(np.sum(2.0 * (1.0 - eta[np.arange(env.n_robots), y])))
    assert own == pytest.approx(float(value), rel=1e-5, abs=1e-4)


@SETTINGS
@given(positions(N3), moves(N3))
def test_matches_plain_loop_brute_force_without_penalty(pos, x):
    y, value = _solve_plain(N3, _state(pos), jnp.asarray(x))
    want = brute_force_loop(N3, pos.tolist(), x.tolist())
    assert float(value) == pytest.approx(want, rel=1e-5, abs=1e-4)
    _check_feasible_and_value(N3, pos, x, y, value)


@SETTINGS
@given(positions(N3), moves(N3), etas(N3), st.sampled_from([0.0, 0.5, 1.0, 5.0, 50.0]))
def test_matches_plain_loop_brute_force_with_penalty(pos, x, eta, c):
    y, value = _solve(N3, _state(pos), jnp.asarray(x), jnp.asarray(eta), c)
    want = brute_force_loop(N3, pos.tolist(), x.tolist(), eta.tolist(), c)
    assert float(value) == pytest.approx(want, rel=1e-5, abs=1e-4)
    _check_feasible_and_value(N3, pos, x, y, value, eta, c)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(positions(N5), moves(N5), etas(N5), st.sampled_from([0.0, 1.0, 10.0]))
def test_matches_full_enumeration_on_n5(pos, x, eta, c):
    s, xj = _state(pos), jnp.asarray(x)
    y, value = _solve(N5, s, xj, jnp.asarray(eta), c)
    want = float(brute_force_n5(N5, s, xj, jnp.asarray(eta), c))
    assert float(value) == pytest.approx(want, rel=1e-5, abs=1e-4)
    _check_feasible_and_value(N5, pos, x, y, value, eta, c)


def test_penalty_pulls_towards_eta():
    """With a large c the solver follows eta's most likely feasible guard."""
    env = make_route(n_robots=2, zones=[[0.0, 5.0, 10.0, 3.0], [4.0, 8.0, 12.0, 3.0]])
    s, x = _state([5.0, 20.0]), jnp.zeros(2)
    eta = jnp.asarray([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    y0, _ = _solve_plain(env, s, x)
    y_big, _ = _solve(env, s, x, eta, 100.0)
    assert int(y0[1]) == 0 and int(y0[0]) in (1, 2)
    assert y_big.tolist() == [2, 0]


def test_no_zone_no_guard():
    y, value = _solve_plain(N5, _state([0.0] * 5), jnp.ones(5))
    assert y.tolist() == [0] * 5 and float(value) == pytest.approx(-float(N5.params.delta))


def test_eta_without_c_equals_no_penalty():
    key = jax.random.PRNGKey(0)
    pos = jax.random.uniform(key, (5,), maxval=30.0)
    eta = jax.nn.softmax(jax.random.normal(key, (5, 5)))
    a = _solve_plain(N5, _state(pos), jnp.ones(5))
    b = _solve(N5, _state(pos), jnp.ones(5), eta, 0.0)
    assert float(a[1]) == pytest.approx(float(b[1]))


def test_vmapped_and_jitted_equal_single_calls():
    key = jax.random.PRNGKey(1)
    kp, kx, ke = jax.random.split(key, 3)
    batch = 6
    pos = jax.random.uniform(kp, (batch, 5), maxval=30.0)
    xs = jax.random.uniform(kx, (batch, 5), minval=-3.0, maxval=3.0)
    eta = jax.nn.softmax(jax.random.normal(ke, (batch, 5, 5)), axis=-1)
    states = RouteState(pos=pos, t=jnp.zeros(batch, jnp.int32))
    ys, values = jax.jit(
        jax.vmap(lambda s, x, e: solve_guards(N5, s, x, eta_probs=e, c=2.0, return_value=True))
    )(states, xs, eta)
    for b in range(batch):
        s = RouteState(pos=pos[b], t=jnp.int32(0))
        y, v = _solve(N5, s, xs[b], eta[b], 2.0)  # one state at a time
        assert float(v) == pytest.approx(float(values[b]), rel=1e-6, abs=1e-6)
        assert y.tolist() == ys[b].tolist()  # same ties, same order


def test_traced_c():
    pos = jnp.asarray([5.0, 9.0, 12.0, 16.0, 20.0])
    eta = jnp.full((5, 5), 0.2)
    f = jax.jit(lambda c: solve_guards(N5, _state(pos), jnp.zeros(5), eta, c, return_value=True))
    values = [float(f(c)[1]) for c in (0.0, 0.3, 3.0)]
    assert values[0] > values[1] > values[2]  # uniform eta: every guard pays 1.6 c
    for c, v in zip((0.0, 0.3, 3.0), values, strict=True):
        want = float(brute_force_n5(N5, _state(pos), jnp.zeros(5), eta, c))
        assert v == pytest.approx(want, rel=1e-5)


def test_too_large_is_a_clear_error():
    zones = [[0.0, 5.0, 10.0, 1.0]] * 6  # 7 options everywhere in [0, 10]
    env = make_route(n_robots=8, zones=zones)
    assert exact_combinations(env) == 7**8
    with pytest.raises(TooLargeError) as info:
        solve_guards(env, env.reset(jax.random.PRNGKey(0)), jnp.zeros(8))
    assert isinstance(info.value, BiclError) and "\n" not in str(info.value)
