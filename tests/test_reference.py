"""Reference teams (naive with greedy guards, uniformly random) over the protocol."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bicl
from bicl.analysis.reference import (
    greedy_guards,
    naive_team_return,
    naive_team_returns,
    random_guards,
    random_moves,
    reference,
)
from bicl.tasks.protocol import step
from bicl.tasks.route.env import RouteState, make_route

N3 = bicl.make("route/N3_M3")
_greedy = jax.jit(greedy_guards)
_utility = jax.jit(lambda env, s, x, y: env.utility(s, x, y))


def plain_greedy(env, state, x):
    """Robots in index order take the feasible guard that most increases U (ties: lowest)."""
    mask = np.asarray(env.guard_mask(state, x))
    y = np.zeros(env.n_robots, np.int32)
    for i in range(env.n_robots):
        best, best_u = 0, -np.inf
        for g in range(env.n_guards):
            if not mask[i, g]:
                continue
            trial = y.copy()
            trial[i] = g
            u = float(_utility(env, state, x, jnp.asarray(trial)))
            if u > best_u:
                best, best_u = g, u
        y[i] = best
    return y


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.floats(0.0, 30.0), min_size=3, max_size=3),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
def test_greedy_guards_match_plain_sequential_greedy(pos, x):
    state = RouteState(pos=jnp.asarray(pos, jnp.float32), t=jnp.int32(0))
    xj = jnp.asarray(x, jnp.float32)
    assert _greedy(N3, state, xj).tolist() == plain_greedy(N3, state, xj).tolist()


def test_naive_without_zones_is_full_speed():
    env = make_route(n_robots=3, zones=[], delta=1.0, goal_bonus=10.0, max_steps=60)
    ret, option = naive_team_return(env, jax.random.PRNGKey(0))
    assert option == env.n_naive_options - 1  # v_max: 10 steps at -1, then the bonus
    assert ret == pytest.approx(0.0, abs=1e-4)


def _plain_rollout(env, option):
    """One naive episode stepped one call at a time, stopping when the episode is over."""
    one = jax.jit(
        lambda s: step(
            env, s, env.naive_moves(s, option), greedy_guards(env, s, env.naive_moves(s, option))
        )
    )
    s, total = env.reset(jax.random.PRNGKey(0)), 0.0
    for _ in range(env.max_steps):
        out = one(s)
        total += float(out.reward)
        s = out.next_state
        if bool(out.terminated) or bool(out.truncated):
            break
    return total


def test_naive_returns_match_a_plain_rollout():
    returns = np.asarray(naive_team_returns(N3, jax.random.PRNGKey(0)))
    assert returns.shape == (N3.n_naive_options,)
    for option in (0, 9, 19, 29):
        assert returns[option] == pytest.approx(_plain_rollout(N3, option), rel=1e-5, abs=1e-4)
    best, option = naive_team_return(N3, jax.random.PRNGKey(0))
    assert option == int(np.argmax(returns)) and best == pytest.approx(float(returns.max()))


def test_guarding_helps_the_naive_team():
    """On the presets greedy guards beat the same constant speeds without guards."""
    env = bicl.make("route/N4_M4")
    ret, option = naive_team_return(env, jax.random.PRNGKey(0))

    def no_guard(option):
        run = jax.jit(lambda s: step(env, s, env.naive_moves(s, option), jnp.zeros(4, jnp.int32)))
        s, total = env.reset(jax.random.PRNGKey(0)), 0.0
        for _ in range(env.max_steps):
            out = run(s)
            total += float(out.reward)
            s = out.next_state
            if bool(out.terminated):
                break
        return total

    assert ret > no_guard(option) + 1.0


def test_random_policy_respects_spaces():
    key = jax.random.PRNGKey(3)
    state = RouteState(pos=jnp.asarray([5.0, 12.0, 30.0]), t=jnp.int32(0))
    keys = jax.random.split(key, 200)
    xs = jax.vmap(lambda k: random_moves(N3, state, k))(keys)
    assert float(xs.min()) >= -3.0 and float(xs.max()) <= 3.0 and float(xs.std()) > 1.0
    ys = np.asarray(jax.vmap(lambda k: random_guards(N3, state, xs[0], k))(keys))
    mask = np.asarray(N3.guard_mask(state, xs[0]))
    for i in range(3):
        assert set(np.unique(ys[:, i])) == set(np.flatnonzero(mask[i]))  # all feasible, all hit


def test_reference_keys_and_ordering():
    # the exact optimum (also in `reference`) is tested in test_optimum; skipped here for speed
    out = reference(N3, jax.random.PRNGKey(0), episodes=8, optimum=False)
    assert set(out) >= {"naive", "naive_option", "random"}
    assert out["naive"] > out["random"]  # the naive team is far better than chance
    again = reference(N3, jax.random.PRNGKey(0), episodes=8, optimum=False)
    assert out == again  # deterministic given the key


def test_reference_on_discrete_move_task():
    name = next(n for n in bicl.list_envs() if n.startswith("graph/"))
    env = bicl.make(name)
    out = reference(env, jax.random.PRNGKey(0), episodes=4, optimum=False)
    assert np.isfinite(out["naive"]) and np.isfinite(out["random"])
    assert 0 <= out["naive_option"] < env.n_naive_options
    state = env.reset(jax.random.PRNGKey(0))
    xs = jax.vmap(lambda k: random_moves(env, state, k))(
        jax.random.split(jax.random.PRNGKey(1), 50)
    )
    mask = np.asarray(env.move_mask(state))
    assert all(mask[i, int(m)] for row in np.asarray(xs) for i, m in enumerate(row))
