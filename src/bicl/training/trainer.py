"""The pure, vmapped trainer: ``make_train(algo, ...) -> train(keys, hps)`` in PureJaxRL style,
and the chunked form the CLI drives (same compiled program, called once per evaluation
interval, so it can show progress, checkpoint and resume bit-identically).

A *run* is one (seed, hyper-parameters) pair; all runs of a sweep share one compiled program,
vmapped over a leading run axis.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from bicl.algos.base import Algorithm, HParams
from bicl.evaluation import evaluate


@struct.dataclass
class RunState:
    """Everything one run needs to continue: the learner state and its PRNG key."""

    algo: Any
    key: jax.Array


def init_runs(algo: Algorithm, keys: jax.Array, hps: HParams) -> RunState:
    """Initial states of every run (``keys`` [R, 2], ``hps`` leaves [R])."""

    def one(key, hp):
        k_init, k_run = jax.random.split(key)
        return RunState(algo=algo.init(k_init, hp), key=k_run)

    return jax.vmap(one)(keys, hps)


def evaluate_run(algo: Algorithm, st: RunState, hp: HParams, key: jax.Array) -> dict:
    """RL-Reward (optimiser guards), T-Reward (decentralised), R-Gap at the current state."""
    k_t, k_rl = jax.random.split(key)
    n = algo.train.eval_episodes
    t_reward = evaluate(algo.env, algo.decentralised_policy(st.algo), k_t, n)
    if algo.uses_optimiser:
        rl_reward = evaluate(algo.env, algo.training_policy(st.algo, hp), k_rl, n)
    else:
        rl_reward = t_reward
    return {"rl_reward": rl_reward, "t_reward": t_reward, "r_gap": rl_reward - t_reward}


def make_chunk(algo: Algorithm, iterations: int):
    """A jitted ``chunk(runs, hps) -> (runs, metrics)``: ``iterations`` training iterations of
    every run followed by one evaluation; metrics are per run (leading axis R). Runs are vmapped
    in blocks of ``algo.train.run_batch`` (:func:`run_block`), the blocks mapped in sequence."""

    def one(st: RunState, hp: HParams):
        def body(s, _):
            key, k_it = jax.random.split(s.key)
            a, m = algo.iteration(s.algo, hp, k_it)
            return RunState(algo=a, key=key), m

        st, ms = jax.lax.scan(body, st, None, length=iterations)
        key, k_eval = jax.random.split(st.key)
        st = st.replace(key=key)
        metrics = {k: v.mean() for k, v in ms.items()} if iterations else {}
        metrics.update(evaluate_run(algo, st, hp, k_eval))
        metrics["episode"] = st.algo.episode
        return st, metrics

    def chunk(runs: RunState, hps: HParams):
        n_runs = jax.tree.leaves(hps)[0].shape[0]
        block = run_block(algo.train.run_batch, n_runs)
        if block == 1:  # one unbatched run after another (also for a single run)
            return jax.lax.map(lambda a: one(*a), (runs, hps))
        if block >= n_runs:
            return jax.vmap(one)(runs, hps)
        return jax.lax.map(lambda a: one(*a), (runs, hps), batch_size=block)

    return jax.jit(chunk)


def run_block(run_batch: int, n_runs: int) -> int:
    """How many runs one vmapped block holds (see ``TrainConfig.run_batch``)."""
    if run_batch == 0:
        run_batch = 1 if jax.default_backend() == "cpu" else -1
    return n_runs if run_batch < 0 else min(run_batch, n_runs)


def make_train(algo: Algorithm, eval_points: int, iterations_per_eval: int):
    """PureJaxRL-style whole-training function: ``train(keys, hps) -> (runs, metrics)`` runs
    ``eval_points`` chunks in one ``lax.scan`` (metrics stacked [eval_points, R])."""

    chunk = make_chunk(algo, iterations_per_eval)

    def train(keys: jax.Array, hps: HParams):
        runs = init_runs(algo, keys, hps)

        def body(r, _):
            return chunk(r, hps)

        return jax.lax.scan(body, runs, None, length=eval_points)

    return jax.jit(train)


def stack_hparams(hps: list[HParams]) -> HParams:
    """Stack a list of HParams into one with leading run axis."""
    return jax.tree.map(lambda *v: jnp.asarray(v, jnp.float32), *hps)
