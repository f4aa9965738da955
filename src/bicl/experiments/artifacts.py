"""What a finished training leaves in its run directory besides metrics and checkpoints: the
parameter hash, the reference teams, the plots, ``summary.json`` and ``report.md``; and the
:class:`Results` that ``train`` and ``resume`` return."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import numpy as np

from bicl.analysis.optimum import QUICK_LIMITS, optimum_return
from bicl.analysis.reference import reference
from bicl.experiments import report
from bicl.experiments.config import Plan, describe_run
from bicl.experiments.loop import Programs
from bicl.experiments.rundir import atomic_write_json, metric_rows
from bicl.tasks.protocol import Environment, ExactSolvable, naive_options


@dataclasses.dataclass(frozen=True)
class Results:
    """What :func:`bicl.experiments.runner.train` and ``resume`` return."""

    out: Path
    summary: dict  # summary.json
    rows: list[dict]  # metrics.jsonl rows
    config: dict  # config.json
    runs: Any  # final batched RunState (leading axis: runs)
    plan: Plan

    @property
    def params_sha256(self) -> str:
        return self.summary["params_sha256"]

    @property
    def report(self) -> Path:
        return self.out / "report.md"


def _reference_of(env: Environment, seed: int, n: int) -> dict:
    refs = reference(env, jax.random.PRNGKey(seed), n, optimum=False)
    return {
        "naive": refs["naive"],
        "naive_option": refs["naive_option"],
        "random": float(refs["random"]),
        "episodes": n,
        # the shipped table, else computed only when small (a training never waits hours)
        "optimum": optimum_return(env, **QUICK_LIMITS),
    }


def _mean(values: list) -> float | None:
    return None if any(v is None for v in values) else float(np.mean(values))


def reference_teams(plan: Plan) -> dict | None:
    """Naive and random team returns on the run's environment (``bicl.analysis.reference``), over
    ``eval_episodes`` episodes, and the exact optimum where known or small; None when disabled.
    ``naive`` is None when the task defines no naive team. A group has each member's under
    ``members`` and their means at the top level."""
    if not plan.reference:
        return None
    n = plan.train.eval_episodes
    if not plan.members:
        return _reference_of(plan.env, plan.seed, n)
    members = {name: _reference_of(env, plan.seed, n) for name, env in plan.envs}
    each = list(members.values())
    return {
        "naive": _mean([m["naive"] for m in each]),
        "naive_option": None,
        "random": _mean([m["random"] for m in each]),
        "episodes": n,
        "optimum": _mean([m["optimum"] for m in each]),
        "members": members,
    }


def _plots(plan: Plan, progs: Programs, out: Path, runs: Any, history: list[dict], refs):
    """Draw the learning curves and run 0's decentralised execution; returns (title -> path
    relative to ``out``, whether the task drew the execution)."""
    from bicl.experiments import plots  # lazy: matplotlib costs a second and only this step draws

    drawn = {}
    rl, t = report.curves(history, "rl_reward"), report.curves(history, "t_reward")
    episodes = np.asarray([p["episode"] for p in history])
    info = plan.run_info
    plots.plot_training_curves(
        episodes,
        rl,
        t,
        # one colour per c; a baseline's runs are one group, named after the algorithm
        [f"c={r['c']:g}" if "c" in r else plan.algo_name for r in info],
        out / "plots" / "curves.png",
        title=f"{plan.algo_name} on {plan.env_name}: RL-Reward (solid), T-Reward (dashed)",
        # the random team is usually far below and would flatten the curves: report.md has it
        references=None if refs is None or refs["naive"] is None else {"naive team": refs["naive"]},
    )
    drawn["Learning curves"] = "plots/curves.png"
    first = jax.tree.map(lambda a: np.asarray(a)[0], jax.device_get(runs.algo))
    ro = jax.device_get(progs.trajectory(first, jax.random.PRNGKey(plan.seed)))
    what = f"{describe_run(info[0])}, episode {history[-1]['episode']}"
    title = f"decentralised execution of {what}: return {float(ro.ret):.2f}"
    execution = out / "plots" / "execution.png"
    # run 0 trains on the group's first member: drawn on that graph as it is (unpadded)
    heading = plots.plot_execution(plan.envs[0][1], ro, execution, title)
    if heading is not None:
        drawn[heading] = f"plots/{execution.name}"
    return drawn, heading is not None


def finish(
    plan: Plan, progs: Programs, out: Path, runs: Any, history: list[dict], config: dict
) -> Results:
    """Hash the parameters, draw the plots, write summary.json and report.md."""
    sha = report.params_sha256(jax.device_get(plan.algo.parameters(runs.algo)))
    refs = reference_teams(plan)
    drawn, executed = _plots(plan, progs, out, runs, history, refs)
    summary = report.summarize(
        history,
        plan.run_info,
        env=plan.env_name,
        algo=plan.algo_name,
        wall_s=history[-1]["wall_s"],
        sha256=sha,
        plots=drawn,
        reference=refs,
    )
    # the optional task capabilities this run could not use (docs/protocol.md)
    summary["absent"] = [
        what
        for what, missing in (
            ("naive team (n_naive_options)", not naive_options(plan.env)),
            ("exact optimum (exact_space)", not isinstance(plan.env, ExactSolvable)),
            ("execution plot (plot_execution)", not executed),
        )
        if missing
    ]
    atomic_write_json(out / "summary.json", summary)
    report.write_report(out, summary, config)
    return Results(
        out=out,
        summary=summary,
        rows=metric_rows(history, plan.run_info),
        config=config,
        runs=runs,
        plan=plan,
    )
