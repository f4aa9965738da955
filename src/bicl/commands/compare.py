"""``bicl compare RUN_DIR``: one run's learned decentralised episode beside the exact optimum's.

Per step and robot: the robot's state (the per-robot leaves of the task's state, e.g. the
route's position or the graph's node), move ``x``, guard ``y``; per step both rewards and the
cumulative difference (optimum minus learned). Then whether the optimum's plan is executable
from local observations (:func:`bicl.analysis.compare.executability`). Prints a table (``--json``:
one
JSON object) and writes ``plots/compare.png`` under ``--out`` (default ``RUN_DIR/compare``).
Bad input exits with code 2 and one line, writing nothing (``docs/quality.md``).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from bicl.analysis import optimum as opt
from bicl.analysis.compare import (
    compare_rewards,
    describe_robot,
    episode_from_rollout,
    executability,
    format_value,
    observations,
)
from bicl.analysis.executable import best_executable
from bicl.analysis.optimum import as_rollout
from bicl.commands.common import console
from bicl.errors import BiclError, TooLargeError
from bicl.experiments.config import describe_run
from bicl.experiments.runner import load_run
from bicl.rl.evaluation import rollout
from bicl.rl.trainer import run_algorithm

#: collisions listed in the table output (all of them go into --json)
_SHOW_COLLISIONS = 10


def add_parser(subparsers) -> None:
    """Register ``bicl compare``."""
    p = subparsers.add_parser(
        "compare",
        help="a run's learned episode beside the exact optimum's: where the return is lost",
        description=(
            "Roll out run K's greedy decentralised policy from the latest checkpoint and the "
            "exact optimum's plan on the same environment; print both per step and robot with "
            "the cumulative return difference, check whether the optimum's plan is executable "
            "from local observations, and draw the returns to OUT/plots/compare.png."
        ),
    )
    p.add_argument("dir", help="run directory written by bicl train")
    p.add_argument("--run", type=int, default=0, help="run index (0; see bicl eval)")
    p.add_argument(
        "--trust-code",
        action="store_true",
        help="run the user task (FILE.py:FACTORY or module:FACTORY) the run directory names; "
        "its code runs (refused without this flag)",
    )
    p.add_argument("--out", help="output folder (default RUN_DIR/compare)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument(
        "--executable",
        action="store_true",
        help=(
            "also search for the best plan the run's observation model lets a decentralised "
            "team play, splitting the gap into the observation's part and the learner's "
            "(bicl optimum --executable)"
        ),
    )
    p.set_defaults(func=run)


def _load(run_dir: str, k: int, trust_code: bool = False):
    """The run's algorithm, learner state, the environment to solve and its identity."""
    import jax

    plan, runs, history, _ = load_run(run_dir, trust_code=trust_code)
    info = plan.run_info
    if not 0 <= k < len(info):
        raise BiclError(f"--run {k} is out of range: {run_dir} has runs 0..{len(info) - 1}")
    st = jax.tree.map(lambda a: a[k], runs)
    # a group's run trains on its own (padded) member; the optimum is solved on the member as
    # it is (padding changes no dynamics, rewards or observations: docs/training.md)
    algo = run_algorithm(plan.algo, st.env)
    name = info[k].get("env", plan.env_name)
    env = dict(plan.envs)[name] if "env" in info[k] else plan.env
    label = f"{name}, {describe_run(info[k])}, episode {history[-1]['episode']}"
    return algo, st.algo, env, label


def _optimum(env, with_values: bool = False):
    """``(OptimumResult, tables, None)`` (tables only ``with_values``); ``(OptimumResult,
    None, why)`` when it is too large to solve here but the shipped table holds its plan;
    ``(None, None, why)`` when the task has none or it is too large."""
    try:
        if with_values:
            return *opt.optimum_with_values(env), None
        return opt.exact_optimum(env), None, None
    except TooLargeError as err:  # beyond the limits: the shipped table's plan, if it has one
        return opt.shipped_optimum(env), None, str(err)
    except BiclError as err:  # no exact_space or a random start
        return None, None, str(err)


