"""The training loop: the compiled programs of a plan (cached per configuration) and the chunk
loop that drives them from Python, one evaluation interval at a time, keeping the run
directory's metrics, TensorBoard events and checkpoints current.

Training is deterministic: a resumed run ends bit-identical (same ``params_sha256``) to an
uninterrupted one with the same arguments, because the same compiled chunk is applied to the
same restored state, and checkpoints hold the run's PRNG keys.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from bicl.errors import BiclError
from bicl.experiments.config import Plan, dataclass_dict, describe_run, env_summary
from bicl.experiments.progress import Progress
from bicl.experiments.rundir import Checkpoints, TensorBoard, metric_rows, run_labels, write_metrics
from bicl.rl.evaluation import rollout
from bicl.rl.trainer import init_runs, make_chunk


class TrainingDiverged(BiclError):  # noqa: N818 (reads as an event, like KeyboardInterrupt)
    """A loss (or another metric) became NaN/inf; the last good checkpoint is kept.
    ``bicl train`` prints the message on one line and exits with code 3."""


class TrainingInterrupted(KeyboardInterrupt):  # noqa: N818
    """Ctrl-C (SIGINT) or SIGTERM during training: a checkpoint of the last completed chunk was
    saved. ``str(err)`` says how to resume; ``exit_code`` is what ``bicl train`` exits with:
    130 after SIGINT, 143 after SIGTERM (128 + the signal's number, the shells' convention)."""

    def __init__(self, message: str, exit_code: int = 130):
        super().__init__(message)
        self.message = message
        self.exit_code = exit_code

    def __str__(self) -> str:
        return self.message


class Terminated(KeyboardInterrupt):  # noqa: N818
    """SIGTERM seen by :func:`on_sigterm` (what SLURM, Kubernetes and Ray send before a kill):
    handled as Ctrl-C is, with its own message and exit code."""


def _raise_terminated(signum, frame):
    # once: a second SIGTERM must not cut the checkpoint the first one asked for
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


@contextlib.contextmanager
def on_sigterm():
    """Within the block, SIGTERM raises :class:`Terminated` in the main thread (seen, like
    Ctrl-C, when a chunk hands control back to Python); elsewhere (another thread, where
    signals cannot be set) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def _how(err: BaseException) -> tuple[str, int]:
    """What stopped training, as the message says it, and the exit code."""
    return ("terminated (SIGTERM)", 143) if isinstance(err, Terminated) else ("interrupted", 130)


def interrupted_before_start(out: Path, err: BaseException | None = None) -> TrainingInterrupted:
    """The interruption of a run stopped before its first evaluation (nothing to resume)."""
    how, code = _how(err)
    return TrainingInterrupted(
        f"{how} before the first evaluation; nothing to resume in {out} (start again with --force)",
        code,
    )


# ---------------------------------------------------------------------------------------------
# compiled programs, cached per configuration (repeated train() calls in one process reuse them)


@dataclasses.dataclass(frozen=True)
class Programs:
    """The jitted functions one training needs."""

    init: Callable  # (keys, hps) -> runs
    first: Callable  # (runs, hps) -> (runs, metrics): evaluation only (episode 0)
    chunk: Callable  # (runs, hps) -> (runs, metrics): one evaluation interval
    # (one run's algo state, key) -> Rollout of decentralised execution on ``plan.env`` (run 0's)
    trajectory: Callable


_PROGRAMS: collections.OrderedDict[str, Programs] = collections.OrderedDict()
_PROGRAMS_MAX = 4


def programs(plan: Plan) -> Programs:
    """The compiled programs of ``plan`` (cached by the resolved configuration)."""
    key = json.dumps(
        [
            plan.env_name,
            env_summary(plan.env),
            # a group's init holds every run's environment: its runs must match
            [list(plan.member_names), plan.seeds, len(plan.groups)] if plan.members else [],
            plan.algo_name,
            dataclass_dict(plan.algo.cfg),
            # the budget only decides how often the chunk is called, so a resume to a longer
            # budget reuses the programs compiled for the shorter one
            {k: v for k, v in dataclass_dict(plan.train).items() if k != "episodes"},
            plan.iterations,
        ],
        sort_keys=True,
    )
    if key in _PROGRAMS:
        _PROGRAMS.move_to_end(key)
        return _PROGRAMS[key]
    algo, env = plan.algo, plan.env
    envs = plan.stacked_envs()  # None unless the runs train on a group's members
    progs = Programs(
        init=jax.jit(lambda keys, hps: init_runs(algo, keys, hps, envs)),
        first=make_chunk(algo, 0),
        chunk=make_chunk(algo, plan.iterations),
        trajectory=jax.jit(lambda st, k: rollout(env, algo.decentralised_policy(st), k)),
    )
    _PROGRAMS[key] = progs
    while len(_PROGRAMS) > _PROGRAMS_MAX:
        _PROGRAMS.popitem(last=False)
    return progs


