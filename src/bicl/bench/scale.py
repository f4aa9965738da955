"""``bicl bench scale``: one small reproduce grid run in this process and on a local Ray
cluster, side by side in one invocation: both walls, their ratio, and whether every cell's
``params_sha256`` and summary agree.

The grid is its own (unregistered) target of ``presets x algos`` route cells, each with its own
compiled program as in the paper's grids. The in-process side runs first, in a fresh output
folder; the Ray side starts a local cluster (``cpus`` CPUs, loopback only), whose start is
timed apart and included in ``ray_wall_s``; both sides compile from scratch (no persistent
compilation cache is set here). With ``kill_one``, one worker is killed (SIGKILL) while it trains
a cell: the grid must still finish with every cell identical.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from bicl.reproduce.experiments import Settings, route_cell
from bicl.reproduce.run import run_grid
from bicl.reproduce.targets.base import Target

#: wall-clock entries of a summary / metrics row (everything else must match bit for bit)
WALL_KEYS = frozenset({"wall_s", "run_episodes_per_s", "env_steps_per_s"})


def bench_target(
    presets: Sequence[str], algos: Sequence[str], cs: Sequence[float] = (10.0,)
) -> Target:
    """The benchmark's grid: one cell per (preset, algorithm), Bi-CL's one per c of ``cs``."""

    def cells(settings: Settings):
        out = []
        for p in presets:
            for a in algos:
                for c in cs if a == "bicl" else (0.0,):
                    name = f"{p.replace('*', 's')}-{a}" + (f"-c{c:g}" if len(cs) > 1 else "")
                    out.append(route_cell("bench-scale", name, p, a, (c,), settings))
        return out

    return Target(
        name="bench-scale",
        title="bicl bench scale",
        paper="-",
        algos=tuple(algos),
        episodes=6000,
        build=cells,
        files={},
        write=lambda results, folder: None,
        section=lambda results, out: [],
        claims=lambda results: [],
    )


def without_walls(value):
    """``value`` (JSON data) without its wall-clock entries, for comparing two runs."""
    if isinstance(value, dict):
        return {k: without_walls(v) for k, v in value.items() if k not in WALL_KEYS}
    if isinstance(value, list):
        return [without_walls(v) for v in value]
    return value


def cell_fingerprint(run_dir: Path) -> dict:
    """What must agree between two backends for one cell: the parameter hash, the summary and
    the metrics rows, wall times left out."""
    summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x]
    return {
        "params_sha256": summary["params_sha256"],
        "summary": without_walls(summary),
        "metrics": without_walls(rows),
    }


def kill_one_worker(
    prefix: str,
    stop: threading.Event,
    session: str,
    delay_s: float = 2.0,
    timeout_s: float = 300.0,
) -> dict | None:
    """Wait until a worker of the backend ``session`` (its ``BICL_RAY_SESSION``; other Ray
    clusters on the machine are left alone) runs a task whose name starts with ``prefix`` (its
    process title is ``ray::<task name>``), let it train for ``delay_s``, SIGKILL it, and
    return what was killed (None if none showed up before ``stop`` or ``timeout_s``)."""
    import psutil

    def ours(proc) -> bool:
        try:
            return proc.environ().get("BICL_RAY_SESSION") == session
        except (psutil.Error, OSError):
            return False

    title = f"ray::{prefix}"
    t0 = time.perf_counter()
    while not stop.is_set() and time.perf_counter() - t0 < timeout_s:
        for proc in psutil.process_iter(["pid", "cmdline"]):
            cmd = proc.info["cmdline"] or []
            if cmd and cmd[0].startswith(title) and ours(proc):
                stop.wait(delay_s)  # mid-block: past its start, before its end
                try:
                    proc.kill()
                except psutil.NoSuchProcess:
                    continue  # it finished first: wait for the next one
                waited = round(time.perf_counter() - t0, 1)
                return {"pid": proc.info["pid"], "task": cmd[0], "after_s": waited}
        stop.wait(0.1)
    return None


def bench_scale(
    presets: Sequence[str] = ("N3_M3", "N4_M4", "N5_M4", "N5_M4*"),
    algos: Sequence[str] = ("bicl", "maddpg"),
    seeds: int = 2,
    episodes: int = 64,
    eval_every: int = 16,
    cpus: int = 2,
    cpus_per_block: float | None = None,
    kill_one: bool = False,
    keep: str | None = None,
) -> dict:
    """Run the grid in process and on a local ``cpus``-CPU Ray cluster; see the module
    docstring. ``cpus_per_block``: each task's CPUs (default: the backend's, one per device).
    ``keep``: a folder to leave both grids in (default: a temporary one)."""
    from bicl.experiments.scale.ray_backend import RayBackend  # lazy: ray is optional

    target = bench_target(presets, algos)
    settings = Settings(
        quick=True,
        seeds=seeds,
        episodes=episodes,
        config={"eval_every": eval_every, "eval_episodes": 4},
    )
    cells = target.cells(settings)
    root = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="bicl-bench-scale-"))
    try:
        t0 = time.perf_counter()
        local = run_grid([target], settings, root / "local", progress=False)
        local_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        backend = RayBackend(num_cpus=cpus, cpus_per_block=cpus_per_block).start()
        start_s = time.perf_counter() - t0
        stop = threading.Event()
        killed: list = []
        killer = None
        if kill_one:
            killer = threading.Thread(
                target=lambda: killed.append(kill_one_worker(target.name, stop, backend.session)),
                daemon=True,
            )
            killer.start()
        try:
            remote = run_grid([target], settings, root / "ray", progress=False, backend=backend)
        finally:
            stop.set()
            if killer is not None:
                killer.join()
            layout = backend.layout
            backend.shutdown()
        ray_s = time.perf_counter() - t0

        same, hashes = [], []
        for cell in cells:
            a = cell_fingerprint(root / "local" / cell.path)
            b = cell_fingerprint(root / "ray" / cell.path)
            same.append(a == b)
            hashes.append(a["params_sha256"] == b["params_sha256"])
        statuses = [r["status"] for r in remote.records]
        return {
            "cells": len(cells),
            "runs_per_cell": seeds,
            "episodes": episodes,
            "cpus": cpus,
            "devices_per_block": layout["devices"],
            "cpus_per_block": layout["cpus_per_block"],
            "local_wall_s": round(local_s, 2),
            "ray_start_s": round(start_s, 2),
            "ray_wall_s": round(ray_s, 2),
            "ratio": round(ray_s / local_s, 3),
            "ratio_without_start": round((ray_s - start_s) / local_s, 3),
            "params_match": all(hashes),
            "summaries_match": all(same),
            "local_statuses": [r["status"] for r in local.records],
            "ray_statuses": statuses,
            "workers": sorted({r.get("worker", "") for r in remote.records}),
            "killed": killed[0] if killed else None,
            "cells_lost": sum(s != "trained" for s in statuses),
        }
    finally:
        if not keep:
            shutil.rmtree(root, ignore_errors=True)
