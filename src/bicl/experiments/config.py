"""The configuration of a training: every argument of ``train(...)`` validated and resolved into
a :class:`Plan`, the run identity, and ``config.json`` (what ``--resume`` rebuilds the plan from).

A *run* is identified by what its algorithm varies across runs (``docs/training.md``): a Bi-CL
run by (c, seed), a baseline run (an algorithm without the lower-level optimiser, hence without
the alignment penalty) by its seed alone. Runs = seeds x c-grid for Bi-CL, run
``r = ci * seeds + si`` (c-major); seed ``si`` of every ``c`` uses the same PRNG key
``split(PRNGKey(seed), seeds)[si]`` (paired comparison across c).

Nothing here writes a file: bad input is a one-line :class:`BiclError` before any output.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import math
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import flax
import jax
import jax.numpy as jnp
import optax

from bicl.algos.base import Algorithm, HParams, TrainConfig, get_algorithm
from bicl.errors import BiclError
from bicl.experiments.rundir import RUN_FORMAT, to_jsonable
from bicl.rl.trainer import stack_envs, stack_hparams
from bicl.tasks.protocol import Environment, padded_to
from bicl.tasks.registry import canonical_name, expand, is_pattern, make
from bicl.version import __version__

#: defaults of the runner's own settings (``config=`` keys next to TrainConfig and HParams)
RUNNER_DEFAULTS: dict[str, int | bool] = {
    "checkpoint_every": 5,  # evaluation points between checkpoints
    "keep_checkpoints": 2,
    # compare with the naive and random teams and the exact optimum (when known or small)
    "reference": True,
}
#: the HParams fields ``config=`` may set (``c`` has its own argument)
HPARAM_KEYS: tuple[str, ...] = ("penalty_rate", "h")
#: the c grid of a Bi-CL training given none
DEFAULT_C: tuple[float, ...] = (10.0,)


# ---------------------------------------------------------------------------------------------
# run identity


def uses_c(algo: str) -> bool:
    """Whether runs of ``algo`` are identified by (c, seed): only an algorithm with the
    lower-level optimiser has the alignment penalty c; a baseline's runs are its seeds."""
    return get_algorithm(algo).uses_optimiser


def c_grid(
    algo: str, c: float | Sequence[float] | None, *, zero_means_none: bool = True
) -> tuple[float, ...]:
    """The validated c values of a training of ``algo``: ``()`` for a baseline.

    ``None`` is Bi-CL's :data:`DEFAULT_C` and a baseline's no c. A baseline refuses any c, except
    that ``0`` (or ``[0]``) still reads as "no c" when ``zero_means_none``: callers written when
    baselines carried a dummy ``c = 0`` keep working.
    """
    if not uses_c(algo):
        if c is None or (zero_means_none and _is_zero_grid(c)):
            return ()
        raise BiclError(
            f"{algo} takes no c (--c): it trains without the lower-level optimiser, so it has no "
            "alignment penalty and its runs are identified by the seed alone"
        )
    if c is None:
        return DEFAULT_C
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
    return tuple(out)


def _is_zero_grid(c: Any) -> bool:
    values = [c] if _is_number(c) else list(c) if isinstance(c, Sequence) else None
    return values is not None and len(values) == 1 and _is_number(values[0]) and values[0] == 0


def run_groups(run_info: Sequence[dict]) -> list[tuple[dict, list[int]]]:
    """The runs grouped by their identity beyond the seed, in run order: ``({"c": c}, runs)``
    per c of a Bi-CL training, one ``({}, every run)`` for a baseline."""
    groups: dict[tuple, list[int]] = {}
    for i, info in enumerate(run_info):
        key = tuple((k, v) for k, v in info.items() if k not in ("run", "seed_index"))
        groups.setdefault(key, []).append(i)
    return [(dict(key), runs) for key, runs in groups.items()]


def describe_run(info: Mapping) -> str:
    """``run 4 (seed index 1, c=10)``; a baseline's run: ``run 1 (seed index 1)``; a group's
    run also names its environment."""
    c = f", c={info['c']:g}" if "c" in info else ""
    env = f", {info['env']}" if "env" in info else ""
    return f"run {info['run']} (seed index {info['seed_index']}{c}{env})"


