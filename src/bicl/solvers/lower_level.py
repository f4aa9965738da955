"""Exact lower level of Bi-CL (paper eq. (7c)):

    y* = argmax_y [ U(s, x, y) - c * sum_i H_i(y^i, eta^i) ]

solved by enumeration over *feasible* joint guards only. A robot has at most
``env.guard_options_bound`` feasible options in any state (on the route task: one more than the
deepest zone overlap), so we enumerate ``K^n`` compacted combinations instead of all ``Y^n``,
and evaluate the task's own ``utility`` on each, which keeps the solver task-agnostic.
Ties go to the earliest combination in enumeration order, in which "no guard" comes first.

For large teams, ``method="approx"`` replaces the enumeration by coordinate ascent (one robot
at a time takes its best feasible option given the others, until a whole sweep changes nothing
or ``sweeps`` sweeps are done), run from two starts at once and the better result kept:
"no guard" for everyone, and eta's choice (its most probable *feasible* guard per robot) when
``eta_probs`` is given, else the greedy assignment (each robot's best option with everyone else
unguarded). It evaluates at most ``(2 * sweeps + 1) * n * K`` utilities instead of ``K^n``,
never returns an infeasible guard, never does worse than its starts, and is exact whenever the
objective separates over robots (e.g. each zone holds at most one robot). ``method="auto"``
enumerates while ``K^n <= AUTO_MAX_COMBOS`` and approximates beyond.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from bicl.errors import InvalidParamError, TooLargeError
from bicl.solvers.alignment import alignment_penalty
from bicl.tasks.protocol import Environment

#: Largest number of joint combinations the exact solver enumerates per state.
MAX_EXACT_COMBOS = 1 << 18
#: ``method="auto"`` enumerates exactly up to this many joint combinations per state.
AUTO_MAX_COMBOS = 4096
#: Most coordinate-ascent sweeps of ``method="approx"`` (it stops earlier at a fixed point).
APPROX_SWEEPS = 4
METHODS = ("exact", "approx", "auto")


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
    method: str = "exact",
    sweeps: int = APPROX_SWEEPS,
):
    """Guard argmax for one state (exact by default); vmap it for batches.

    Args:
        env: any environment implementing the protocol.
        state: the state ``s_t`` (before the move).
        x: the moves ``x_t`` (float[n] or int[n]).
        eta_probs: float[n, Y] imitation-policy probabilities; ``None`` means no penalty.
        c: the current penalty coefficient ``c_k`` (may be traced).
        return_value: also return the maximised objective.
        method: ``"exact"`` (enumeration), ``"approx"`` (coordinate ascent, see the module
            docstring) or ``"auto"`` (exact while ``K^n <= AUTO_MAX_COMBOS``).
        sweeps: most coordinate-ascent sweeps of ``"approx"``.

    Returns:
        ``y*`` as int32[n], or ``(y*, value)`` when ``return_value``.
    """
    if method == "auto":
        method = "exact" if exact_combinations(env) <= AUTO_MAX_COMBOS else "approx"
    if method == "approx":
        return _solve_approx(env, state, x, eta_probs, c, return_value, sweeps)
    if method != "exact":
        raise InvalidParamError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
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


def _solve_approx(env, state, x, eta_probs, c, return_value, sweeps):
    """Coordinate ascent over compacted feasible options from two starts (module docstring)."""
    n, n_opt = env.n_robots, env.n_guards
    k = min(env.guard_options_bound, n_opt)
    if sweeps < 1:
        raise InvalidParamError(f"sweeps must be >= 1, got {sweeps}")
    mask = env.guard_mask(state, x)
    slots = jnp.argsort(~mask, axis=1, stable=True)[:, :k].astype(jnp.int32)  # [n, k]
    slot_ok = jnp.take_along_axis(mask, slots, axis=1)  # [n, k]; slot 0 = none, always ok
    rows = jnp.arange(n)
    opts = jnp.arange(k)
    if eta_probs is not None:
        slot_cost = jnp.where(slot_ok, c * alignment_penalty(eta_probs[:, None, :], slots), 0.0)
    else:
        slot_cost = jnp.zeros(slots.shape, jnp.float32)

    def objective(z):  # z: int[n] slot of each robot
        return env.utility(state, x, slots[rows, z]) - jnp.sum(slot_cost[rows, z])

    none = jnp.zeros((n,), jnp.int32)
    if eta_probs is not None:  # eta's most probable feasible guard
        p = jnp.where(slot_ok, jnp.take_along_axis(eta_probs, slots, axis=1), -jnp.inf)
        second = jnp.argmax(p, axis=1).astype(jnp.int32)
    else:  # greedy assignment: each robot's best option with everyone else unguarded
        solo = jax.vmap(lambda i: jax.vmap(lambda j: objective(none.at[i].set(j)))(opts))(rows)
        second = jnp.argmax(jnp.where(slot_ok, solo, -jnp.inf), axis=1).astype(jnp.int32)

    def ascend(z0):
        # carry: (revisions done, revisions since the last change, slots, objective)
        def revise(carry):
            t, idle, z, val = carry
            i = t % n
            vals = jax.vmap(lambda j: objective(z.at[i].set(j)))(opts)
            vals = jnp.where(slot_ok[i], vals, -jnp.inf)
            j = jnp.argmax(vals).astype(jnp.int32)
            better = vals[j] > vals[z[i]]  # strict: no cycling between equal options
            z = jnp.where(better, z.at[i].set(j), z)
            return t + 1, jnp.where(better, 0, idle + 1), z, jnp.where(better, vals[j], val)

        def going(carry):
            t, idle, _, _ = carry
            return (idle < n) & (t < sweeps * n)

        init = (jnp.int32(0), jnp.int32(0), z0, objective(z0))
        _, _, z, val = jax.lax.while_loop(going, revise, init)
        return z, val

    zs, vals = jax.vmap(ascend)(jnp.stack([none, second]))
    best = jnp.argmax(vals)  # ties: the no-guard start
    y_star = slots[rows, zs[best]]
    return (y_star, vals[best]) if return_value else y_star
