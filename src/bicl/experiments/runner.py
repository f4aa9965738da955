"""The imperative shell of training, the public API: ``train(...)`` / ``resume(...)`` drive the
vmapped chunk program of :mod:`bicl.rl.trainer` from Python, one evaluation interval at a
time, and keep a run directory (:mod:`bicl.experiments.rundir`) up to date.

The jobs live in their own modules: :mod:`~bicl.experiments.config` (validation, the
:class:`Plan`, run identity, ``config.json``), :mod:`~bicl.experiments.loop` (compiled programs,
the chunk loop, checkpoints, divergence and Ctrl-C) and :mod:`~bicl.experiments.artifacts`
(summary, plots and report at the end). Every input is validated before anything is written.
A Bi-CL run is one (seed, c) pair, a baseline's run one seed; all runs share one compiled
program (``docs/training.md``).
"""

from __future__ import annotations

import datetime
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from bicl.analysis.stats import bootstrap_ci
from bicl.errors import BiclError
from bicl.experiments.artifacts import Results, finish
from bicl.experiments.config import (
    DEFAULT_C,
    HPARAM_KEYS,
    RUNNER_DEFAULTS,
    Plan,
    check_int,
    check_trusted,
    dataclass_dict,
    env_summary,
    plan_config,
    plan_from_config,
    resolve,
    run_groups,
)
from bicl.experiments.loop import (
    Programs,
    TrainingDiverged,
    TrainingInterrupted,
    interrupted_before_start,
    on_sigterm,
    programs,
    run_loop,
)
from bicl.experiments.progress import Progress
from bicl.experiments.rundir import (
    Checkpoints,
    atomic_write_json,
    check_format,
    check_new_run_dir,
    metric_rows,
    prepare_run_dir,
    read_json,
)
from bicl.experiments.scale.blocks import Block, BlockResult, install_run_dir, resume_block
from bicl.files import writer_lock
from bicl.rl.evaluation import evaluate
from bicl.rl.trainer import run_algorithm

__all__ = [
    "DEFAULT_C",
    "HPARAM_KEYS",
    "RUNNER_DEFAULTS",
    "Plan",
    "Programs",
    "Results",
    "TrainingDiverged",
    "TrainingInterrupted",
    "dataclass_dict",
    "env_summary",
    "evaluate_run_dir",
    "load_run",
    "metric_rows",
    "plan_config",
    "plan_from_config",
    "programs",
    "resolve",
    "resume",
    "train",
]


def train(
    env: str,
    algo: str = "bicl",
    *,
    out: str | Path,
    force: bool = False,
    progress: bool = True,
    backend: Any = None,
    **settings: Any,
) -> Results:
    """Train ``algo`` on ``env`` for every run (Bi-CL: every (seed, c) pair; a baseline: every
    seed) in one vmapped program.

    Args:
        env: environment name (``bicl.make``), e.g. ``"route/N3_M3"``.
        algo: registered algorithm name.
        out: run directory; must be new or empty unless ``force`` (then the entries a previous
            run left there are removed first).
        progress: a progress bar on a terminal (log lines otherwise); False: silent.
        settings: the training, as :func:`resolve` takes it: ``c`` (Bi-CL's c value or grid;
            none for a baseline), ``seeds``, ``seed``, ``episodes``, ``overrides`` (environment
            parameters), ``config`` (TrainConfig / HParams / runner / dotted algorithm fields).
        backend: None (here, in this process) or a backend that trains the plan elsewhere,
            e.g. :class:`bicl.experiments.scale.ray_backend.RayBackend`; same run directory, same
            results
            (``docs/scale.md``).

    Raises:
        BiclError: bad input (nothing written).
        TrainingDiverged: a NaN/inf metric; the last good checkpoint is kept.
        TrainingInterrupted: Ctrl-C or SIGTERM; a checkpoint of the last completed chunk is
            saved (``exit_code`` 130 or 143).
    """
    if backend is not None:
        return train_on(backend, env, algo, out=out, force=force, progress=progress, **settings)
    plan = resolve(env, algo, **settings)
    out = check_new_run_dir(out, force)
    with writer_lock(out):  # before --force removes anything: never under a live writer
        config_json = plan_config(plan)
        prepare_run_dir(out)
        atomic_write_json(out / "config.json", config_json)
        progs = programs(plan)
        with on_sigterm():
            try:
                runs = progs.init(plan.keys(), plan.hparams())
            except KeyboardInterrupt as err:
                raise interrupted_before_start(out, err) from None
            runs, history = run_loop(plan, progs, out, runs, [], progress)
        return finish(plan, progs, out, runs, history, config_json)


