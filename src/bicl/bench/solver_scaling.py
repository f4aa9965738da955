"""Lower level at scale: approximate ``solve_guards`` against the exact one, by team size.

For each team size ``n`` the route task is built from one layout (default ``route/N20_M6``
with ``n_robots = n``) and a batch of states is drawn by :func:`bicl.bench.solver.sample_states`
(rollouts of the naive and the random team, with random moves). On that batch we time the
approximate solver and, where enumerating ``K^n`` joint guards is within the exact solver's
limit (and ``max_exact_combos``), the exact one, and compare their optimal values:

* ``gap_mean`` / ``gap_worst``: mean and worst relative gap ``(exact - approx) / |exact|``
  (``>= 0`` up to float rounding: exact is an upper bound);
* ``frac_suboptimal``: share of states where approx is worse by more than 1e-5 relative.

Rows for teams too large to enumerate have ``None`` in the exact columns.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from bicl.bench.solver import sample_states
from bicl.errors import BiclError
from bicl.solvers.lower_level import (
    AUTO_MAX_COMBOS,
    MAX_EXACT_COMBOS,
    exact_combinations,
    solve_guards,
)
from bicl.tasks.registry import make

TEAM_SIZES = (5, 10, 20, 32, 64)


def _timed(fn, args, reps: int):
    out = jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def solver_scaling(
    team_sizes: tuple[int, ...] = TEAM_SIZES,
    env_name: str = "route/N20_M6",
    batch: int = 256,
    reps: int = 3,
    seed: int = 0,
    max_exact_combos: int = 1 << 16,
    overrides: dict | None = None,
) -> list[dict]:
    """One row per team size: solves/s of approx and exact, approx's gap to exact.

    Args:
        team_sizes: team sizes to build ``env_name`` with (``n_robots`` override).
        env_name: the task layout; any registered env accepting ``n_robots``.
        batch, reps, seed: states per timing batch, timed repetitions (median), state seed.
        max_exact_combos: skip the exact solver beyond this many joint guards per state.
        overrides: further parameters of ``env_name`` (``n_robots`` is set per row).

    Returns:
        dicts with ``n_robots``, ``combos`` (``K^n``), ``auto`` (the method ``"auto"`` picks),
        ``approx_solves_per_s``, ``exact_solves_per_s``, ``gap_mean``, ``gap_worst``,
        ``frac_suboptimal``, ``states``.
    """
    if batch < 1 or reps < 1:
        raise BiclError("solver scaling: batch and reps must be >= 1")
    rows = []
    for n in team_sizes:
        env = make(env_name, **{**(overrides or {}), "n_robots": int(n)})
        states, xs = sample_states(env, jax.random.PRNGKey(seed), batch)
        combos = exact_combinations(env)
        approx = jax.jit(
            jax.vmap(lambda s, x, e=env: solve_guards(e, s, x, return_value=True, method="approx"))
        )
        t_approx, (y_a, v_a) = _timed(approx, (states, xs), reps)
        mask = jax.vmap(env.guard_mask)(states, xs)
        feasible = bool(jnp.all(jnp.take_along_axis(mask, y_a[..., None], axis=-1)))
        row = {
            "n_robots": int(n),
            "combos": int(combos),
            "auto": "exact" if combos <= AUTO_MAX_COMBOS else "approx",
            "approx_solves_per_s": batch / t_approx,
            "approx_feasible": feasible,
            "exact_solves_per_s": None,
            "gap_mean": None,
            "gap_worst": None,
            "frac_suboptimal": None,
            "states": batch,
        }
        if combos <= min(MAX_EXACT_COMBOS, max_exact_combos):
            # lax.map in chunks bounds the [chunk, K^n, n, ...] enumeration temporaries
            chunk = max(1, (1 << 18) // combos)

            def one(sx, e=env):
                return solve_guards(e, sx[0], sx[1], return_value=True)[1]

            exact = jax.jit(lambda s, x, f=one, b=chunk: jax.lax.map(f, (s, x), batch_size=b))
            t_exact, v_e = _timed(exact, (states, xs), max(1, reps // 2))
            v_e, v_a = np.asarray(v_e, np.float64), np.asarray(v_a, np.float64)
            rel = (v_e - v_a) / np.maximum(np.abs(v_e), 1e-9)
            row.update(
                exact_solves_per_s=batch / t_exact,
                gap_mean=float(rel.mean()),
                gap_worst=float(rel.max()),
                frac_suboptimal=float(np.mean(rel > 1e-5)),
            )
        rows.append(row)
    return rows


def format_rows(rows: list[dict]) -> list[tuple[str, ...]]:
    """The rows as table cells (header first), for the bench command and the docs."""
    head = ("robots", "K^n", "auto", "approx solves/s", "exact solves/s", "gap mean", "gap worst")

    def f(v, spec):
        return "-" if v is None else format(v, spec)

    body = [
        (
            str(r["n_robots"]),
            f"{r['combos']:.3g}",
            r["auto"],
            f(r["approx_solves_per_s"], ",.0f"),
            f(r["exact_solves_per_s"], ",.0f"),
            f(r["gap_mean"], ".2e"),
            f(r["gap_worst"], ".2e"),
        )
        for r in rows
    ]
    return [head, *body]
