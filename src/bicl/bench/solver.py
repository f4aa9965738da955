"""Lower-level solver throughput: exact ``solve_guards`` vs plain enumeration of all guards.

The reference is the straightforward exact method: evaluate ``U`` on every one of the
``Y^n = (m+1)^n`` joint guard assignments (infeasible ones excluded) and take the best, jitted
and vmapped like the solver. Both solve the same batch of states; their optimal values are
compared so that a speed-up can never come from a wrong answer.
"""

from __future__ import annotations

import functools
import itertools
import time

import jax
import jax.numpy as jnp
import numpy as np

from bicl.analysis.reference import random_moves
from bicl.errors import BiclError, TooLargeError
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.protocol import Environment, naive_options, step

#: largest ``Y^n`` the plain-enumeration reference is run on
MAX_ENUMERATION = 1 << 16


@functools.cache
def _all_joint_guards(n_guards: int, n: int) -> np.ndarray:
    return np.asarray(list(itertools.product(range(n_guards), repeat=n)), np.int32).reshape(-1, n)


def enumerate_guards(env: Environment, state, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(y*, value)`` by evaluating ``U`` on all ``Y^n`` joint guards (the plain reference)."""
    n, n_guards = env.n_robots, env.n_guards
    if n_guards**n > MAX_ENUMERATION:
        raise TooLargeError(f"plain enumeration of {n_guards}^{n} joint guards is too large")
    ys = jnp.asarray(_all_joint_guards(n_guards, n))
    mask = env.guard_mask(state, x)  # [n, Y]
    feasible = jnp.all(mask[jnp.arange(n)[None, :], ys], axis=1)
    value = jax.vmap(lambda y: env.utility(state, x, y))(ys)
    value = jnp.where(feasible, value, -jnp.inf)
    best = jnp.argmax(value)
    return ys[best], value[best]


def sample_states(env: Environment, key: jax.Array, batch: int):
    """A batch of states visited by rollouts, and random moves ``x`` for them.

    Each rollout runs a random number of steps from ``reset``; when the task defines a naive
    team, half of the batch follows a random naive variant (which traverses the task) and the
    rest moves uniformly at random, so the states cover the whole task.
    """
    try:
        n_options = naive_options(env)
    except NotImplementedError:
        n_options = 0

    def one(k):
        k_reset, k_len, k_opt, k_mode, k_run, k_x = jax.random.split(k, 6)
        length = jax.random.randint(k_len, (), 0, env.max_steps)
        option = jax.random.randint(k_opt, (), 0, max(n_options, 1))
        use_naive = jax.random.bernoulli(k_mode) & (n_options > 0)

        def body(t, carry):
            state, kk = carry
            kk, km = jax.random.split(kk)
            x = random_moves(env, state, km)
            if n_options:
                x = jnp.where(use_naive, env.naive_moves(state, option).astype(x.dtype), x)
            nxt = step(env, state, x, jnp.zeros((env.n_robots,), jnp.int32)).next_state
            keep = (t < length) & ~env.done(state)
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, b, a), state, nxt)
            return state, kk

        state, _ = jax.lax.fori_loop(0, env.max_steps, body, (env.reset(k_reset), k_run))
        return state, random_moves(env, state, k_x)

    return jax.jit(jax.vmap(one))(jax.random.split(key, batch))


def _rate(fn, args, batch: int, reps: int) -> tuple[float, float, jax.Array]:
    """``(solves per wall second, solves per CPU second, last output)``, medians over reps."""
    out = fn(*args)  # warm-up: compile
    jax.block_until_ready(out)
    wall, cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args)
        jax.block_until_ready(out)
        wall.append(time.perf_counter() - t0)
        cpu.append(max(time.process_time() - c0, 1e-9))
    return batch / float(np.median(wall)), batch / float(np.median(cpu)), out


def bench_solver(
    env: Environment, batch: int = 1024, reps: int = 10, seed: int = 0, reference: bool = True
) -> dict[str, float]:
    """Solves/s of exact ``solve_guards`` (and of the plain enumeration), one batch of states.

    Also reports ``max_abs_value_diff`` between the two optimal values (0 up to rounding) and
    rates per CPU-second of this process (``*_per_cpu_s``), meaningful on a shared machine.
    """
    if batch < 1 or reps < 1:
        raise BiclError("bench solver: --batch and --reps must be >= 1")
    states, xs = sample_states(env, jax.random.PRNGKey(seed), batch)
    exact = jax.jit(jax.vmap(lambda s, x: solve_guards(env, s, x, return_value=True)))
    rate, cpu_rate, (_, value) = _rate(exact, (states, xs), batch, reps)
    out: dict[str, float] = {"solves_per_s": rate, "solves_per_cpu_s": cpu_rate, "batch": batch}
    if reference:
        plain = jax.jit(jax.vmap(lambda s, x: enumerate_guards(env, s, x)))
        ref_rate, ref_cpu, (_, ref_value) = _rate(plain, (states, xs), batch, max(1, reps // 2))
        out["reference_solves_per_s"] = ref_rate
        out["ratio"] = rate / ref_rate
        out["reference_solves_per_cpu_s"] = ref_cpu
        out["max_abs_value_diff"] = float(jnp.max(jnp.abs(value - ref_value)))
    return out
