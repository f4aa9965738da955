"""Exact lower level of Bi-CL (paper eq. (7c)):

    y* = argmax_y [ U(s, x, y) - c * sum_i H_i(y^i, eta^i) ]

solved by enumeration over *feasible* joint guards only. A robot has at most
``env.guard_options_bound`` feasible options in any state (on the route task: one more than the
deepest zone overlap), so we enumerate ``K^n`` compacted combinations instead of all ``Y^n``,
and evaluate the task's own ``utility`` on each, which keeps the solver task-agnostic.
Ties go to the earliest combination in enumeration order, in which "no guard" comes first.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from bicl.alignment import alignment_penalty
from bicl.envs.protocol import Environment
from bicl.errors import TooLargeError

#: Largest number of joint combinations the exact solver enumerates per state.
MAX_EXACT_COMBOS = 1 << 18


@functools.cache
def _combinations(k: int, n: int) -> np.ndarray:
    """int32[k^n, n]: every tuple of per-robot option slots, lexicographic (slot 0 first)."""
    return np.asarray(list(itertools.product(range(k), repeat=n)), dtype=np.int32).reshape(-1, n)


def exact_combinations(env: Environment) -> int:
    """Number of joint guard combinations the exact solver enumerates for ``env``."""
    k = min(env.guard_options_bound, env.n_guards)
    return k**env.n_robots


def solve_guards(
    env: Environment,
    state,
    x: jax.Array,
    eta_probs: jax.Array | None = None,
    c: float | jax.Array = 0.0,
    return_value: bool = False,
):
    """Exact guard argmax for one state; vmap it for batches.

    Args:
        env: any environment implementing the protocol.
        state: the state ``s_t`` (before the move).
        x: the moves ``x_t`` (float[n] or int[n]).
        eta_probs: float[n, Y] imitation-policy probabilities; ``None`` means no penalty.
        c: the current penalty coefficient ``c_k`` (may be traced).
        return_value: also return the maximised objective.

    Returns:
        ``y*`` as int32[n], or ``(y*, value)`` when ``return_value``.
    """
    n, n_opt = env.n_robots, env.n_guards
    k = min(env.guard_options_bound, n_opt)
    if k**n > MAX_EXACT_COMBOS:
        raise TooLargeError(
            f"exact guard enumeration needs {k}^{n} = {k**n} combinations per state "
            f"(limit {MAX_EXACT_COMBOS})"
        )
    mask = env.guard_mask(state, x)
    # feasible options first, in index order, so slot 0 is always "no guard"
    slots = jnp.argsort(~mask, axis=1, stable=True)[:, :k].astype(jnp.int32)  # [n, k]
    slot_ok = jnp.take_along_axis(mask, slots, axis=1)  # [n, k]
    # alignment penalty of each slot (padding slots of robots with fewer options get none)
    slot_cost = jnp.zeros(slots.shape, jnp.float32)
    if eta_probs is not None:
        slot_cost = jnp.where(slot_ok, c * alignment_penalty(eta_probs[:, None, :], slots), 0.0)
    # constant one-hot selection [C, n, k]: contractions instead of gathers (slow on CPU)
    pick = jnp.asarray(_combinations_onehot(k, n))
    ys = jnp.einsum("cnk,nk->cn", pick, slots.astype(jnp.float32)).astype(jnp.int32)
    padded = jnp.einsum("cnk,nk->c", pick, (~slot_ok).astype(jnp.float32)) > 0
    value = jax.vmap(lambda y: env.utility(state, x, y))(ys)
    value = value - jnp.einsum("cnk,nk->c", pick, slot_cost)
    value = jnp.where(padded, -jnp.inf, value)
    best = jnp.argmax(value)
    y_star = ys[best]
    return (y_star, value[best]) if return_value else y_star


@functools.cache
def _combinations_onehot(k: int, n: int) -> np.ndarray:
    return np.eye(k, dtype=np.float32)[_combinations(k, n)]