def _plot(cmp, with_optimum: bool, path: Path, title: str) -> Path:
    """Cumulative returns after each step (top) and the per-step reward difference, optimum
    minus learned (bottom; without an optimum: the learned rewards), written atomically."""
    import numpy as np

    from bicl.experiments.plots import plt  # lazy: matplotlib, only when drawing

    steps = np.arange(len(cmp.b_cum))  # step t as in the table: its reward, the sum up to it
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    if with_optimum:
        top.plot(steps, cmp.a_cum, marker=".", lw=2, label="exact optimum")
    top.plot(steps, cmp.b_cum, marker=".", lw=2, ls="--", label="learned (decentralised)")
    top.set_ylabel("return up to and including step")
    top.grid(alpha=0.3)
    top.legend(fontsize=8)
    top.set_title(title, fontsize=9)
    d = cmp.step_diff if with_optimum else cmp.b_reward
    # red: the learned team loses reward against the optimum at that step
    bottom.bar(steps, d, width=0.8, color=np.where(d > 0, "tab:red", "tab:green"))
    bottom.axhline(0.0, color="black", lw=0.8)
    bottom.set_ylabel("reward: optimum − learned" if with_optimum else "learned reward")
    bottom.set_xlabel("step (as in the table)")
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _cells(ep, t: int, i: int) -> list[str]:
    """Robot ``i``'s state, move and guard at step ``t`` of an episode (blank once over)."""

    if ep is None or t > ep.steps:
        return ["", "", ""]
    here = describe_robot(ep.where, t, i)
    if t == ep.steps:
        return [here, "end", ""]
    return [here, format_value(ep.x[t, i]), str(int(ep.y[t, i]))]


def _steps_json(opt, learned, cmp, n_robots: int) -> list[dict]:
    """The per-step rows of ``--json``: both robots' cells, rewards, cumulative difference."""

    def robot(ep, t, i):
        if ep is None or t > ep.steps:
            return None
        act = {} if t == ep.steps else {"x": ep.x[t, i].tolist(), "y": int(ep.y[t, i])}
        return {"where": describe_robot(ep.where, t, i), **act}

    rows = []
    for t in range(len(cmp.b_cum) + 1):
        row: dict = {"step": t}
        row["robots"] = [
            {"optimum": robot(opt, t, i), "learned": robot(learned, t, i)} for i in range(n_robots)
        ]
        if t < len(cmp.b_cum):
            row["learned_reward"] = float(cmp.b_reward[t])
            if opt is not None:
                row["optimum_reward"] = float(cmp.a_reward[t])
                row["cumulative_difference"] = float(cmp.cum_diff[t])
        rows.append(row)
    return rows


def run(args) -> int:
    """Run ``bicl compare``; see the module docstring."""
    run_dir = Path(args.dir)
    out = Path(args.out) if args.out else run_dir / "compare"
    if out.exists() and not out.is_dir():
        raise BiclError(f"--out {out} exists and is not a directory")
    algo, learner, env, label = _load(str(run_dir), args.run, args.trust_code)

    import jax

    # greedy moves and guards, as T-Reward executes them; the key only matters for a random start
    ro = jax.jit(lambda st, k: rollout(algo.env, algo.decentralised_policy(st), k))(
        learner, jax.random.PRNGKey(0)
    )
    learned = episode_from_rollout(algo.env, jax.device_get(ro))
    arrived = bool(ro.arrived)
    res, tables, why = _optimum(env, with_values=args.executable)
    opt = exe = exe_eta = best = best_missing = None
    if res is not None:
        oro = as_rollout(env, res)
        opt = episode_from_rollout(env, oro)
        obs, gobs = observations(env, oro)
        exe = executability(obs, opt.x, opt.y)
        exe_eta = executability(obs, opt.x, opt.y, guard_obs=gobs)
        if args.executable and tables is None:  # the shipped plan: no value tables to bound by
            best_missing = (
                f"the optimum's plan is the shipped table's, too large to solve here: {why}"
            )
        elif args.executable:
            best = best_executable(env, solved=(res, tables))
    # without an optimum the optimum's side is zeros and nothing shows it
    cmp = compare_rewards(opt.reward if opt else [], learned.reward)
    if opt:
        heading = f"optimum {res.team_return:.2f} vs learned {learned.team_return:.2f}"
    else:
        heading = f"learned {learned.team_return:.2f} (no exact optimum)"
    plot = _plot(cmp, opt is not None, out / "plots" / "compare.png", f"{label}: {heading}")
    if args.json:
        data = {
            "run_dir": str(run_dir),
            "run": args.run,
            "label": label,
            "learned": {
                "return": learned.team_return,
                "steps": learned.steps,
                "arrived": arrived,
            },
            "optimum": None
            if res is None
            else {
                "return": res.team_return,
                "steps": res.steps,
                "arrived": res.terminated,
                "action_set": res.action_set,
            },
            "optimum_missing": None if res is not None else why,
            "summary": cmp.summary() if opt else None,
            "executability": None if exe is None else exe.to_dict(),
            "executability_with_seen_moves": None if exe_eta is None else exe_eta.to_dict(),
            "best_executable": None if best is None else best.to_dict(),
            "best_executable_missing": best_missing,
            "steps": _steps_json(opt, learned, cmp, env.n_robots),
            "plot": str(plot),
        }
        print(json.dumps(data))
        return 0
    _print_table(label, opt, learned, cmp, env.n_robots)
    _print_summary(opt, (learned, arrived), cmp, res, why, exe, exe_eta, plot)
    if best_missing is not None:
        console().print(f"best executable plan: not searched ({best_missing})")
    if best is not None:
        value = f"{best.team_return:.2f}"
        if not best.exact:
            value += f" (search budget reached; no executable plan above {best.upper_bound:.2f})"
        console().print(
            f"best executable plan from local observations {value} in {best.steps} steps: "
            f"the observation costs {best.observation_cost:.2f}, the learner leaves "
            f"{best.team_return - learned.team_return:.2f}"
        )
    return 0


