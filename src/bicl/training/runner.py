"""The imperative shell of training: ``train(...)`` / ``resume(...)`` drive the vmapped chunk
program of :mod:`bicl.training.trainer` from Python, one evaluation interval at a time, and keep
a run directory (:mod:`bicl.training.rundir`) up to date.

A *run* is one (seed, c) pair; runs = seeds x c-grid, run ``r = ci * seeds + si`` (c-major), and
seed ``si`` of every ``c`` uses the same PRNG key ``split(PRNGKey(seed), seeds)[si]`` (paired
comparison across c). All runs share one compiled program.

Every input is validated before anything is written. Training is deterministic: a resumed run
ends bit-identical (same ``params_sha256``) to an uninterrupted one with the same arguments,
because the same compiled chunk is applied to the same restored state, and checkpoints hold the
run's PRNG keys.
"""

from __future__ import annotations

import collections
import dataclasses
import datetime
import json
import math
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from bicl.errors import BiclError

#: defaults of the runner's own settings (``config=`` keys next to TrainConfig and HParams)
RUNNER_DEFAULTS: dict[str, int | bool] = {
    "checkpoint_every": 5,  # evaluation points between checkpoints
    "keep_checkpoints": 2,
    # compare with the naive and random teams and the exact optimum (when known or small)
    "reference": True,
}
#: the HParams fields ``config=`` may set (``c`` has its own argument)
HPARAM_KEYS: tuple[str, ...] = ("penalty_rate", "h")


class TrainingDiverged(BiclError):  # noqa: N818 (reads as an event, like KeyboardInterrupt)
    """A loss (or another metric) became NaN/inf; the last good checkpoint is kept.
    ``bicl train`` prints the message on one line and exits with code 3."""


class TrainingInterrupted(KeyboardInterrupt):  # noqa: N818
    """Ctrl-C during training: a checkpoint of the last completed chunk was saved.
    ``str(err)`` says how to resume; ``bicl train`` exits with code 130."""

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


# ---------------------------------------------------------------------------------------------
# the resolved plan of a training (everything validated)


