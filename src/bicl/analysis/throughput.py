"""Environment throughput: the batched, jitted protocol env vs a plain Python/NumPy Gymnasium env.

The JAX side goes through the protocol only (``bicl.step``, ``observe``, ``reset``, and
``move_mask`` / ``guard_mask`` for discrete moves): a ``lax.scan`` of steps with random actions,
vmapped over a batch of environments, auto-resetting finished episodes. The reference side is
what a Gymnasium user would write for the task: one environment object, Python loops over robots
(and adversaries or edges), stepped in a Python loop with ``reset()`` when an episode ends. The
reference is the task's optional capability ``NumpyReference`` (`docs/protocol.md`):
:class:`~bicl.tasks.route.reference.NumpyRouteEnv` for the route task,
:class:`~bicl.tasks.graph.reference.NumpyGraphEnv`
for the graph task. Both sides compute the reward, the next state and every
robot's local observation on each step, and sample actions from the same distribution:

* route (continuous moves): velocity uniform in ``[-v_max, v_max]``, guard uniform over all
  ``m + 1`` options (infeasible guards count as no guard on both sides);
* graph (discrete moves): move uniform over the valid ones (``move_mask``), then guard uniform
  over the feasible ones from the new node (``guard_mask``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bicl.errors import BiclError
from bicl.tasks.graph.env import GraphEnv, RelevantGuardsGraph
from bicl.tasks.graph.reference import NumpyGraphEnv
from bicl.tasks.protocol import (
    ContinuousMoves,
    Environment,
    NumpyReference,
    episode_over,
    step,
)
from bicl.tasks.registry import for_class
from bicl.tasks.route.env import RouteEnv
from bicl.tasks.route.reference import NumpyRouteEnv

#: the built-in tasks' references, by task class (their env modules do not import them); a
#: subclass gets its nearest base class's. None: the reference steps another task (the plain
#: graph task's guards differ from ``RelevantGuardsGraph``'s)
BUILTIN_REFERENCES = {RelevantGuardsGraph: None, GraphEnv: NumpyGraphEnv, RouteEnv: NumpyRouteEnv}


def reference_env(env: Environment, seed: int = 0) -> Any | None:
    """The plain Python/NumPy Gymnasium reference of ``env``'s task (its
    :class:`~bicl.tasks.protocol.NumpyReference` method, else a built-in task's), or None."""
    if isinstance(env, NumpyReference):
        return env.reference_env(seed=seed)
    _, ref = for_class(env, BUILTIN_REFERENCES)
    return None if ref is None else ref(env, seed=seed)


def make_reference(env: Environment, seed: int = 0) -> Any:
    """:func:`reference_env`, or a :class:`BiclError` when the task has none."""
    ref = reference_env(env, seed=seed) if isinstance(env, Environment) else None
    if ref is None:
        raise BiclError(
            f"bench env: no Python/NumPy reference for {type(env).__name__} (a task provides "
            "one with a reference_env method, docs/protocol.md; the route and graph tasks do)"
        )
    return ref


def _reference_loop(
    ref: Any, rng: np.random.Generator, min_time: float
) -> tuple[int, float, float]:
    """Step ``ref`` with its random actions for at least ``min_time`` seconds.

    Returns ``(steps, wall seconds, CPU seconds of this process)``.
    """
    steps, start, cpu = 0, time.perf_counter(), time.process_time()
    while True:
        for _ in range(100):
            _, _, terminated, truncated, _ = ref.step(ref.random_action(rng))
            if terminated or truncated:
                ref.reset()
        steps += 100
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            return steps, elapsed, time.process_time() - cpu


def _fast_path(env: Environment) -> bool:
    if isinstance(env.move_space, ContinuousMoves):
        return env.n_guards <= 256
    return env.move_space.n <= 1 << 16 and env.n_guards <= 1 << 16


def _pick(mask: jax.Array, bits: jax.Array) -> jax.Array:
    """Index of the ``k``-th True entry of each row of ``mask``, ``k = floor(u * count)`` with
    ``u = bits / 2**16`` (16-bit ``bits``): uniform over the True entries, within
    ``count / 2**16``. A cumulative sum instead of ``jax.random.categorical``, whose Gumbel
    noise over every option made sampling about 8x the cost of the graph step itself."""
    c = jnp.cumsum(mask, axis=-1, dtype=jnp.uint32)
    k = (bits * c[..., -1]) >> 16
    return jnp.argmax(c > k[..., None], axis=-1).astype(jnp.int32)


def _random_inputs(env: Environment, key: jax.Array, steps: int, batch: int) -> jax.Array:
    """Per-step randomness for the whole run, drawn at once (one scan input per step).

    Tasks get one 32-bit word per robot and step: continuous moves 24 bits for the velocity and
    8 for the guard, discrete moves 16 bits for the move and 16 for the guard. Drawing them in
    one call before the scan, instead of splitting keys on every step, keeps random-number
    generation from dominating the time of a step.
    """
    if _fast_path(env):
        return jax.random.bits(key, (steps, batch, env.n_robots), jnp.uint32)
    return jax.random.split(key, steps)


