"""``bicl bench train``: episodes/s of Bi-CL training, compiled end to end, against the same
algorithm driven one step at a time from Python (the structure of EPyMARL-style loops: a jitted
step function called from a Python loop over steps and episodes).

Both sides run the identical learner code (``OffPolicyLoop``); only the loop driver differs.
"""

from __future__ import annotations

import time

import jax

from bicl.algos.base import HParams, TrainConfig
from bicl.algos.bicl import BiCL
from bicl.envs.protocol import Environment
from bicl.training.trainer import init_runs, make_chunk, stack_hparams


def bench_train(
    env: Environment,
    episodes: int = 6000,
    c: float = 10.0,
    eval_every: int = 200,
    reference_episodes: int = 64,
    seed: int = 0,
) -> dict:
    """Time ``episodes`` of compiled Bi-CL training (one run, evaluation every ``eval_every``)
    and ``reference_episodes`` of the Python-driven loop; report both rates and the ratio."""
    train = TrainConfig(episodes=episodes, eval_every=eval_every)
    algo = BiCL(env, train)
    hp = HParams(c=c)
    hps = stack_hparams([hp])
    runs = init_runs(algo, jax.random.split(jax.random.PRNGKey(seed), 1), hps)

    t0 = time.perf_counter()
    chunk = make_chunk(algo, eval_every // train.n_envs)
    compiled = chunk.lower(runs, hps).compile()
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    for _ in range(episodes // eval_every):
        runs, metrics = compiled(runs, hps)
    jax.block_until_ready(metrics)
    run_s = time.perf_counter() - t1
    done = int(metrics["episode"][0])

    # reference: the same loop body, one jitted call per lock-step env step
    loop = algo._loop(hp)
    body = jax.jit(loop.body)
    cond = jax.jit(loop.cond)
    init = jax.jit(loop.init)
    finish = jax.jit(loop.finish)
    state = jax.tree.map(lambda a: a[0], runs.algo)
    key = jax.random.PRNGKey(seed + 1)
    # warm up (compile) on one iteration, then time
    carry = init(state, key)
    carry = body(carry)
    jax.block_until_ready(carry)
    t2 = time.perf_counter()
    ref_done = 0
    while ref_done < reference_episodes:
        key, k = jax.random.split(key)
        carry = init(state, k)
        while bool(cond(carry)):
            carry = body(carry)
        state, _ = finish(carry)
        ref_done += train.n_envs
    jax.block_until_ready(state)
    ref_s = time.perf_counter() - t2

    eps = done / run_s
    ref_eps = ref_done / ref_s
    return {
        "episodes": done,
        "compile_s": compile_s,
        "train_s": run_s,
        "wall_s": compile_s + run_s,
        "episodes_per_s": eps,
        "reference_episodes": ref_done,
        "reference_episodes_per_s": ref_eps,
        "ratio": eps / ref_eps,
        "final_t_reward": float(metrics["t_reward"][0]),
    }
