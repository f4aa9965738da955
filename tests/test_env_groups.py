"""Instances of one task as data: padded graphs keep their dynamics, and a group of graphs
trained in one program gives each run what it gets trained alone on its (padded) graph."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bicl
from bicl.algos.base import HParams, TrainConfig
from bicl.algos.bicl import BiCL
from bicl.errors import BiclError
from bicl.solvers.lower_level import solve_guards
from bicl.training.trainer import init_runs, make_chunk, stack_envs, stack_hparams

SMALL = TrainConfig(
    episodes=8,
    n_envs=2,
    eval_every=4,
    eval_episodes=2,
    batch_size=16,
    buffer_size=256,
    warmup=16,
    updates_per_step=1,
)


def _group():
    return [bicl.make("graph/sparse_3_5/0"), bicl.make("graph/dense_3_5/0")]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(0, 6))
def test_padded_graph_has_the_same_dynamics_and_rewards(seed, steps):
    """The sparse graph padded to the dense one's 7 edges: from states reached by random valid
    moves, the same transition, the same utility for every original guard choice, the same
    guard mask on the original guards (the padded ones never feasible), the same exact lower
    level and the same observation."""
    env, big = _group()
    padded = env.padded_to([env, big])
    assert padded.n_edges == big.n_edges > env.n_edges
    rng = np.random.default_rng(seed)
    s = env.reset(jax.random.PRNGKey(0))
    for _ in range(steps + 1):
        mask = np.asarray(env.move_mask(s))
        x = jnp.asarray([rng.choice(np.flatnonzero(m)) for m in mask], jnp.int32)
        y = jnp.asarray(rng.integers(0, env.n_guards, env.n_robots), jnp.int32)
        gm, gp = np.asarray(env.guard_mask(s, x)), np.asarray(padded.guard_mask(s, x))
        np.testing.assert_array_equal(gp[:, : env.n_guards], gm)
        assert not gp[:, env.n_guards :].any()
        assert float(padded.utility(s, x, y)) == float(env.utility(s, x, y))
        np.testing.assert_array_equal(padded.observe(s), env.observe(s))
        probs = jnp.full((env.n_robots, env.n_guards), 1.0 / env.n_guards)
        probs_p = jnp.pad(probs, ((0, 0), (0, padded.n_guards - env.n_guards)))
        y_star = solve_guards(env, s, x, probs, 0.0)
        np.testing.assert_array_equal(solve_guards(padded, s, x, probs_p, 0.0), y_star)
        nxt, nxt_p = env.transition(s, x), padded.transition(s, x)
        np.testing.assert_array_equal(nxt.node, nxt_p.node)
        s = nxt


def test_group_program_equals_each_graph_alone():
    """Two graphs x two seeds in one program (the graphs as data): every run ends with the
    parameters and metrics of the same seed trained alone on its padded graph."""
    group = _group()
    stacked = stack_envs([group[0], group[0], group[1], group[1]])
    padded = [e.padded_to(group) for e in group]
    algo = BiCL(padded[1], SMALL)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    keys4 = jnp.concatenate([keys, keys])
    hps = stack_hparams([HParams(c=1.0)] * 4)
    chunk = make_chunk(algo, SMALL.eval_every // SMALL.n_envs)
    runs = init_runs(algo, keys4, hps, stacked)
    for _ in range(2):
        runs, metrics = chunk(runs, hps)
    for g, env in enumerate(padded):
        alone = BiCL(env, SMALL)
        hp2 = stack_hparams([HParams(c=1.0)] * 2)
        r = init_runs(alone, keys, hp2)
        chunk_alone = make_chunk(alone, SMALL.eval_every // SMALL.n_envs)
        for _ in range(2):
            r, m = chunk_alone(r, hp2)
        got = jax.tree.map(lambda a, g=g: a[2 * g : 2 * g + 2], runs.algo)
        for a, b in zip(jax.tree.leaves(got.eta), jax.tree.leaves(r.algo.eta), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(
            np.asarray(metrics["t_reward"][2 * g : 2 * g + 2]), np.asarray(m["t_reward"]), 1e-5
        )


def test_the_group_runs_differ_by_graph():
    """The run's own graph is what it trains on: the same seed on two graphs of the group
    reaches different returns (the two graphs' optima differ)."""
    group = _group()
    algo = BiCL(group[0].padded_to(group), SMALL)
    stacked = stack_envs(group)
    keys = jnp.stack([jax.random.PRNGKey(0)] * 2)
    hps = stack_hparams([HParams()] * 2)
    runs = init_runs(algo, keys, hps, stacked)
    _, metrics = make_chunk(algo, 1)(runs, hps)
    assert float(metrics["train_return"][0]) != float(metrics["train_return"][1])


def test_instances_that_cannot_share_a_program():
    with pytest.raises(BiclError, match="static description"):
        stack_envs([bicl.make("graph/dense_3_5/0"), bicl.make("graph/dense_3_10/0")])
    with pytest.raises(BiclError, match="static description"):
        stack_envs([bicl.make("route/N3_M3"), bicl.make("route/N4_M4")])


def test_bench_group_trains_the_same_runs_both_ways():
    """``bench group``'s two sides train the same runs: the frozen dense_3_5 graphs share their
    edge count, so padding only raises the guard bound and the returns agree."""
    from bicl.bench.group import bench_group

    r = bench_group("dense_3_5", graphs=2, seeds=1, episodes=16, eval_every=8)
    assert r["graphs"] == 2 and r["group_s"] > 0 and r["separate_s"] > 0
    assert r["group_ratio"] == pytest.approx(r["group_s"] / r["separate_s"])
    assert r["group_t_reward_mean"] == pytest.approx(r["separate_t_reward_mean"], abs=1e-4)


@pytest.mark.parametrize(
    "argv",
    [
        ["--env", "route/N3_M3"],
        ["--graphs", "16"],
        ["--episodes", "100"],
    ],
)
def test_bench_group_refuses_bad_input(argv, capsys):
    from bicl.cli import main

    assert main(["bench", "group", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err