def read_config(out: Path, trust_code: bool = False) -> dict:
    """A run directory's ``config.json``, checked for its format and for code it would run
    (:func:`~bicl.experiments.config.check_trusted`); reads nothing else."""
    if not out.is_dir():
        raise BiclError(f"run directory {out} does not exist")
    cfg = read_json(out / "config.json", "run configuration (is this a bicl run directory?)")
    check_format(cfg, out)
    check_trusted(cfg, out / "config.json", trust_code)
    return cfg


def load_run(
    out: str | Path, episodes: int | None = None, trust_code: bool = False
) -> tuple[Plan, Any, list, dict]:
    """Plan, restored runs, metrics history and configuration of a run directory. A run of a
    user task is refused (:class:`~bicl.experiments.config.UntrustedCode`) unless
    ``trust_code``: rebuilding it runs the task's code."""
    out = Path(out)
    cfg = read_config(out, trust_code)
    plan = plan_from_config(cfg, episodes)
    ckpts = Checkpoints(out / "checkpoints", plan.keep_checkpoints)
    if ckpts.latest() is None:
        raise BiclError(f"{out} has no checkpoint yet (the run stopped before its first one)")
    target = jax.eval_shape(programs(plan).init, plan.keys(), plan.hparams())
    runs, history, record = ckpts.restore(target)
    if not history or history[-1]["episode"] != record["episode"]:
        raise BiclError(f"checkpoint {record['name']} in {out} is inconsistent with its history")
    return plan, runs, history, cfg


def resume(
    out: str | Path,
    episodes: int | None = None,
    progress: bool = True,
    backend: Any = None,
    trust_code: bool = False,
) -> Results:
    """Continue the run in ``out`` from its latest checkpoint up to ``episodes`` (default: the
    budget in its config.json). Ends bit-identical to an uninterrupted run of that length.
    ``backend``: as for :func:`train`; ``trust_code``: as for :func:`load_run`."""
    if backend is not None:
        return resume_on(backend, out, episodes, progress, trust_code)
    out = Path(out)
    # every check of the configuration before the lock writes anything
    plan_from_config(read_config(out, trust_code), episodes)
    with writer_lock(out):
        return _resume_here(out, episodes, progress, trust_code)


