"""Drawings of an exact optimum (:func:`bicl.analysis.optimum.exact_optimum`): the same plots as
training's.

The optimal trajectory is turned into an :class:`bicl.rl.evaluation.Rollout` and drawn by
:func:`bicl.experiments.plots.plot_route_trajectory` (position against time, coloured by guard
target) or
:func:`bicl.experiments.plots.plot_graph_execution` (graph drawings along the episode).
"""

from __future__ import annotations

from pathlib import Path

from bicl.analysis.optimum import OptimumResult, as_rollout
from bicl.experiments.plots import plot_execution
from bicl.tasks.protocol import Environment


def plot_optimum(
    env: Environment, result: OptimumResult, path: str | Path, title=None
) -> Path | None:
    """Draw the optimal trajectory to ``path`` with the task's own ``plot_execution`` (route:
    position vs time; graph: drawings); None when the task draws nothing."""
    title = title or (
        f"exact optimum ({result.action_set}): return {result.team_return:.2f}, "
        f"{result.steps} steps"
    )
    drawn = plot_execution(env, as_rollout(env, result), path, title)
    return None if drawn is None else Path(path)