# ---------------------------------------------------------------------------------------------
# the resolved plan of a training (everything validated)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A fully resolved, validated training: what ``config.json`` records."""

    env_name: str  # as given: one name, or a pattern naming a group (``graph/dense_3_10/*``)
    overrides: dict
    env: Environment  # the environment the algorithm is built on (a group's first, padded)
    algo_name: str
    algo: Algorithm
    train: TrainConfig
    c_values: tuple[float, ...]  # () for an algorithm without c
    seeds: int
    seed: int
    penalty_rate: float
    h: float
    checkpoint_every: int
    keep_checkpoints: int
    reference: bool
    config_overrides: dict
    #: a group's member names and environments (each run trains on one; ``docs/training.md``),
    #: empty for a single environment
    member_names: tuple[str, ...] = ()
    members: tuple[Environment, ...] = ()

    @property
    def envs(self) -> tuple[tuple[str, Environment], ...]:
        """(name, environment) of every environment the runs train on, in run order."""
        if self.members:
            return tuple(zip(self.member_names, self.members, strict=True))
        return ((self.env_name, self.env),)

    def stacked_envs(self) -> Environment | None:
        """Every run's own (padded) environment stacked on the run axis, or None when all
        runs share ``env`` (:func:`bicl.rl.trainer.stack_envs`)."""
        if not self.members:
            return None
        return stack_envs([e for _ in self.groups for e in self.members for _ in range(self.seeds)])

    @property
    def iterations(self) -> int:
        """Training iterations per chunk (one chunk = one evaluation interval)."""
        return self.train.eval_every // self.train.n_envs

    @property
    def groups(self) -> list[dict]:
        """The run identity beyond the seed: ``{"c": c}`` per c, or one ``{}`` (a baseline)."""
        return [{"c": c} for c in self.c_values] or [{}]

    @property
    def run_info(self) -> list[dict]:
        """``[{run, seed_index, c}]`` in run order (c-major, then a group's members, then
        seeds); a baseline's runs have no ``c``, a group's runs name their ``env``."""
        members = [{"env": name} for name in self.member_names] or [{}]
        return [
            {"run": (g * len(members) + m) * self.seeds + si, "seed_index": si, **member, **group}
            for g, group in enumerate(self.groups)
            for m, member in enumerate(members)
            for si in range(self.seeds)
        ]

    def keys(self) -> jax.Array:
        """PRNG keys [R, 2] of the runs (seed keys repeated for every c and group member)."""
        seed_keys = jax.random.split(jax.random.PRNGKey(self.seed), self.seeds)
        copies = len(self.groups) * max(len(self.members), 1)
        return jnp.concatenate([seed_keys] * copies, axis=0)

    def run_hparams(self, info: Mapping) -> dict:
        """The HParams fields of one run as JSON data (a baseline's leave c at its default,
        which no baseline reads)."""
        c = {"c": info["c"]} if "c" in info else {}
        return {**c, "penalty_rate": self.penalty_rate, "h": self.h}

    def hparams(self) -> HParams:
        """Stacked HParams [R] of the runs."""
        return stack_hparams([HParams(**self.run_hparams(r)) for r in self.run_info])


# ---------------------------------------------------------------------------------------------
# coercion and validation of config values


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


def check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    """``value`` as an int in ``[low, high]``, or a one-line BiclError naming ``name``."""
    if not _is_number(value) or not math.isfinite(value) or not float(value).is_integer():
        raise BiclError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if value < low or (high is not None and value > high):
        rng = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise BiclError(f"{name} must be {rng}, got {value}")
    return value


def _check_train(tc: TrainConfig) -> None:
    """Range checks of a TrainConfig (shapes and loop lengths come from it)."""
    check_int("n_envs", tc.n_envs, 1)
    check_int("eval_every", tc.eval_every, 1)
    check_int("eval_episodes", tc.eval_episodes, 1)
    check_int("batch_size", tc.batch_size, 1)
    check_int("buffer_size", tc.buffer_size, 1)
    check_int("warmup", tc.warmup, 0, tc.buffer_size)
    check_int("updates_per_step", tc.updates_per_step, 0)  # 0 = the learner's default
    check_int("run_batch", tc.run_batch, -1)  # -1 = all runs vmapped, 0 = auto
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


