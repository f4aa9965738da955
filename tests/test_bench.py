"""Benchmarks: the NumPy reference env agrees with the protocol env; small timed runs work."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bicl
from bicl.analysis.throughput import (
    _random_actions,
    _random_inputs,
    bench_env,
    make_reference,
)
from bicl.bench.solver import bench_solver, enumerate_guards, sample_states
from bicl.cli import main
from bicl.errors import BiclError
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.graph.reference import NumpyGraphEnv
from bicl.tasks.protocol import step
from bicl.tasks.route.reference import NumpyRouteEnv


@pytest.mark.parametrize(
    "name,extra",
    [("route/N4_M4", {}), ("route/N5_M4*", {}), ("route/N4_M4", {"zone_features": False})],
)
def test_numpy_reference_env_matches_protocol_env(name, extra):
    env = bicl.make(name, start_spread=2.0, **extra)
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


@pytest.mark.parametrize("name", ["graph/dense_3_5/0", "graph/sparse_5_10/3"])
def test_numpy_graph_reference_matches_protocol_env(name):
    """The Gymnasium-style graph reference (built from the JSON description, loops over robots)
    gives ``bicl.step``'s reward, next nodes, observation and end flags on the same actions."""
    env = bicl.make(name)
    ref = NumpyGraphEnv(env, seed=0)
    ref.reset()
    state = env.reset(jax.random.PRNGKey(0))
    one = jax.jit(lambda s, x, y: bicl.step(env, s, x, y))
    masks = jax.jit(lambda s, x: (env.move_mask(s), env.guard_mask(s, x)))
    unguarded = jax.jit(lambda s, x: env.utility(s, x, jnp.zeros(env.n_robots, jnp.int32)))
    next_hop = np.asarray(env.params.next_hop)
    rng = np.random.default_rng(0)
    ended = covered = 0
    for _ in range(60):
        x, y = ref.random_action(rng)
        mm, gm = masks(state, jnp.asarray(x, jnp.int32))
        assert all(mm[i, x[i]] and gm[i, y[i]] for i in range(env.n_robots))  # valid actions
        for i in range(env.n_robots):
            if rng.random() < 0.6:  # mostly toward the goal, so episodes also end by arrival
                x[i] = int(next_hop[ref.nodes[i]])
                y[i] = int(rng.choice(ref.guards_from[x[i]]))
            elif rng.random() < 0.1:  # invalid inputs: staying / no guard on both sides
                x[i], y[i] = int(rng.integers(env.n_nodes)), int(rng.integers(env.n_guards))
        xj, yj = jnp.asarray(x, jnp.int32), jnp.asarray(y, jnp.int32)
        obs, reward, terminated, truncated, _ = ref.step((x, y))
        out = one(state, xj, yj)
        assert reward == pytest.approx(float(out.reward), rel=1e-5, abs=1e-4)
        assert (terminated, truncated) == (bool(out.terminated), bool(out.truncated))
        assert ref.nodes == np.asarray(out.next_state.node).tolist()
        np.testing.assert_array_equal(obs, env.observe(out.next_state))
        covered += float(out.utility) > float(unguarded(state, xj)) + 1e-6
        state = out.next_state
        if terminated or truncated:
            ended += terminated
            ref.reset()
            state = env.reset(jax.random.PRNGKey(0))
    assert ended >= 2 and covered >= 3  # goal bonus and guard discounts were both exercised


def test_jax_graph_sampler_is_uniform_over_masks():
    """The benchmark's JAX-side actions: valid under ``move_mask`` / ``guard_mask`` and uniform
    over them, the distribution of the reference's ``random_action``."""
    env = bicl.make("graph/dense_3_5/0")
    batch = 4096
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    draw = _random_inputs(env, jax.random.PRNGKey(1), 1, batch)[0]
    x, y = jax.jit(lambda s, d: _random_actions(env, s, d, batch))(states, draw)
    mm = np.asarray(jax.vmap(env.move_mask)(states))
    gm = np.asarray(jax.vmap(env.guard_mask)(states, x))
    assert np.take_along_axis(mm, np.asarray(x)[..., None], axis=2).all()
    assert np.take_along_axis(gm, np.asarray(y)[..., None], axis=2).all()
    ref = NumpyGraphEnv(env)
    options = ref.moves_from[ref.start]
    counts = np.bincount(np.asarray(x).ravel(), minlength=env.n_nodes)[options]
    expected = batch * env.n_robots / len(options)
    assert np.all(np.abs(counts - expected) < 0.1 * expected)
    first = np.asarray(x)[:, 0] == options[0]  # guards of robot 0 after its first option
    counts = np.bincount(np.asarray(y)[first, 0], minlength=env.n_guards)
    feasible = ref.guards_from[options[0]]
    assert counts.sum() == counts[feasible].sum()
    expected = first.sum() / len(feasible)
    assert np.all(np.abs(counts[feasible] - expected) < 0.2 * expected)


