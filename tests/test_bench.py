"""Benchmarks: the NumPy reference env agrees with the protocol env; small timed runs work."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bicl
from bicl.bench.env import NumpyRouteEnv, bench_env
from bicl.bench.solver import bench_solver, enumerate_guards, sample_states
from bicl.envs.protocol import step
from bicl.errors import BiclError
from bicl.solvers.lower_level import solve_guards


@pytest.mark.parametrize("name", ["route/N4_M4", "route/N5_M4*"])
def test_numpy_reference_env_matches_protocol_env(name):
    env = bicl.make(name, start_spread=2.0)
    ref = NumpyRouteEnv(env, seed=0)
    ref.reset()
    state = env.reset(jax.random.PRNGKey(0)).replace(pos=jnp.asarray(ref.pos, jnp.float32))
    one = jax.jit(lambda s, x, y: step(env, s, x, y))
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(300):
        # biased forward so episodes also end by arrival, not only by truncation
        v = rng.uniform(-1.0, 3.5, env.n_robots).astype(np.float32)
        g = rng.integers(0, env.n_guards, env.n_robots)
        obs, reward, terminated, truncated, _ = ref.step((v.tolist(), g.tolist()))
        out = one(state, jnp.asarray(v), jnp.asarray(g, jnp.int32))
        assert reward == pytest.approx(float(out.reward), rel=1e-4, abs=1e-3)
        assert (terminated, truncated) == (bool(out.terminated), bool(out.truncated))
        np.testing.assert_allclose(ref.pos, out.next_state.pos, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(obs, env.observe(out.next_state), rtol=1e-5, atol=1e-5)
        state = out.next_state
        if terminated or truncated:
            ended += 1
            ref.reset()
            state = state.replace(pos=jnp.asarray(ref.pos, jnp.float32), t=jnp.int32(0))
    assert ended >= 3


def test_plain_enumeration_agrees_with_exact_solver():
    env = bicl.make("route/N4_M4")
    states, xs = sample_states(env, jax.random.PRNGKey(0), 64)
    pos = np.asarray(states.pos)
    assert pos.max() > 20.0 and pos.min() == 0.0  # samples cover the route
    _, v_enum = jax.jit(jax.vmap(lambda s, x: enumerate_guards(env, s, x)))(states, xs)
    exact = jax.jit(jax.vmap(lambda s, x: solve_guards(env, s, x, return_value=True)))
    _, v_exact = exact(states, xs)
    np.testing.assert_allclose(v_enum, v_exact, rtol=1e-5, atol=1e-4)


def test_bench_env_small_run():
    env = bicl.make("route/N3_M3")
    r = bench_env(env, batch=32, steps=20, reps=2, ref_time=0.05)
    assert r["jax_steps_per_s"] > 0 and r["reference_steps_per_s"] > 0
    assert r["ratio"] == pytest.approx(r["jax_steps_per_s"] / r["reference_steps_per_s"])
    assert r["cpu_ratio"] == pytest.approx(
        r["jax_steps_per_cpu_s"] / r["reference_steps_per_cpu_s"]
    )
    with pytest.raises(BiclError):
        bench_env(env, batch=0)


def test_bench_solver_small_run():
    r = bench_solver(bicl.make("route/N3_M3"), batch=32, reps=2)
    assert r["solves_per_s"] > 0 and r["reference_solves_per_s"] > 0
    assert r["max_abs_value_diff"] < 1e-3


def test_bench_env_refuses_non_route():
    name = next(n for n in bicl.list_envs() if n.startswith("graph/"))
    with pytest.raises(BiclError, match="route"):
        bench_env(bicl.make(name))
