"""Drawings of an exact optimum (:func:`bicl.analysis.optimum.exact_optimum`): the same plots as training's.

The optimal trajectory is turned into an :class:`bicl.rl.evaluation.Rollout` and drawn by
:func:`bicl.experiments.plots.plot_route_trajectory` (position against time, coloured by guard target) or
:func:`bicl.experiments.plots.plot_graph_execution` (graph drawings along the episode).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bicl.tasks.protocol import Environment
from bicl.rl.evaluation import Rollout
from bicl.analysis.optimum import OptimumResult


def as_rollout(env: Environment, result: OptimumResult) -> Rollout:
    """The optimal trajectory as a ``Rollout`` (states rebuilt by replaying the moves)."""
    s = env.reset(jax.random.PRNGKey(0))
    states = []
    for x in result.moves:
        states.append(s)
        s = env.transition(s, jnp.asarray(x))
    steps = result.steps
    if steps == 0:  # an episode over at reset: one state, nothing played
        states = [s]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *states)
    n = env.n_robots
    return Rollout(
        ret=jnp.asarray(result.team_return, jnp.float32),
        length=jnp.asarray(steps, jnp.int32),
        states=stacked,
        x=jnp.asarray(result.moves if steps else np.zeros((1, n), result.moves.dtype)),
        y=jnp.asarray(result.guards if steps else np.zeros((1, n), np.int32)),
        reward=jnp.asarray(result.rewards if steps else np.zeros(1, np.float32)),
        active=jnp.ones((max(steps, 1),), bool).at[0].set(steps > 0),
        arrived=jnp.asarray(result.terminated),
    )


def plot_optimum(
    env: Environment, result: OptimumResult, path: str | Path, title=None
) -> Path | None:
    """Draw the optimal trajectory to ``path`` with the task's own ``plot_execution`` (route:
    position vs time; graph: drawings); None when the task draws nothing."""
    title = title or (
        f"exact optimum ({result.action_set}): return {result.team_return:.2f}, "
        f"{result.steps} steps"
    )
    drawn = env.plot_execution(as_rollout(env, result), path, title)
    return None if drawn is None else Path(path)
