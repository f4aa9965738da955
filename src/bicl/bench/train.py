"""``bicl bench train``: episodes/s of Bi-CL training, compiled end to end, against the same
algorithm driven one step at a time from Python (the structure of EPyMARL-style loops: a jitted
step function called from a Python loop over steps and episodes).

Both sides run the identical learner code (``OffPolicyLoop``); only the loop driver differs.
"""

from __future__ import annotations

import time
from typing import Any

import jax
import jax.numpy as jnp

from bicl.algos.base import HParams, TrainConfig
from bicl.algos.bicl import BiCL
from bicl.rl.offpolicy import OffPolicyLoop
from bicl.rl.trainer import init_runs, make_chunk, stack_hparams
from bicl.tasks.protocol import Environment


def bench_train(
    env: Environment,
    episodes: int = 6000,
    c: float = 10.0,
    eval_every: int = 200,
    reference_episodes: int = 64,
    seed: int = 0,
) -> dict:
    """Time ``episodes`` of compiled Bi-CL training (one run, evaluation every ``eval_every``),
    then, from its final state, ``reference_episodes`` of the Python-driven loop and the same
    episodes (same keys) as one compiled program per iteration; ``ratio`` compares the last
    two, which do identical work."""
    hp = HParams(c=c)
    algo, runs, compile_s, run_s, metrics = timed_training(env, [hp], episodes, eval_every, seed)
    train = algo.train
    done = int(metrics["episode"][0])

    loop = algo._loop(hp)
    state = jax.tree.map(lambda a: a[0], runs.algo)
    key = jax.random.PRNGKey(seed + 1)
    iterations = max(reference_episodes // train.n_envs, 1)
    _, ref_s, steps = drive_per_step(loop, state, key, iterations)
    # like for like: the same iterations (same state, same keys, so the same episodes) as one
    # compiled program per iteration; the training rate above averages over the whole run,
    # whose early episodes are longer
    _, same_s = drive_compiled(loop, state, key, iterations)
    ref_done = iterations * train.n_envs
    flops = step_flops(loop, state, key)
    achieved = steps * flops["per_step"] / same_s
    peak = matmul_rate()

    eps = done / run_s
    ref_eps = ref_done / ref_s
    same_eps = ref_done / same_s
    return {
        "episodes": done,
        "compile_s": compile_s,
        "train_s": run_s,
        "wall_s": compile_s + run_s,
        "episodes_per_s": eps,
        "reference_episodes": ref_done,
        "reference_episodes_per_s": ref_eps,
        "compiled_same_episodes_per_s": same_eps,
        "ratio": same_eps / ref_eps,
        "final_t_reward": float(metrics["t_reward"][0]),
        # FLOPs (XLA cost analysis of straight-line programs, so no loop is counted once)
        "update_flops": flops["update"],
        "act_flops": flops["act"],
        "updates_per_step": flops["updates"],
        "steps": steps,
        "achieved_flops_per_s": achieved,
        "matmul_flops_per_s": peak,
        "fraction_of_peak": achieved / peak,
    }


def program_flops(fn, *args) -> float:
    """FLOPs of ``jit(fn)(*args)`` by XLA's cost analysis. It counts a loop body once, so
    callers hand it straight-line programs."""
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return float(cost.get("flops", 0.0))


def step_flops(loop: OffPolicyLoop, state, key) -> dict:
    """FLOPs of one lock-step step of ``loop`` at ``state`` (past warm-up): ``act`` for every env
    plus its learner updates (``updates_per_step``, and the late schedule's extra ones once
    ``state`` is past ``late_from_episode``), each phase of the update cycle counted once and
    averaged. The env step and the replay add (element-wise, well under 1%) are left out."""
    env, cfg = loop.env, loop.config
    n = cfg.n_envs
    storage = state.buffer
    lean = state.replace(buffer=None)
    batch = loop.buffer.sample(storage, key).experience
    period = cfg.update_period if cfg.updates_per_step % cfg.update_period == 0 else 1
    phases = list(range(period)) if period > 1 else [None]
    per_update = sum(
        program_flops(lambda st, b, k, ph=ph: loop.learn(st, b, k, ph), lean, batch, key)
        + program_flops(lambda s, k: loop.buffer.sample(s, k).experience, storage, key)
        for ph in phases
    ) / len(phases)
    states = jax.vmap(env.reset)(jax.random.split(key, n))
    act = program_flops(
        lambda st, es, k: jax.vmap(lambda e, kk: loop.act(st, e, kk))(es, jax.random.split(k, n)),
        state,
        states,
        key,
    )
    updates = cfg.updates_per_step
    if cfg.late_extra and int(state.episode) >= cfg.late_from_episode:
        updates += cfg.late_extra
    return {
        "update": per_update,
        "act": act,
        "updates": updates,
        "per_step": act + updates * per_update,
    }


def matmul_rate(size: int = 1024, reps: int = 10) -> float:
    """FLOP/s of a float32 ``size``-cubed matmul in this process (the machine's practical peak
    for dense work; median of ``reps``)."""
    import numpy as np

    a = jax.random.normal(jax.random.PRNGKey(0), (size, size), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(a))
        times.append(time.perf_counter() - t)
    return 2.0 * size**3 / float(np.median(times))


def timed_training(
    env: Environment,
    hps: list[HParams],
    episodes: int,
    eval_every: int,
    seed: int = 0,
    envs: Any = None,
    repeat_keys: int = 1,
    **train_fields: Any,
):
    """Bi-CL with default settings (or the ``TrainConfig`` fields ``train_fields``) on ``env``,
    one run per entry of ``hps``, trained for ``episodes`` by the trainer's chunk program:
    ``(algo, runs, compile_s, train_s, metrics)`` with the compile time apart from the training
    time. ``envs`` (``trainer.stack_envs``): each run's own instance of ``env``'s task, ``env``
    then being one of them. ``repeat_keys = k``: the runs are ``k`` blocks that share their
    seeds (block ``j``'s run ``i`` has run ``i``'s key), like the instances of a group."""
    train = TrainConfig(episodes=episodes, eval_every=eval_every, **train_fields)
    algo = BiCL(env, train)
    stacked = stack_hparams(hps)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(hps) // repeat_keys)
    runs = init_runs(algo, jnp.concatenate([keys] * repeat_keys), stacked, envs)
    t0 = time.perf_counter()
    chunk = make_chunk(algo, eval_every // algo.train.n_envs)
    compiled = chunk.lower(runs, stacked).compile()
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    for _ in range(episodes // eval_every):
        runs, metrics = compiled(runs, stacked)
    jax.block_until_ready(metrics)
    return algo, runs, compile_s, time.perf_counter() - t1, metrics


def drive_per_step(loop: OffPolicyLoop, state, key, iterations: int):
    """``iterations`` of ``loop`` driven from Python, one jitted call per lock-step env step
    (the reference); returns the final state, the seconds taken after a warm-up and the
    number of lock-step steps."""
    body, cond = jax.jit(loop.body), jax.jit(loop.cond)
    init, finish = jax.jit(loop.init), jax.jit(loop.finish)
    jax.block_until_ready(body(init(state, key)))  # compile
    t0 = time.perf_counter()
    steps = 0
    for _ in range(iterations):
        key, k = jax.random.split(key)
        carry = init(state, k)
        while bool(cond(carry)):
            carry = body(carry)
            steps += 1
        state, _ = finish(carry)
    jax.block_until_ready(state)
    return state, time.perf_counter() - t0, steps


def drive_compiled(loop: OffPolicyLoop, state, key, iterations: int):
    """The same iterations as :func:`drive_per_step`, one compiled program per iteration."""
    iterate = jax.jit(loop.__call__).lower(state, key).compile()
    t0 = time.perf_counter()
    for _ in range(iterations):
        key, k = jax.random.split(key)
        state, _ = iterate(state, k)
    jax.block_until_ready(state)
    return state, time.perf_counter() - t0