def _print_table(title: str, opt, learned, cmp, n_robots: int) -> None:
    """The per-step, per-robot table (the optimum's columns only where it exists)."""
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for col in ("step", "robot"):
        table.add_column(col, justify="right")
    sides = [("opt", opt)] if opt else []
    sides.append(("learned", learned))
    for side, _ in sides:
        for col in ("state", "x", "y"):
            table.add_column(f"{side} {col}", justify="right")
    reward_cols = ["opt r", "learned r", "cum diff"] if opt else ["learned r"]
    for col in reward_cols:
        table.add_column(col, justify="right")
    for t in range(len(cmp.b_cum) + 1):
        for i in range(n_robots):
            cells = [str(t) if i == 0 else "", str(i)]
            for _, ep in sides:
                cells += _cells(ep, t, i)
            if i == 0 and t < len(cmp.b_cum):
                rewards = [f"{cmp.b_reward[t]:.2f}"]
                if opt:
                    rewards = [f"{cmp.a_reward[t]:.2f}", *rewards, f"{cmp.cum_diff[t]:.2f}"]
                cells += rewards
            else:
                cells += [""] * len(reward_cols)
            table.add_row(*cells, end_section=i == n_robots - 1)
    console().print(table)


def _print_summary(opt, learned_arrived, cmp, res, why, exe, exe_eta, plot) -> None:
    """Returns, where the difference opens up, and the executability check."""

    learned, arrived = learned_arrived
    played = f"{learned.team_return:.2f} in {learned.steps} steps" + _cut(arrived)
    con = console()
    if opt is None:
        con.print(f"no exact optimum: {why}")
        con.print(f"learned return {played}")
        con.print(f"plot: {plot}")
        return
    s = cmp.summary()
    con.print(
        f"optimum ({res.action_set}) {res.team_return:.2f} in {res.steps} steps"
        f"{_cut(res.terminated)}; learned {played}; cumulative difference "
        f"{s['cumulative_difference']:.2f}"
    )
    loss = ", ".join(f"step {d['step']} ({d['difference']:+.2f})" for d in s["largest_losses"])
    peak = s["peak_difference"]
    con.print(
        f"rewards first differ at step {s['first_differing_step']}; half the difference is "
        f"reached by step {s['half_difference_step']}; the cumulative difference peaks at "
        f"{peak['difference']:.2f} after step {peak['step']}; largest per-step losses: "
        f"{loss or 'none'}"
    )
    con.print(exe.summary())
    for c in exe.collisions[:_SHOW_COLLISIONS]:
        con.print(f"  {c.describe()}")
    if len(exe.collisions) > _SHOW_COLLISIONS:
        con.print(f"  ... and {len(exe.collisions) - _SHOW_COLLISIONS} more (see --json)")
    con.print(
        "guards judged on the imitation policy's inputs (observation + own and seen moves): "
        f"{len(exe_eta.collisions)} collisions"
    )
    con.print(f"plot: {plot}")


def _cut(arrived: bool) -> str:
    return "" if arrived else " (truncated: not every robot arrived)"
