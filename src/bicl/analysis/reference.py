"""Reference teams: the naive team and the uniformly random team (task-agnostic).

Both speak only to the environment protocol, so every task that implements it (and, for the
naive team, the optional capability ``n_naive_options`` / ``naive_moves``) gets them for free.

* **Naive team** (the authors' earlier route paper): each variant ``option`` of
  ``env.naive_moves`` (on the route task: all robots at one constant speed) is rolled out with
  *greedy guards*; the best variant by mean return is reported, i.e. an exhaustive search over
  the variants.
* **Greedy guards** (our definition; the earlier paper gives none): robots decide one after
  another in index order; robot ``i`` takes the feasible guard that most increases the team
  utility ``U(s, x, y)`` given the guards already chosen by robots ``0..i-1`` (later robots are
  still at "no guard"). Ties go to the lowest guard index, so a guard that does not help is
  not taken. This is myopic in both time and team: no robot slows down or waits to guard.
* **Random team**: moves uniform in ``[low, high]`` (continuous tasks) or uniform over the
  valid moves (discrete tasks), guards uniform over the feasible guards of that move.

Every return is the undiscounted, unshaped episode return including the goal bonus. Rollouts
are one jitted ``lax.scan`` over ``env.max_steps`` vmapped over episodes (and variants); steps
after the episode is over add nothing.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from bicl.analysis.optimum import optimum_return
from bicl.rl.evaluation import Policy, rollout
from bicl.tasks.protocol import ContinuousMoves, Environment, naive_options


def greedy_guards(env: Environment, state: Any, x: jax.Array) -> jax.Array:
    """int32[n]: sequential greedy guards (see module docstring) for moves ``x`` in ``state``."""
    mask = env.guard_mask(state, x)  # [n, Y]
    options = jnp.arange(env.n_guards, dtype=jnp.int32)

    def pick(i, y):
        values = jax.vmap(lambda g: env.utility(state, x, y.at[i].set(g)))(options)
        values = jnp.where(mask[i], values, -jnp.inf)
        return y.at[i].set(jnp.argmax(values).astype(jnp.int32))  # first max: lowest index

    y0 = jnp.zeros((env.n_robots,), jnp.int32)
    return jax.lax.fori_loop(0, env.n_robots, pick, y0)


def random_guards(env: Environment, state: Any, x: jax.Array, key: jax.Array) -> jax.Array:
    """int32[n]: guards drawn uniformly from each robot's feasible guards for moves ``x``."""
    mask = env.guard_mask(state, x)
    return jax.random.categorical(key, jnp.where(mask, 0.0, -jnp.inf), axis=-1).astype(jnp.int32)


def random_moves(env: Environment, state: Any, key: jax.Array) -> jax.Array:
    """Moves drawn uniformly: from ``[low, high]`` or from the valid discrete moves."""
    space = env.move_space
    if isinstance(space, ContinuousMoves):
        return jax.random.uniform(
            key, (env.n_robots,), jnp.float32, minval=space.low, maxval=space.high
        )
    mask = env.move_mask(state)
    return jax.random.categorical(key, jnp.where(mask, 0.0, -jnp.inf), axis=-1).astype(jnp.int32)


def rollout_return(env: Environment, policy: Policy, key: jax.Array) -> jax.Array:
    """Undiscounted unshaped return of one episode of ``policy`` (jittable, vmappable):
    :func:`bicl.rl.evaluation.rollout`'s, the return of ``env.max_steps`` masked steps.

    ``policy(state, key) -> (x, y)``.
    """
    return rollout(env, policy, key).ret


@jax.jit
def _naive_returns(env: Environment, episode_keys: jax.Array) -> jax.Array:
    """float[options, episodes]: returns of every naive variant on the same episode keys."""

    def one(option, k):
        def policy(state, _):
            x = env.naive_moves(state, option)
            return x, greedy_guards(env, state, x)

        return rollout_return(env, policy, k)

    options = jnp.arange(naive_options(env), dtype=jnp.int32)
    per_option = jax.vmap(lambda o: jax.vmap(lambda k: one(o, k))(episode_keys))
    return per_option(options)


def naive_team_returns(env: Environment, key: jax.Array, episodes: int = 1) -> jax.Array:
    """float[n_naive_options]: mean return of each naive variant over ``episodes`` episodes."""
    keys = jax.random.split(key, episodes)
    return _naive_returns(env, keys).mean(axis=1)


def naive_team_return(env: Environment, key: jax.Array, episodes: int = 1) -> tuple[float, int]:
    """Best naive variant: ``(mean return, option index)``, by exhaustive search over options.

    Every variant is evaluated on the same ``episodes`` reset keys (one suffices when the
    task's reset is deterministic, as on the route presets).
    """
    returns = naive_team_returns(env, key, episodes)
    best = int(jnp.argmax(returns))
    return float(returns[best]), best


@jax.jit
def _random_returns(env: Environment, episode_keys: jax.Array) -> jax.Array:
    def policy(state, k):
        km, kg = jax.random.split(k)
        x = random_moves(env, state, km)
        return x, random_guards(env, state, x, kg)

    return jax.vmap(lambda k: rollout_return(env, policy, k))(episode_keys)


def random_team_return(env: Environment, key: jax.Array, episodes: int = 30) -> float:
    """Mean return of the uniformly random team over ``episodes`` episodes."""
    return float(_random_returns(env, jax.random.split(key, episodes)).mean())


def reference(
    env: Environment, key: jax.Array, episodes: int = 30, optimum: bool = True
) -> dict[str, float | int | None]:
    """Reference returns of ``env``: ``naive``, ``naive_option``, ``random`` and ``optimum``.

    ``naive`` and ``naive_option`` are ``None`` when the task defines no naive team
    (no :class:`bicl.tasks.protocol.NaiveTeam`); the random team exists for every task.

    The random team is averaged over ``episodes`` episodes; the naive team over the same number
    of resets per variant (identical episodes when the reset is deterministic). ``optimum`` is
    the exact centralised optimum (:func:`bicl.analysis.optimum.optimum_return`; ``None`` when the
    instance is too large or has a random start; skipped, ``None``, with ``optimum=False``).
    """

    k_naive, k_random = jax.random.split(key)
    naive, option = None, None
    if naive_options(env):
        naive, option = naive_team_return(env, k_naive, episodes)
    return {
        "naive": naive,
        "naive_option": option,
        "random": random_team_return(env, k_random, episodes),
        "optimum": optimum_return(env) if optimum else None,
    }