@dataclasses.dataclass
class Plan:
    """A fully resolved, validated training: what ``config.json`` records."""

    env_name: str
    overrides: dict
    env: Any
    algo_name: str
    algo: Any
    train: Any  # TrainConfig
    c_values: list[float]
    seeds: int
    seed: int
    penalty_rate: float
    h: float
    checkpoint_every: int
    keep_checkpoints: int
    reference: bool
    config_overrides: dict

    @property
    def iterations(self) -> int:
        """Training iterations per chunk (one chunk = one evaluation interval)."""
        return self.train.eval_every // self.train.n_envs

    @property
    def run_info(self) -> list[dict]:
        """``[{run, seed_index, c}]`` in run order (c-major)."""
        return [
            {"run": ci * self.seeds + si, "seed_index": si, "c": c}
            for ci, c in enumerate(self.c_values)
            for si in range(self.seeds)
        ]

    def keys(self):
        """PRNG keys [R, 2] of the runs (seed keys repeated for every c)."""
        import jax
        import jax.numpy as jnp

        seed_keys = jax.random.split(jax.random.PRNGKey(self.seed), self.seeds)
        return jnp.concatenate([seed_keys] * len(self.c_values), axis=0)

    def hparams(self):
        """Stacked HParams [R] of the runs."""
        from bicl.algos.base import HParams
        from bicl.training.trainer import stack_hparams

        return stack_hparams(
            [HParams(c=r["c"], penalty_rate=self.penalty_rate, h=self.h) for r in self.run_info]
        )


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _coerce(name: str, value: Any, current: Any) -> Any:
    """``value`` converted to the type of the field's ``current`` value, or a BiclError."""
    if dataclasses.is_dataclass(current):
        if not isinstance(value, Mapping):
            raise BiclError(f"{name} must be a mapping of its fields, got {value!r}")
        return _apply_fields(name, current, value)
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise BiclError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(current, int):
        if not _is_number(value) or not math.isfinite(value) or not float(value).is_integer():
            raise BiclError(f"{name} must be an integer, got {value!r}")
        return int(value)
    if isinstance(current, float):
        if not _is_number(value) or not math.isfinite(value):
            raise BiclError(f"{name} must be a finite number, got {value!r}")
        return float(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise BiclError(f"{name} must be a string, got {value!r}")
        return value
    if isinstance(current, tuple):
        if not isinstance(value, list | tuple):
            raise BiclError(f"{name} must be a list, got {value!r}")
        proto = current[0] if current else None
        return tuple(
            v if proto is None else _coerce(f"{name}[{i}]", v, proto) for i, v in enumerate(value)
        )
    return value


def _apply_fields(prefix: str, cfg: Any, values: Mapping) -> Any:
    """``cfg`` (a dataclass) with ``values`` (field -> value, nested mappings allowed) applied."""
    names = {f.name for f in dataclasses.fields(cfg)}
    changes = {}
    for key, value in values.items():
        if key not in names:
            where = f"{prefix}." if prefix else ""
            raise BiclError(f"unknown field {where}{key}; known: {', '.join(sorted(names))}")
        changes[key] = _coerce(f"{prefix}.{key}" if prefix else key, value, getattr(cfg, key))
    return dataclasses.replace(cfg, **changes)


def _set_dotted(cfg: Any, dotted: str, value: Any) -> Any:
    """``cfg`` with the field at dotted path ``a.b.c`` set to ``value`` (type-checked)."""
    head, _, rest = dotted.partition(".")
    names = {f.name for f in dataclasses.fields(cfg)}
    if head not in names:
        raise KeyError(head)
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise KeyError(dotted)
        return dataclasses.replace(cfg, **{head: _set_dotted(current, rest, value)})
    return dataclasses.replace(cfg, **{head: _coerce(dotted, value, current)})


def _dotted_fields(cfg: Any, prefix: str = "") -> list[str]:
    out = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out += _dotted_fields(v, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def dataclass_dict(cfg: Any) -> dict:
    """A (nested) dataclass as plain JSON-ready data (tuples become lists)."""
    from bicl.training.rundir import to_jsonable

    return to_jsonable(
        {
            f.name: dataclass_dict(getattr(cfg, f.name))
            if dataclasses.is_dataclass(getattr(cfg, f.name))
            else getattr(cfg, f.name)
            for f in dataclasses.fields(cfg)
        }
    )


def env_summary(env: Any) -> dict:
    """The environment's resolved parameters as JSON data (every field of ``env.params``)."""
    from bicl.training.rundir import to_jsonable

    params = getattr(env, "params", None)
    if params is None or not dataclasses.is_dataclass(params):
        params = env  # a task without a params record: its own fields (a flax dataclass)
    if not dataclasses.is_dataclass(params):
        return {"n_robots": env.n_robots, "n_guards": env.n_guards, "max_steps": env.max_steps}
    return json.loads(
        json.dumps(
            to_jsonable({f.name: getattr(params, f.name) for f in dataclasses.fields(params)})
        )
    )


def _check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if not _is_number(value) or not math.isfinite(value) or not float(value).is_integer():
        raise BiclError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        rng = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise BiclError(f"{name} must be {rng}, got {value}")
    return value


def _check_train(tc: Any) -> None:
    """Range checks of a TrainConfig (shapes and loop lengths come from it)."""
    _check_int("n_envs", tc.n_envs, 1)
    _check_int("eval_every", tc.eval_every, 1)
    _check_int("eval_episodes", tc.eval_episodes, 1)
    _check_int("batch_size", tc.batch_size, 1)
    _check_int("buffer_size", tc.buffer_size, 1)
    _check_int("warmup", tc.warmup, 0, tc.buffer_size)
    _check_int("updates_per_step", tc.updates_per_step, 0)  # 0 = the learner's default
    _check_int("run_batch", tc.run_batch, -1)  # -1 = all runs vmapped, 0 = auto
    if not 0.0 < tc.gamma <= 1.0:
        raise BiclError(f"gamma must be in (0, 1], got {tc.gamma}")
    if tc.eval_every % tc.n_envs:
        raise BiclError(
            f"eval_every ({tc.eval_every}) must be a multiple of n_envs ({tc.n_envs}): "
            "each iteration runs n_envs episodes"
        )
    if tc.episodes % tc.eval_every:
        lo = tc.episodes // tc.eval_every * tc.eval_every
        hint = f"{lo} or {lo + tc.eval_every}" if lo else str(tc.eval_every)
        raise BiclError(
            f"episodes ({tc.episodes}) must be a multiple of eval_every ({tc.eval_every}); "
            f"e.g. {hint}"
        )


def _c_list(c: float | Sequence[float]) -> list[float]:
    values = [c] if _is_number(c) else list(c) if isinstance(c, Sequence) else [c]
    if not values:
        raise BiclError("give at least one c value")
    out = []
    for v in values:
        if not _is_number(v) or not math.isfinite(v):
            raise BiclError(f"c must be a finite number, got {v!r}")
        if v < 0:
            raise BiclError(f"c must be >= 0, got {v:g}")
        out.append(float(v))
    if len(set(out)) != len(out):
        raise BiclError(f"c values repeat: {', '.join(f'{v:g}' for v in out)}")
    return out


def resolve(
    env: str,
    algo: str = "bicl",
    *,
    c: float | Sequence[float] = 10.0,
    seeds: int = 3,
    seed: int = 0,
    episodes: int = 6000,
    overrides: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
    algo_config: Mapping[str, Any] | None = None,
) -> Plan:
    """Validate every argument of :func:`train` and build the environment and algorithm.

    ``config`` keys: TrainConfig fields (``n_envs``, ``eval_every``, ``eval_episodes``,
    ``gamma``, ``batch_size``, ``buffer_size``, ``warmup``), HParams ``penalty_rate`` and ``h``,
    the runner's ``checkpoint_every`` (evaluation points between checkpoints) and
    ``keep_checkpoints``, and dotted algorithm fields such as ``ddpg.actor_lr``.
    ``algo_config`` (internal, used by resume) is a complete nested algorithm config.
    Raises :class:`BiclError` (one line) on any problem; writes nothing.
    """
    from bicl.algos.base import HParams, TrainConfig, get_algorithm
    from bicl.envs.registry import canonical_name, make

    c_values = _c_list(c)
    seeds = _check_int("seeds", seeds, 1)
    seed = _check_int("seed", seed, 0, 2**31 - 1)
    episodes = _check_int("episodes", episodes, 1)
    overrides = dict(overrides or {})
    config = dict(config or {})
    if not isinstance(env, str) or not env:
        raise BiclError(f"environment name must be a non-empty string, got {env!r}")
    for key in overrides:
        if not isinstance(key, str) or not key.isidentifier():
            raise BiclError(f"environment override keys must be parameter names, got {key!r}")
    algo_cls = get_algorithm(algo)
    env = canonical_name(env)
    env_obj = make(env, **overrides)

    train_names = [f.name for f in dataclasses.fields(TrainConfig) if f.name != "episodes"]
    tc = TrainConfig(episodes=episodes)
    hp = HParams()
    runner = dict(RUNNER_DEFAULTS)
    cfg = algo_cls.config_cls()
    if algo_config is not None:
        cfg = _apply_fields("", cfg, algo_config)
    hp_values = {"penalty_rate": hp.penalty_rate, "h": hp.h}
    for key, value in config.items():
        if not isinstance(key, str):
            raise BiclError(f"--config keys must be names, got {key!r}")
        if key in ("episodes", "c", "seeds", "seed"):
            raise BiclError(f"{key} has its own argument (--{key}); not a --config key")
        if key in train_names:
            tc = dataclasses.replace(tc, **{key: _coerce(key, value, getattr(tc, key))})
        elif key in HPARAM_KEYS:
            hp_values[key] = _coerce(key, value, float(hp_values[key]))
        elif key in RUNNER_DEFAULTS:
            default = RUNNER_DEFAULTS[key]
            runner[key] = (
                _coerce(key, value, default)
                if isinstance(default, bool)
                else _check_int(key, value, 1)
            )
        else:
            try:
                cfg = _set_dotted(cfg, key, value)
            except KeyError:
                groups = sorted(
                    {k.split(".")[0] + (".*" if "." in k else "") for k in _dotted_fields(cfg)}
                )
                known = train_names + list(HPARAM_KEYS) + list(RUNNER_DEFAULTS)
                raise BiclError(
                    f"unknown --config key {key!r}; known: {', '.join(known)}, and {algo} "
                    f"fields {', '.join(groups)} (see config.json of a run)"
                ) from None
    _check_train(tc)
    if hp_values["penalty_rate"] < 0:
        raise BiclError(f"penalty_rate must be >= 0, got {hp_values['penalty_rate']:g}")
    try:
        algo_obj = algo_cls(env_obj, tc, cfg)
    except BiclError:
        raise
    except (ValueError, TypeError, AssertionError) as err:
        raise BiclError(f"invalid {algo} configuration: {err}") from None
    return Plan(
        env_name=env,
        overrides=overrides,
        env=env_obj,
        algo_name=algo,
        algo=algo_obj,
        train=tc,
        c_values=c_values,
        seeds=seeds,
        seed=seed,
        penalty_rate=float(hp_values["penalty_rate"]),
        h=float(hp_values["h"]),
        checkpoint_every=runner["checkpoint_every"],
        keep_checkpoints=runner["keep_checkpoints"],
        reference=runner["reference"],
        config_overrides=config,
    )


def _versions() -> dict:
    import flax
    import jax
    import optax
    import orbax.checkpoint as ocp

    import bicl

    return {
        "bicl": bicl.__version__,
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "orbax_checkpoint": getattr(ocp, "__version__", "unknown"),
        "python": sys.version.split()[0],
    }


def plan_config(plan: Plan) -> dict:
    """The ``config.json`` content of a plan (fully resolved)."""
    from bicl.training.rundir import RUN_FORMAT, to_jsonable

    return to_jsonable(
        {
            "format": RUN_FORMAT,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "versions": _versions(),
            "env": {
                "name": plan.env_name,
                "overrides": plan.overrides,
                "params": env_summary(plan.env),
            },
            "algo": {"name": plan.algo_name, "config": dataclass_dict(plan.algo.cfg)},
            "train": dataclass_dict(plan.train),
            "hparams": {"penalty_rate": plan.penalty_rate, "h": plan.h},
            "c": plan.c_values,
            "seeds": plan.seeds,
            "seed": plan.seed,
            "runs": [
                {**r, "hparams": {"c": r["c"], "penalty_rate": plan.penalty_rate, "h": plan.h}}
                for r in plan.run_info
            ],
            "runner": {
                "checkpoint_every": plan.checkpoint_every,
                "keep_checkpoints": plan.keep_checkpoints,
                "reference": plan.reference,
            },
            "config_overrides": plan.config_overrides,
        }
    )


def plan_from_config(cfg: dict, episodes: int | None = None) -> Plan:
    """Rebuild the plan a ``config.json`` describes (optionally with a new episode budget).

    The algorithm config comes from the file, not from the current defaults, so a resumed run
    keeps its hyper-parameters even if the defaults changed since.
    """
    try:
        train = dict(cfg["train"])
        stored = train.pop("episodes")
        budget = stored if episodes is None else episodes
        config = {**train, **cfg["hparams"], **cfg.get("runner", {})}
        plan = resolve(
            cfg["env"]["name"],
            cfg["algo"]["name"],
            c=cfg["c"],
            seeds=cfg["seeds"],
            seed=cfg["seed"],
            episodes=budget,
            overrides=cfg["env"]["overrides"],
            config=config,
            algo_config=cfg["algo"]["config"],
        )
    except (KeyError, TypeError) as err:
        raise BiclError(f"config.json is missing or has a malformed entry: {err}") from None
    plan.config_overrides = cfg.get("config_overrides", {})
    if env_summary(plan.env) != cfg["env"]["params"]:
        raise BiclError(
            f"environment {plan.env_name} now builds different parameters than when this run "
            "started (its preset changed); cannot continue it bit-identically"
        )
    return plan


# ---------------------------------------------------------------------------------------------
# compiled programs, cached per configuration (repeated train() calls in one process reuse them)


@dataclasses.dataclass
class Programs:
    """The jitted functions one training needs."""

    init: Callable  # (keys, hps) -> runs
    first: Callable  # (runs, hps) -> (runs, metrics): evaluation only (episode 0)
    chunk: Callable  # (runs, hps) -> (runs, metrics): one evaluation interval
    trajectory: Callable  # (one run's algo state, key) -> Rollout of decentralised execution


_PROGRAMS: collections.OrderedDict[str, Programs] = collections.OrderedDict()
_PROGRAMS_MAX = 4


def programs(plan: Plan) -> Programs:
    """The compiled programs of ``plan`` (cached by the resolved configuration)."""
    import jax

    from bicl.training.trainer import init_runs, make_chunk

    key = json.dumps(
        [
            plan.env_name,
            env_summary(plan.env),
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
    from bicl.evaluation import rollout

    algo, env = plan.algo, plan.env
    progs = Programs(
        init=jax.jit(lambda keys, hps: init_runs(algo, keys, hps)),
        first=make_chunk(algo, 0),
        chunk=make_chunk(algo, plan.iterations),
        trajectory=jax.jit(lambda st, k: rollout(env, algo.decentralised_policy(st), k)),
    )
    _PROGRAMS[key] = progs
    while len(_PROGRAMS) > _PROGRAMS_MAX:
        _PROGRAMS.popitem(last=False)
    return progs


# ---------------------------------------------------------------------------------------------
# results


@dataclasses.dataclass
class Results:
    """What :func:`train` and :func:`resume` return."""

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


def metric_rows(history: Sequence[dict], run_info: Sequence[dict]) -> list[dict]:
    """One row per evaluation point per run from the history."""
    rows = []
    for point in history:
        for r, info in enumerate(run_info):
            row = {**info, "episode": int(point["episode"])}
            row.update({k: v[r] for k, v in point["metrics"].items() if k != "episode"})
            row["wall_s"] = point["wall_s"]
            rows.append(row)
    return rows


def _point(metrics: dict, wall_s: float) -> dict:
    import numpy as np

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


class _Progress:
    """Rich progress bar on a terminal, plain log lines otherwise, nothing if disabled."""

    def __init__(self, enabled: bool, total: int, start: int, label: str):
        from rich.console import Console

        self.console = Console(stderr=True)
        self.mode = "off" if not enabled else ("bar" if self.console.is_terminal else "log")
        self.total, self.label = total, label
        self.marks: list[tuple[float, int]] = []  # (time, episode) of each update
        self.bar = None
        if self.mode == "bar":
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("episodes"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
                console=self.console,
            )
            self.task = self.bar.add_task(label, total=total, completed=start, info="compiling")
            self.bar.start()

    def update(self, episode: int, point: dict) -> None:
        m = point["metrics"]
        info = (
            f"RL {sum(m['rl_reward']) / len(m['rl_reward']):.2f}  "
            f"T {sum(m['t_reward']) / len(m['t_reward']):.2f}"
        )
        self.marks.append((time.perf_counter(), episode))
        if self.mode == "bar":
            self.bar.update(self.task, completed=episode, info=info)
        elif self.mode == "log":
            # rate from the second mark on: the first intervals include compilation
            marks = self.marks[1:] if len(self.marks) > 2 else self.marks[-2:]
            eta = ""
            if len(marks) >= 2 and marks[-1][1] > marks[0][1] and episode < self.total:
                rate = (marks[-1][0] - marks[0][0]) / (marks[-1][1] - marks[0][1])
                eta = f"  ETA {rate * (self.total - episode):.0f}s"
            self.console.print(
                f"[{self.label}] episode {episode}/{self.total}  {info}  "
                f"(wall {point['wall_s']:.0f}s{eta})",
                highlight=False,
                markup=False,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


def _loop(plan: Plan, out: Path, runs: Any, history: list[dict], progress: bool) -> tuple:
    """Train ``runs`` from ``history``'s last point to ``plan.train.episodes``, keeping the run
    directory current. Returns (runs, history)."""
    import jax

    from bicl.training.rundir import Checkpoints, TensorBoard, run_labels, write_metrics

    progs = programs(plan)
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
    bar = _Progress(progress, episodes, history[-1]["episode"] if history else 0, plan.algo_name)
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
                    f"training diverged: {name} = {value} at episode {point['episode']} in run "
                    f"{r} (seed index {info[r]['seed_index']}, c={info[r]['c']:g}); "
                    f"last good checkpoint: {where}"
                )
            good = (new_runs, good[1] + [point])  # one assignment: Ctrl-C sees old or new
            write_metrics(out, metric_rows(good[1], info))
            tb.add(point["episode"], _tb_values(point, len(info)))
            index = len(good[1]) - 1
            if (index and index % plan.checkpoint_every == 0) or point["episode"] >= episodes:
                save(good)
            bar.update(point["episode"], point)
    except KeyboardInterrupt:
        bar.close()
        if not good[1]:
            raise TrainingInterrupted(
                f"interrupted before the first evaluation; nothing to resume in {out} "
                "(start again with --force)"
            ) from None
        save(good)
        write_metrics(out, metric_rows(good[1], info))
        ep = good[1][-1]["episode"]
        raise TrainingInterrupted(
            f"interrupted at episode {ep} of {episodes}; checkpoint saved in {out}/checkpoints; "
            f"continue with: bicl train --resume {out}"
        ) from None
    finally:
        bar.close()
        tb.close()
    return good


def _tb_values(point: dict, n_runs: int) -> list[dict]:
    return [{k: v[r] for k, v in point["metrics"].items()} for r in range(n_runs)]


def _reference(plan: Plan) -> dict | None:
    """Naive and random team returns on the run's environment (``bicl.reference``), over
    ``eval_episodes`` episodes, and the exact optimum where known or small; None when disabled.
    ``naive`` is None when the task defines no naive team."""
    import jax

    if not plan.reference:
        return None
    from bicl.optimum import QUICK_LIMITS, optimum_return
    from bicl.reference import reference

    n = plan.train.eval_episodes
    refs = reference(plan.env, jax.random.PRNGKey(plan.seed), n, optimum=False)
    return {
        "naive": refs["naive"],
        "naive_option": refs["naive_option"],
        "random": float(refs["random"]),
        "episodes": n,
        # the shipped table, else computed only when small (a training never waits hours)
        "optimum": optimum_return(plan.env, **QUICK_LIMITS),
    }


def _finish(plan: Plan, out: Path, runs: Any, history: list[dict], config: dict) -> Results:
    """Hash the parameters, draw the plots, write summary.json and report.md."""
    import jax
    import numpy as np

    from bicl import plots
    from bicl.training import report
    from bicl.training.rundir import atomic_write_json

    sha = report.params_sha256(jax.device_get(plan.algo.parameters(runs.algo)))
    refs = _reference(plan)
    drawn = {}
    rl, t = report.curves(history, "rl_reward"), report.curves(history, "t_reward")
    episodes = np.asarray([p["episode"] for p in history])
    cs = [r["c"] for r in plan.run_info]
    plots.plot_training_curves(
        episodes,
        rl,
        t,
        cs,
        out / "plots" / "curves.png",
        title=f"{plan.algo_name} on {plan.env_name}: RL-Reward (solid), T-Reward (dashed)",
        # the random team is usually far below and would flatten the curves: report.md has it
        references=None if refs is None or refs["naive"] is None else {"naive team": refs["naive"]},
    )
    drawn["Learning curves"] = "plots/curves.png"
    first = jax.tree.map(lambda a: np.asarray(a)[0], jax.device_get(runs.algo))
    ro = programs(plan).trajectory(first, jax.random.PRNGKey(plan.seed))
    ro = jax.device_get(ro)
    what = f"run 0 (seed index 0, c={cs[0]:g}), episode {history[-1]['episode']}"
    title = f"decentralised execution of {what}: return {float(ro.ret):.2f}"
    execution = out / "plots" / "execution.png"
    heading = plan.env.plot_execution(ro, execution, title)
    if heading is not None:
        drawn[heading] = f"plots/{execution.name}"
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
    from bicl.envs.protocol import Environment

    # the optional task capabilities this run could not use (docs/protocol.md)
    summary["absent"] = [
        what
        for what, missing in (
            ("naive team (n_naive_options)", not plan.env.has_naive_team),
            ("exact optimum (exact_space)", type(plan.env).exact_space is Environment.exact_space),
            ("execution plot (plot_execution)", heading is None),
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


# ---------------------------------------------------------------------------------------------
# public API


def train(
    env: str,
    algo: str = "bicl",
    *,
    out: str | Path,
    c: float | Sequence[float] = 10.0,
    seeds: int = 3,
    seed: int = 0,
    episodes: int = 6000,
    overrides: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
    force: bool = False,
    progress: bool = True,
) -> Results:
    """Train ``algo`` on ``env`` for every (seed, c) pair in one vmapped program.

    Args:
        env: environment name (``bicl.make``), e.g. ``"route/N3_M3"``.
        algo: registered algorithm name.
        out: run directory; must be new or empty unless ``force`` (then the entries a previous
            run left there are removed first).
        c: one alignment-penalty scale or a list (a grid; one run per seed and c).
        seeds: runs per c; keys ``split(PRNGKey(seed), seeds)``.
        episodes: training episodes per run; a multiple of ``eval_every``.
        overrides: environment parameters (``bicl.make(env, **overrides)``).
        config: TrainConfig / HParams / runner / dotted algorithm fields, see :func:`resolve`.
        progress: a progress bar on a terminal (log lines otherwise); False: silent.

    Raises:
        BiclError: bad input (nothing written).
        TrainingDiverged: a NaN/inf metric; the last good checkpoint is kept.
        TrainingInterrupted: Ctrl-C; a checkpoint of the last completed chunk is saved.
    """
    from bicl.training.rundir import atomic_write_json, check_new_run_dir, prepare_run_dir

    plan = resolve(
        env,
        algo,
        c=c,
        seeds=seeds,
        seed=seed,
        episodes=episodes,
        overrides=overrides,
        config=config,
    )
    out = check_new_run_dir(out, force)
    config_json = plan_config(plan)
    prepare_run_dir(out)
    atomic_write_json(out / "config.json", config_json)
    try:
        runs = programs(plan).init(plan.keys(), plan.hparams())
    except KeyboardInterrupt:
        raise TrainingInterrupted(
            f"interrupted before the first evaluation; nothing to resume in {out} "
            "(start again with --force)"
        ) from None
    runs, history = _loop(plan, out, runs, [], progress)
    return _finish(plan, out, runs, history, config_json)


def load_run(out: str | Path, episodes: int | None = None) -> tuple[Plan, Any, list, dict]:
    """Plan, restored runs, metrics history and checkpoint record of a run directory."""
    import jax

    from bicl.training.rundir import Checkpoints, check_format, read_json

    out = Path(out)
    if not out.is_dir():
        raise BiclError(f"run directory {out} does not exist")
    cfg = read_json(out / "config.json", "run configuration (is this a bicl run directory?)")
    check_format(cfg, out)
    plan = plan_from_config(cfg, episodes)
    ckpts = Checkpoints(out / "checkpoints", plan.keep_checkpoints)
    if ckpts.latest() is None:
        raise BiclError(f"{out} has no checkpoint yet (the run stopped before its first one)")
    progs = programs(plan)
    target = jax.eval_shape(progs.init, plan.keys(), plan.hparams())
    runs, history, record = ckpts.restore(target)
    if not history or history[-1]["episode"] != record["episode"]:
        raise BiclError(f"checkpoint {record['name']} in {out} is inconsistent with its history")
    return plan, runs, history, cfg


def resume(out: str | Path, episodes: int | None = None, progress: bool = True) -> Results:
    """Continue the run in ``out`` from its latest checkpoint up to ``episodes`` (default: the
    budget in its config.json). Ends bit-identical to an uninterrupted run of that length."""
    from bicl.training.rundir import atomic_write_json

    out = Path(out)
    plan, runs, history, cfg = load_run(out, episodes)
    done = history[-1]["episode"]
    if plan.train.episodes < done:
        raise BiclError(
            f"--episodes {plan.train.episodes} is below the {done} episodes this run has done"
        )
    cfg["train"] = plan_config(plan)["train"]
    cfg["resumed"] = cfg.get("resumed", []) + [
        {
            "from_episode": done,
            "to_episode": plan.train.episodes,
            "at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
    ]
    atomic_write_json(out / "config.json", cfg)
    shutil.rmtree(out / "tb", ignore_errors=True)  # rebuilt from the history by _loop
    runs, history = _loop(plan, out, runs, history, progress)
    return _finish(plan, out, runs, history, cfg)


def evaluate_run_dir(out: str | Path, episodes: int = 30, seed: int = 0) -> dict:
    """T-Reward of every run of ``out``'s latest checkpoint: ``episodes`` decentralised
    executions each (keys from ``PRNGKey(seed)``). Writes nothing."""
    import jax
    import numpy as np

    from bicl.evaluation import evaluate
    from bicl.stats import bootstrap_ci

    episodes = _check_int("episodes", episodes, 1)
    seed = _check_int("seed", seed, 0, 2**31 - 1)
    plan, runs, history, _ = load_run(out)
    algo, env = plan.algo, plan.env
    fn = jax.jit(
        jax.vmap(lambda st, k: evaluate(env, algo.decentralised_policy(st.algo), k, episodes))
    )
    info = plan.run_info
    values = np.asarray(fn(runs, jax.random.split(jax.random.PRNGKey(seed), len(info))))
    per_c = []
    for c in plan.c_values:
        sel = np.asarray([r["c"] == c for r in info])
        per_c.append(
            {
                "c": c,
                "t_reward_mean": float(values[sel].mean()),
                "t_reward_ci95": list(bootstrap_ci(values[sel])),
            }
        )
    return {
        "out": str(out),
        "env": plan.env_name,
        "episode": history[-1]["episode"],
        "eval_episodes": episodes,
        "runs": [{**r, "t_reward": float(values[i])} for i, r in enumerate(info)],
        "t_reward_mean": float(values.mean()),
        "per_c": per_c,
    }