def test_bench_env_graph_cli_json(capsys):
    argv = ["bench", "env", "--env", "graph/dense_3_5/0", "--json"]
    assert main([*argv, "--batch", "64", "--steps", "20", "--reps", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    r = json.loads(lines[0])
    assert r["jax_steps_per_s"] > 0 and r["reference_steps_per_s"] > 0
    assert r["ratio"] == pytest.approx(r["jax_steps_per_s"] / r["reference_steps_per_s"])


def test_bench_env_reference_is_the_tasks_capability():
    """``make_reference`` asks the task (its ``reference_env`` method) or, for a built-in task,
    its class: the route and graph tasks give theirs, a task without one (the corridor example)
    is refused."""
    import pathlib

    assert type(make_reference(bicl.make("route/N3_M3"), seed=1)) is NumpyRouteEnv
    assert type(make_reference(bicl.make("graph/dense_3_5/0"))) is NumpyGraphEnv
    corridor = pathlib.Path(__file__).resolve().parents[1] / "examples" / "shield_corridor.py"
    env = bicl.make(f"{corridor}:make_corridor")
    assert not hasattr(env, "reference_env")
    with pytest.raises(BiclError, match="no Python/NumPy reference"):
        make_reference(env)
    with pytest.raises(BiclError, match="no Python/NumPy reference"):
        make_reference(object())  # not an environment at all


def test_train_bench_drivers_do_the_same_work():
    """The per-step reference and the compiled iteration run identical episodes: from one
    state and key they end on the same learner parameters and buffer."""
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL
    from bicl.bench.train import drive_compiled, drive_per_step

    env = bicl.make("route/N3_M3")
    algo = BiCL(env, TrainConfig(episodes=16, eval_every=16, warmup=64, batch_size=32))
    hp = HParams(c=10.0)
    state = algo.init(jax.random.PRNGKey(0), hp)
    loop = algo._loop(hp)
    a, _, _ = drive_per_step(loop, state, jax.random.PRNGKey(1), 2)
    b, _ = drive_compiled(loop, state, jax.random.PRNGKey(1), 2)
    assert int(a.episode) == int(b.episode) == 16
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)


def test_step_flops_count_the_late_schedule_once_it_has_begun():
    """Past ``late_from_episode`` a lock-step step makes ``late_updates_per_step`` updates, and
    the bench's FLOPs per step count them; before it, the run's own rate."""
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL, BiCLConfig
    from bicl.bench.train import step_flops
    from bicl.learners.ddpg import DDPGConfig

    env = bicl.make("route/N3_M3")
    train = TrainConfig(episodes=16, eval_every=16, warmup=64, batch_size=32)
    late = DDPGConfig(updates_per_step=2, late_updates_per_step=5, late_from_episode=8)
    algo = BiCL(env, train, BiCLConfig(ddpg=late))
    hp = HParams(c=10.0)
    state = algo.init(jax.random.PRNGKey(0), hp)
    loop, key = algo._loop(hp), jax.random.PRNGKey(1)
    before = step_flops(loop, state, key)
    after = step_flops(loop, state.replace(episode=state.episode + 8), key)
    assert (before["updates"], after["updates"]) == (2, 5)
    assert before["update"] > 0 and before["update"] == after["update"]
    assert before["per_step"] == before["act"] + 2 * before["update"]
    assert after["per_step"] - before["per_step"] == 3 * before["update"]


def test_program_flops_is_the_closed_form_of_a_matmul_and_counts_a_loop_body_once():
    """What ``fraction_of_peak`` rests on: cost analysis of a straight-line matmul is 2 m k n,
    and of a scan of 4 such matmuls only one (why the bench counts straight-line programs)."""
    import jax.numpy as jnp

    from bicl.bench.train import program_flops

    a, w = jnp.ones((128, 64)), jnp.ones((64, 32))
    assert program_flops(lambda x, y: x @ y, a, w) == 2 * 128 * 64 * 32

    def looped(x, y):
        return jax.lax.scan(lambda c, _: (c, c @ y), x, None, length=4)[1]

    # one matmul plus the loop counter's few scalar ops, not four matmuls
    assert 2 * 128 * 64 * 32 <= program_flops(looped, a, w) < 2 * 128 * 64 * 32 + 64


def test_bench_sweep_refuses_bad_input(capsys):
    from bicl.cli import main

    assert main(["bench", "sweep", "--episodes", "150"]) == 2
    assert "multiple of 200" in capsys.readouterr().err
    assert main(["bench", "sweep", "--c", "-1"]) == 2