# ---------------------------------------------------------------------------------------------
# resolve


def resolve(
    env: str,
    algo: str = "bicl",
    *,
    c: float | Sequence[float] | None = None,
    seeds: int = 3,
    seed: int = 0,
    episodes: int = 6000,
    overrides: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
    algo_config: Mapping[str, Any] | None = None,
) -> Plan:
    """Validate every argument of :func:`bicl.experiments.runner.train` and build the environment
    and algorithm. Raises :class:`BiclError` (one line) on any problem; writes nothing.

    Args:
        env: environment name (``bicl.make``), e.g. ``"route/N3_M3"``.
        algo: registered algorithm name.
        c: Bi-CL's alignment-penalty scale or a list (a grid; one run per seed and c), default
            :data:`DEFAULT_C`; a baseline takes none (see :func:`c_grid`).
        seeds: runs per c; keys ``split(PRNGKey(seed), seeds)``.
        episodes: training episodes per run; a multiple of ``eval_every``.
        overrides: environment parameters (``bicl.make(env, **overrides)``).
        config: TrainConfig fields (``n_envs``, ``eval_every``, ``eval_episodes``, ``gamma``,
            ``batch_size``, ``buffer_size``, ``warmup``, ...), HParams ``penalty_rate`` and
            ``h``, the runner's ``checkpoint_every`` (evaluation points between checkpoints),
            ``keep_checkpoints`` and ``reference``, and dotted algorithm fields such as
            ``ddpg.actor_lr``.
        algo_config: (internal, used by resume) a complete nested algorithm config.
    """
    seeds = check_int("seeds", seeds, 1)
    seed = check_int("seed", seed, 0, 2**31 - 1)
    episodes = check_int("episodes", episodes, 1)
    overrides = dict(overrides or {})
    config = dict(config or {})
    if not isinstance(env, str) or not env:
        raise BiclError(f"environment name must be a non-empty string, got {env!r}")
    for key in overrides:
        if not isinstance(key, str) or not key.isidentifier():
            raise BiclError(f"environment override keys must be parameter names, got {key!r}")
    algo_cls = get_algorithm(algo)
    c_values = c_grid(algo, c)
    env = canonical_name(env)
    member_names = tuple(expand(env)) if is_pattern(env) else ()
    members = tuple(make(name, **overrides) for name in member_names)
    if members:
        stack_envs(list(members))  # a one-line BiclError if they cannot share a program
        env_obj = padded_to(members[0], members)
    else:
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
                else check_int(key, value, 1)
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
        member_names=member_names,
        members=members,
    )


# ---------------------------------------------------------------------------------------------
# config.json


def _versions() -> dict:
    return {
        "bicl": __version__,
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        # from the installed distribution: importing orbax takes a second, and only a
        # checkpoint save needs it
        "orbax_checkpoint": importlib.metadata.version("orbax-checkpoint"),
        "python": sys.version.split()[0],
    }


def plan_config(plan: Plan) -> dict:
    """The ``config.json`` content of a plan (fully resolved); a baseline's has no ``c``."""
    identity = {"c": list(plan.c_values)} if plan.c_values else {}
    return to_jsonable(
        {
            "format": RUN_FORMAT,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "versions": _versions(),
            "env": {
                "name": plan.env_name,
                "overrides": plan.overrides,
                "params": env_summary(plan.env),
                **(
                    {"members": {name: env_summary(e) for name, e in plan.envs}}
                    if plan.members
                    else {}
                ),
            },
            "algo": {"name": plan.algo_name, "config": dataclass_dict(plan.algo.cfg)},
            "train": dataclass_dict(plan.train),
            "hparams": {"penalty_rate": plan.penalty_rate, "h": plan.h},
            **identity,
            "seeds": plan.seeds,
            "seed": plan.seed,
            "runs": [{**r, "hparams": plan.run_hparams(r)} for r in plan.run_info],
            "runner": {
                "checkpoint_every": plan.checkpoint_every,
                "keep_checkpoints": plan.keep_checkpoints,
                "reference": plan.reference,
            },
            "config_overrides": plan.config_overrides,
        }
    )


