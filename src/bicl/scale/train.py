"""``bicl train --backend ray`` and ``--resume`` on a backend: the whole plan as one block.

A plan's runs are one compiled program, split over the devices of the process that runs it;
a run's numbers depend on its place in that split (``docs/performance.md``), so a plan is not
cut further: the worker runs it exactly as ``bicl train`` would here, with this machine's
device layout, and the driver writes the run directory when the block comes back. Everything
is validated here first; nothing is written until the result is in.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bicl.errors import BiclError
from bicl.progress import Progress
from bicl.scale.blocks import Block, BlockResult, install_run_dir, resume_block
from bicl.training.config import resolve
from bicl.training.rundir import check_new_run_dir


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


def _finish(out: Path, result: BlockResult):
    """Install the result and return what the in-process runner would (:class:`Results`,
    restored from the final checkpoint), or raise its divergence."""
    from bicl.training.artifacts import Results
    from bicl.training.rundir import metric_rows, read_json
    from bicl.training.runner import TrainingDiverged, load_run

    install_run_dir(out, result.files, result.dirs)
    if result.status == "diverged":
        raise TrainingDiverged(result.error)
    plan, runs, history, config = load_run(out)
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
    """:func:`bicl.training.runner.train` with the training on ``backend``: same arguments,
    same run directory, same :class:`~bicl.training.artifacts.Results`."""
    plan = resolve(env, algo, **settings)
    out = check_new_run_dir(out, force)
    kwargs = {"env": env, "algo": algo, **settings}
    block = Block(mode="train", shown_as=str(out), kwargs=kwargs)
    result = _run(backend, block, algo, plan.train.episodes, progress)
    return _finish(out, result)


def resume_on(backend: Any, out: str | Path, episodes: int | None = None, progress: bool = True):
    """:func:`bicl.training.runner.resume` with the training on ``backend``."""
    from bicl.training.runner import load_run

    out = Path(out)
    plan, _, history, _ = load_run(out, episodes)  # every check of an in-process resume
    done = history[-1]["episode"]
    if plan.train.episodes < done:
        raise BiclError(
            f"--episodes {plan.train.episodes} is below the {done} episodes this run has done"
        )
    block = resume_block(out, episodes)
    result = _run(backend, block, plan.algo_name, plan.train.episodes, progress)
    return _finish(out, result)