def _random_actions(env: Environment, states, draw: jax.Array, batch: int):
    """Random actions for a batch, distributed as the reference's ``random_action``.

    Continuous moves: uniform velocities, guards uniform over all ``Y`` options (infeasible ones
    act as none). Discrete moves: a move uniform over ``move_mask``, then a guard uniform over
    ``guard_mask`` at that move.
    """
    n, n_guards = env.n_robots, env.n_guards
    space = env.move_space
    if _fast_path(env) and not isinstance(space, ContinuousMoves):
        x = _pick(jax.vmap(env.move_mask)(states), draw & 0xFFFF)
        return x, _pick(jax.vmap(env.guard_mask)(states, x), draw >> 16)
    if _fast_path(env):  # continuous moves
        u = (draw >> 8).astype(jnp.float32) * (1.0 / (1 << 24))
        x = space.low + (space.high - space.low) * u
        y = (((draw & 0xFF) * n_guards) >> 8).astype(jnp.int32)
        return x, y
    kx, ky = jax.random.split(draw)
    if isinstance(space, ContinuousMoves):
        x = jax.random.uniform(kx, (batch, n), minval=space.low, maxval=space.high)
        return x, jax.random.randint(ky, (batch, n), 0, n_guards, jnp.int32)
    logits = jnp.where(jax.vmap(env.move_mask)(states), 0.0, -jnp.inf)
    x = jax.random.categorical(kx, logits, axis=-1).astype(jnp.int32)
    logits = jnp.where(jax.vmap(env.guard_mask)(states, x), 0.0, -jnp.inf)
    return x, jax.random.categorical(ky, logits, axis=-1).astype(jnp.int32)


def make_batched_runner(env: Environment, batch: int, steps: int):
    """Jitted ``(states, first, key) -> (states, checksum)``: ``steps`` steps of ``batch`` envs.

    A finished episode restarts from that environment's cached first state ``first`` (the
    auto-reset of Brax's ``AutoResetWrapper``), so no reset is computed on every step.
    """

    def one_step(state, first, x, y):
        out = step(env, state, x, y)
        over = episode_over(env, out.next_state)
        nxt = jax.tree_util.tree_map(lambda a, b: jnp.where(over, a, b), first, out.next_state)
        # the checksum keeps reward and observation live (XLA would drop unused work)
        return nxt, out.reward + jnp.sum(env.observe(out.next_state))

    def body(carry, draw):
        states, first = carry
        x, y = _random_actions(env, states, draw, batch)
        states, val = jax.vmap(one_step)(states, first, x, y)
        return (states, first), jnp.sum(val)

    @jax.jit
    def run(states, first, key):
        draws = _random_inputs(env, key, steps, batch)
        (states, _), vals = jax.lax.scan(body, (states, first), draws)
        return states, jnp.sum(vals)

    return run


def bench_env(
    env: Environment,
    batch: int = 1024,
    steps: int = 200,
    reps: int = 7,
    ref_time: float = 0.4,
    seed: int = 0,
) -> dict[str, float]:
    """Steps/s of the batched jitted env and of the NumPy reference, measured in one run.

    Repetitions alternate between the two sides (one jitted call of ``batch * steps`` steps,
    then ``ref_time`` seconds of the reference loop) so that load from other processes hits
    both alike; each rate is the median over ``reps``. Besides wall-clock rates (the headline
    numbers) we report rates per CPU-second of this process (``*_per_cpu_s``, ``cpu_ratio``),
    which stay meaningful on a machine shared with other work. Any task with a
    ``reference_env`` (:func:`make_reference`).
    """
    ref = make_reference(env, seed=seed)
    if batch < 1 or steps < 1 or reps < 1:
        raise BiclError("bench env: --batch, --steps and --reps must be >= 1")
    key = jax.random.PRNGKey(seed)
    first = jax.vmap(env.reset)(jax.random.split(key, batch))
    run = make_batched_runner(env, batch, steps)
    states, check = run(first, first, key)  # warm-up: compile
    jax.block_until_ready(check)
    ref.reset()
    rng = np.random.default_rng(seed + 1)
    _reference_loop(ref, rng, 0.05)  # warm-up
    jax_wall, jax_cpu, ref_wall, ref_cpu = [], [], [], []
    for r in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        states, check = run(states, first, jax.random.fold_in(key, r + 1))
        jax.block_until_ready((states, check))
        jax_wall.append(batch * steps / (time.perf_counter() - t0))
        jax_cpu.append(batch * steps / max(time.process_time() - c0, 1e-9))
        n_ref, wall, cpu = _reference_loop(ref, rng, ref_time)
        ref_wall.append(n_ref / wall)
        ref_cpu.append(n_ref / max(cpu, 1e-9))
    if not math.isfinite(float(check)):
        raise RuntimeError("non-finite checksum in the environment benchmark")
    med = lambda v: float(np.median(v))
    return {
        "jax_steps_per_s": med(jax_wall),
        "reference_steps_per_s": med(ref_wall),
        "ratio": med(jax_wall) / med(ref_wall),
        "jax_steps_per_cpu_s": med(jax_cpu),
        "reference_steps_per_cpu_s": med(ref_cpu),
        "cpu_ratio": med(jax_cpu) / med(ref_cpu),
        "batch": batch,
        "steps": steps,
        "reps": reps,
    }