#: algorithm settings added after runs were already written, with the value those runs ran
#: with: a config.json without the key gets this, not the current default
_ADDED_LATER: dict[tuple[str, str], Any] = {
    ("ddpg", "eval_actor"): "online",
    # Bi-CL's route defaults turned these on later; runs written before the keys existed
    # ran with them off (DDPGConfig's own values)
    ("ddpg", "hold_prob"): 0.0,
    ("ddpg", "hold_team"): False,
    ("ddpg", "hold_steps"): 4,
    ("ddpg", "hold_when_stuck"): False,
    ("ddpg", "late_updates_per_step"): 0,
    ("ddpg", "late_from_episode"): 3000,
    ("ddpg", "stop_band"): 0.0,
    ("ddpg", "stop_band_episodes"): 0,
    ("ddpg", "velocity_margin"): 0.0,
    # the graph upper level's falling learning rate came later still
    ("qmix", "lr_end"): 1.0,
}


def _with_settings_added_later(algo_config: Any) -> Any:
    if not isinstance(algo_config, dict):
        return algo_config
    out = dict(algo_config)
    for (section, key), then in _ADDED_LATER.items():
        if isinstance(out.get(section), dict) and key not in out[section]:
            out[section] = {**out[section], key: then}
    return out


class UntrustedCode(BiclError):
    """A run directory names a user task, whose code would run to rebuild it."""


def check_trusted(cfg: dict, where: Any, trust_code: bool) -> None:
    """Refuse a ``config.json`` that names a user task (``FILE.py:FACTORY`` or
    ``module:FACTORY``: building it imports and calls that code) unless ``trust_code``; the
    built-in task names run nothing the file names."""
    name = cfg.get("env", {}).get("name") if isinstance(cfg.get("env"), dict) else None
    if trust_code or not isinstance(name, str) or ":" not in name:
        return
    where_code, _, factory = name.rpartition(":")
    raise UntrustedCode(
        f"{where} names the user task {name!r}: loading it would run {factory}() from "
        f"{where_code}; pass --trust-code (trust_code=True) if you trust that code"
    )


def plan_from_config(cfg: dict, episodes: int | None = None) -> Plan:
    """Rebuild the plan a ``config.json`` describes (optionally with a new episode budget).
    The caller has checked the file with :func:`check_trusted`.

    The algorithm config comes from the file, not from the current defaults, so a resumed run
    keeps its hyper-parameters even if the defaults changed since (a setting added after the
    file was written takes the value such runs ran with, ``_ADDED_LATER``).
    """
    if not isinstance(cfg, dict):
        raise BiclError(f"config.json holds a {type(cfg).__name__}, not a run configuration")
    try:
        train = dict(cfg["train"])
        stored = train.pop("episodes")
        budget = stored if episodes is None else episodes
        config = {**train, **cfg["hparams"], **cfg.get("runner", {})}
        plan = resolve(
            cfg["env"]["name"],
            cfg["algo"]["name"],
            c=cfg.get("c"),
            seeds=cfg["seeds"],
            seed=cfg["seed"],
            episodes=budget,
            overrides=cfg["env"]["overrides"],
            config=config,
            algo_config=_with_settings_added_later(cfg["algo"]["config"]),
        )
        plan = dataclasses.replace(plan, config_overrides=dict(cfg.get("config_overrides", {})))
        members_then = cfg["env"].get("members")
        params_then = cfg["env"]["params"]
    except BiclError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
        # a file edited by hand or damaged: say which entry, on one line
        what = f"no entry {err}" if isinstance(err, KeyError) else str(err).splitlines()[0]
        raise BiclError(f"config.json is missing or has a malformed entry: {what}") from None
    members_now = {name: env_summary(e) for name, e in plan.envs} if plan.members else None
    if env_summary(plan.env) != params_then or members_now != members_then:
        raise BiclError(
            f"environment {plan.env_name} now builds different parameters than when this run "
            "started (its preset changed); cannot continue it bit-identically"
        )
    return plan