# ---------------------------------------------------------------------------------------------
# the chunk loop


def _point(metrics: dict, wall_s: float) -> dict:
    """One evaluation point of the history: episode, wall time and per-run metric lists."""
    episode = int(np.asarray(metrics["episode"]).reshape(-1)[0])
    values = {
        k: [float(x) for x in np.asarray(v, np.float64).reshape(-1)]
        for k, v in metrics.items()
        if k != "episode"
    }
    return {"episode": episode, "wall_s": round(float(wall_s), 3), "metrics": values}


def _first_bad(point: dict) -> tuple[str, int, float] | None:
    """The first non-finite metric (losses first): (name, run, value), or None."""
    names = sorted(point["metrics"], key=lambda k: (not k.endswith("_loss"), k))
    for name in names:
        for r, v in enumerate(point["metrics"][name]):
            if not math.isfinite(v):
                return name, r, v
    return None


def _tb_values(point: dict, n_runs: int) -> list[dict]:
    return [{k: v[r] for k, v in point["metrics"].items()} for r in range(n_runs)]


def _status(point: dict) -> str:
    """The bar's (and log line's) reading of a point: mean RL- and T-Reward over the runs."""
    m = point["metrics"]
    return (
        f"RL {sum(m['rl_reward']) / len(m['rl_reward']):.2f}  "
        f"T {sum(m['t_reward']) / len(m['t_reward']):.2f}"
    )


def run_loop(
    plan: Plan, progs: Programs, out: Path, runs: Any, history: list[dict], progress: bool
) -> tuple[Any, list[dict]]:
    """Train ``runs`` from ``history``'s last point to ``plan.train.episodes`` with ``progs``,
    keeping the run directory current. Returns (runs, history).

    Raises :class:`TrainingDiverged` (after checkpointing the last good state) and
    :class:`TrainingInterrupted` (after checkpointing the last completed chunk)."""
    hps = plan.hparams()
    ckpts = Checkpoints(out / "checkpoints", plan.keep_checkpoints)
    record = ckpts.latest()
    saved_at = record["episode"] if record else None
    wall0 = history[-1]["wall_s"] if history else 0.0
    t0 = time.perf_counter()
    episodes = plan.train.episodes
    info = plan.run_info
    tb = TensorBoard(out / "tb", run_labels(info))
    for point in history:  # a resumed run's event files are rebuilt from its history
        tb.add(point["episode"], _tb_values(point, len(info)))
    if history:  # and its metrics files (a damaged one is repaired, even with nothing to train)
        write_metrics(out, metric_rows(history, info))
    label = plan.algo_name
    start = history[-1]["episode"] if history else 0
    bar = Progress(
        progress, episodes, label=label, unit="episodes", start=start, status="compiling"
    )
    good = (runs, history)

    def save(state):
        nonlocal saved_at
        r, h = state
        if h and saved_at != h[-1]["episode"]:
            ckpts.save(r, h, h[-1]["episode"])
            saved_at = h[-1]["episode"]

    try:
        while not good[1] or good[1][-1]["episode"] < episodes:
            step = progs.first if not good[1] else progs.chunk
            new_runs, metrics = step(good[0], hps)
            point = _point(jax.device_get(metrics), wall0 + time.perf_counter() - t0)
            bad = _first_bad(point)
            if bad is not None:
                save(good)
                write_metrics(out, metric_rows(good[1], info))
                name, r, value = bad
                where = (
                    f"{out / 'checkpoints'} (episode {saved_at})"
                    if saved_at is not None
                    else "none (diverged at the first evaluation)"
                )
                raise TrainingDiverged(
                    f"training diverged: {name} = {value} at episode {point['episode']} in "
                    f"{describe_run(info[r])}; last good checkpoint: {where}"
                )
            good = (new_runs, good[1] + [point])  # one assignment: Ctrl-C sees old or new
            write_metrics(out, metric_rows(good[1], info))
            tb.add(point["episode"], _tb_values(point, len(info)))
            index = len(good[1]) - 1
            if (index and index % plan.checkpoint_every == 0) or point["episode"] >= episodes:
                save(good)
            status = _status(point)
            bar.update(point["episode"], status)
            eta = bar.eta_s()
            bar.log(
                f"[{label}] episode {point['episode']}/{episodes}  {status}  "
                f"(wall {point['wall_s']:.0f}s{'' if eta is None else f'  ETA {eta:.0f}s'})"
            )
    except KeyboardInterrupt as err:
        bar.close()
        if not good[1]:
            raise interrupted_before_start(out, err) from None
        save(good)
        write_metrics(out, metric_rows(good[1], info))
        ep = good[1][-1]["episode"]
        how, code = _how(err)
        raise TrainingInterrupted(
            f"{how} at episode {ep} of {episodes}; checkpoint saved in {out}/checkpoints; "
            f"continue with: bicl train --resume {out}",
            code,
        ) from None
    finally:
        bar.close()
        tb.close()
    return good