def _resume_here(out: Path, episodes: int | None, progress: bool, trust_code: bool) -> Results:
    """:func:`resume` in this process, the writer lock held."""
    plan, runs, history, cfg = load_run(out, episodes, trust_code)
    done = history[-1]["episode"]
    if plan.train.episodes < done:
        raise BiclError(
            f"--episodes {plan.train.episodes} is below the {done} episodes this run has done"
        )
    cfg["train"] = plan_config(plan)["train"]
    atomic_write_json(out / "config.json", cfg)  # the new budget, before training past the old
    shutil.rmtree(out / "tb", ignore_errors=True)  # rebuilt from the history by run_loop
    progs = programs(plan)
    with on_sigterm():
        runs, history = run_loop(plan, progs, out, runs, history, progress)
    # recorded once it has happened (an interrupted resume is not one)
    cfg["resumed"] = cfg.get("resumed", []) + [
        {
            "from_episode": done,
            "to_episode": history[-1]["episode"],
            "at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
    ]
    atomic_write_json(out / "config.json", cfg)
    return finish(plan, progs, out, runs, history, cfg)


def evaluate_run_dir(
    out: str | Path, episodes: int = 30, seed: int = 0, trust_code: bool = False
) -> dict:
    """T-Reward of every run of ``out``'s latest checkpoint: ``episodes`` decentralised
    executions each (keys from ``PRNGKey(seed)``), with its mean and 95% CI over all runs and,
    for Bi-CL per c and for a group per member (``per_c``). Writes nothing."""
    episodes = check_int("episodes", episodes, 1)
    seed = check_int("seed", seed, 0, 2**31 - 1)
    plan, runs, history, _ = load_run(out, trust_code=trust_code)

    def one(st, k):  # on the run's own environment (a group's member)
        algo = run_algorithm(plan.algo, st.env)
        return evaluate(algo.env, algo.decentralised_policy(st.algo), k, episodes)

    fn = jax.jit(jax.vmap(one))
    info = plan.run_info
    values = np.asarray(fn(runs, jax.random.split(jax.random.PRNGKey(seed), len(info))))
    res = {
        "out": str(out),
        "env": plan.env_name,
        "episode": history[-1]["episode"],
        "eval_episodes": episodes,
        "runs": [{**r, "t_reward": float(values[i])} for i, r in enumerate(info)],
        "t_reward_mean": float(values.mean()),
        "t_reward_ci95": list(bootstrap_ci(values)),
    }
    if plan.c_values or plan.members:
        res["per_c"] = [
            {
                **ident,
                "t_reward_mean": float(values[sel].mean()),
                "t_reward_ci95": list(bootstrap_ci(values[sel])),
            }
            for ident, sel in run_groups(info)
        ]
    return res


# ---- on a backend (``bicl train --backend ray``, ``--resume`` on a backend) -----------------
# A plan's runs are one compiled program, split over the devices of the process that runs it;
# a run's numbers depend on its place in that split (``docs/performance.md``), so a plan is not
# cut further: the worker runs it exactly as ``bicl train`` would here, with this machine's
# device layout, and the driver writes the run directory when the block comes back. Everything
# is validated here first; nothing is written until the result is in.


def _run(backend: Any, block: Block, label: str, total: int, progress: bool) -> BlockResult:
    """Run ``block`` on ``backend`` (started if it is not; stopping it is its owner's job)
    behind one bar, moved when the block is back."""
    bar = Progress(progress, total, label=label, unit="episodes", status=f"on {backend.name}")
    try:
        result = backend.start().run(block, name=f"bicl-train:{block.shown_as}")
        bar.update(total)
        bar.message(f"[{label}] trained on {result.host} (pid {result.pid}), {result.wall_s:.0f} s")
    finally:
        bar.close()
    return result


def _finish(out: Path, result: BlockResult, trust_code: bool):
    """Install the result and return what the in-process runner would (:class:`Results`,
    restored from the final checkpoint), or raise its divergence."""
    install_run_dir(out, result.files, result.dirs)
    if result.status == "diverged":
        raise TrainingDiverged(result.error)
    plan, runs, history, config = load_run(out, trust_code=trust_code)
    return Results(
        out=out,
        summary=read_json(out / "summary.json", "run summary"),
        rows=metric_rows(history, plan.run_info),
        config=config,
        runs=runs,
        plan=plan,
    )


def train_on(
    backend: Any,
    env: str,
    algo: str = "bicl",
    *,
    out: str | Path,
    force: bool = False,
    progress: bool = True,
    **settings: Any,
):
    """:func:`train` with the training on ``backend``: same arguments,
    same run directory, same :class:`~bicl.experiments.artifacts.Results`."""
    plan = resolve(env, algo, **settings)
    out = check_new_run_dir(out, force)
    with writer_lock(out):
        kwargs = {"env": env, "algo": algo, **settings}
        block = Block(mode="train", shown_as=str(out), kwargs=kwargs)
        result = _run(backend, block, algo, plan.train.episodes, progress)
        return _finish(out, result, trust_code=True)  # the caller named the task itself


def resume_on(
    backend: Any,
    out: str | Path,
    episodes: int | None = None,
    progress: bool = True,
    trust_code: bool = False,
):
    """:func:`resume` with the training on ``backend``."""
    out = Path(out)
    plan_from_config(read_config(out, trust_code), episodes)  # before the lock writes anything
    with writer_lock(out):
        # every check of an in-process resume
        plan, _, history, _ = load_run(out, episodes, trust_code)
        done = history[-1]["episode"]
        if plan.train.episodes < done:
            raise BiclError(
                f"--episodes {plan.train.episodes} is below the {done} episodes this run has done"
            )
        block = resume_block(out, episodes, trust_code)
        result = _run(backend, block, plan.algo_name, plan.train.episodes, progress)
        return _finish(out, result, trust_code)
