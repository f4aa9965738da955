"""Per-environment numbers beside the training: the exact optimum, the naive and random reference
teams and the env throughput, cached in ``OUT/extras.json``.

The grid driver (:func:`bicl.reproduce.reproduce`) computes them with :func:`compute_extras`
for the cells that have results and hands them to the report, which only reads them
(:func:`load_extras` when none are handed in).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bicl.analysis.optimum import optimum_return
from bicl.analysis.reference import naive_team_return, random_team_return
from bicl.analysis.throughput import bench_env, reference_env
from bicl.experiments.rundir import atomic_write_json
from bicl.experiments.runner import env_summary
from bicl.reproduce.experiments import Cell
from bicl.tasks.registry import make


def extras_key(cell: Cell) -> str:
    """The key of a cell's environment in ``extras.json``: its name, plus its overrides."""
    if not cell.overrides:
        return cell.env
    return f"{cell.env} {json.dumps(dict(cell.overrides), sort_keys=True)}"


def load_extras(out: Path) -> dict:
    """``OUT/extras.json`` as it stands ({} when absent or unreadable)."""
    try:
        return json.loads((Path(out) / "extras.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}


def _env_fingerprint(env) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(env_summary(env), sort_keys=True).encode()).hexdigest()[:16]


def compute_extras(cells: Sequence[Cell], out: Path) -> dict:
    """Per environment of ``cells``: the exact optimum (``bicl.analysis.optimum.optimum_return``;
    None
    when too large), the naive and random reference teams (``bicl.analysis.reference``) and, for the
    first environment of each ``bench_group`` (``Cell.meta``, default the environment: one per
    route preset / graph configuration), the batched env's steps/s against the NumPy reference
    (``bicl.analysis.throughput.bench_env``, small batch). Cached in ``OUT/extras.json``
    (recomputed when
    an environment's parameters change); returns the whole cache."""
    import jax

    cache = load_extras(out)
    changed = False
    benched = {v["bench_group"] for v in cache.values() if "bench_group" in v}
    envs: dict[str, Cell] = {}
    for c in cells:
        envs.setdefault(extras_key(c), c)
    for name, cell in envs.items():
        env = make(cell.env, **cell.overrides)
        fp = _env_fingerprint(env)
        if cache.get(name, {}).get("fingerprint") == fp:
            continue
        t0 = time.perf_counter()
        entry: dict[str, Any] = {"fingerprint": fp, "optimum": optimum_return(env)}
        entry["optimum_s"] = round(time.perf_counter() - t0, 2)
        key = jax.random.PRNGKey(0)
        entry["naive"] = naive_team_return(env, key, 30)[0]
        entry["random"] = random_team_return(env, key, 30)
        group = cell.meta.get("bench_group", cell.env) + name[len(cell.env) :]  # + overrides
        if group not in benched and reference_env(env) is not None:
            b = bench_env(env, batch=256, steps=100, reps=3, ref_time=0.2)
            entry["jax_steps_per_s"] = b["jax_steps_per_s"]
            entry["reference_steps_per_s"] = b["reference_steps_per_s"]
            entry["bench_group"] = group
            benched.add(group)
        cache[name] = entry
        changed = True
    if changed:
        atomic_write_json(Path(out) / "extras.json", cache)
    return cache
