"""Assembly of a reproduction's report: every target's files (the common ``cells.csv``/``.json``
and ``marl_eval.json``, then the target's own tables and figures) and ``OUT/REPORT.md`` with
our numbers beside the paper's, the cost of every run directory and a verdict on every claim
of `docs/reproduce.md`, computed from the cells (never written by hand).

What a target's section holds comes from its module (:mod:`bicl.reproduce.targets`); the
per-cell numbers from :mod:`bicl.reproduce.cells`; the exact optimum, reference teams and env
throughput from the driver (:mod:`bicl.reproduce.extras`): the report computes none of them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bicl.errors import BiclError
from bicl.experiments.rundir import atomic_write_json, atomic_write_text, read_metrics_jsonl
from bicl.reproduce.cells import (
    CELL_COLUMNS,
    CellData,
    cell_entries,
    load_cell,
    marl_eval_export,
    throughput,
)
from bicl.reproduce.claims import Claim
from bicl.reproduce.experiments import NO_C, Settings
from bicl.reproduce.extras import extras_key, load_extras
from bicl.reproduce.run import equivalents, locate
from bicl.reproduce.tables import fmt, write_rows
from bicl.reproduce.targets import TARGETS, Results, Target, all_cells, order


def load_target(target: Target, out: Path, settings: Settings) -> list[CellData]:
    """Every cell of ``target`` that has results (missing cells are left out)."""
    cells = target.cells(settings)
    same = equivalents(cells, all_cells(settings))
    data = []
    for cell in cells:
        run_dir = locate(cell, out, settings, same[cell.path])
        if run_dir is not None:
            data.append(load_cell(cell, run_dir))
    return data


def _cost_lines(datas: Sequence[CellData], out: Path, extras: dict) -> list[str]:
    """Wall time and throughput of each run directory behind ``datas`` (a reused directory is
    listed once, with the cells it serves)."""
    lines = [
        "| run directory | serves | runs | episodes | wall (s) | run-episodes/s | "
        "training env steps/s |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    by_dir: dict[Path, list[CellData]] = {}
    for d in datas:
        by_dir.setdefault(d.run_dir, []).append(d)
    for run_dir, ds in by_dir.items():
        d = ds[0]
        eps_s, steps_s = throughput(d)
        rel = run_dir.relative_to(out) if run_dir.is_relative_to(out) else run_dir
        lines.append(
            f"| {rel} | {', '.join(x.cell.path for x in ds)} | {d.lengths.shape[1]} | "
            f"{int(d.summary['episodes'])} | {fmt(float(d.summary.get('wall_s', 0.0)), 0)} | "
            f"{fmt(eps_s, 1)} | {fmt(steps_s, 0)} |"
        )
    total = sum(float(ds[0].summary.get("wall_s", 0.0)) for ds in by_dir.values())
    lines += ["", f"Total training wall time of these run directories: {total:.0f} s."]
    bench = [(k, v) for k, v in extras.items() if v.get("jax_steps_per_s")]
    if bench:
        lines += [
            "",
            "Raw environment throughput (`bicl.analysis.throughput`, batch 256 x 100 steps, "
            "random actions; "
            "NumPy/Gymnasium reference for comparison):",
            "",
            "| env | batched JAX steps/s | NumPy reference steps/s |",
            "|---|---:|---:|",
        ]
        lines += [
            f"| {k} | {v['jax_steps_per_s']:.3g} | {v['reference_steps_per_s']:.3g} |"
            for k, v in bench
        ]
    return lines


def projection(results: Mapping[str, Results], settings: Settings) -> list[dict]:
    """Projected wall time of each trained run directory at full settings, from its measured
    rates: compile time (wall at the first training chunk minus one steady chunk) plus the
    steady seconds per run-episode times the full run-episodes (the target's paper budget, 3
    seeds per c, times its ``full_scale``: Table II's 15 graphs per configuration). Assumes the
    cost grows linearly with the number of runs (on 2 cores vmapping leaves little parallel
    slack) and ignores the change in evaluation frequency and executions."""
    out = []
    for name, res in results.items():
        target = TARGETS[name]
        for d in res.data:
            if d.reused:
                continue
            rows = read_metrics_jsonl(d.run_dir / "metrics.jsonl")
            walls = {int(r["episode"]): float(r["wall_s"]) for r in rows}
            eps = sorted(walls)
            if len(eps) < 4:
                continue
            runs = d.lengths.shape[1]
            steady = (walls[eps[-1]] - walls[eps[2]]) / ((eps[-1] - eps[2]) * runs)
            compile_s = max(0.0, walls[eps[1]] - steady * (eps[1] - eps[0]) * runs)
            full_runs = 3 * len(d.config.get("c") or NO_C)  # a baseline's run may record no c
            out.append(
                {
                    "cell": d.cell.path,
                    "compile_s": compile_s,
                    "s_per_run_episode": steady,
                    "full_s": target.full_scale(settings)
                    * (compile_s + steady * target.episodes * full_runs),
                }
            )
    return out


def _versions(datas: Sequence[CellData]) -> str:
    for d in datas:
        v = d.config.get("versions")
        if v:
            return ", ".join(f"{k} {val}" for k, val in v.items())
    return "unknown"


#: the first line of every REPORT.md this module writes (how a rerun knows the file is its own)
REPORT_TITLE = "# bicl reproduction report"


def check_report_is_ours(out: Path, force: bool) -> None:
    """Refuse to replace an ``OUT/REPORT.md`` that ``bicl reproduce`` did not write, unless
    ``force`` (one line; nothing written)."""
    path = Path(out) / "REPORT.md"
    if force or not path.is_file():
        return
    try:
        first = path.read_text(encoding="utf-8", errors="replace").split("\n", 1)[0]
    except OSError:
        first = ""
    if first.strip() != REPORT_TITLE:
        raise BiclError(
            f"{path} was not written by bicl reproduce; pass --force to replace it, or choose "
            "another --out"
        )


def _header(datas: Sequence[CellData], settings: Settings, run_info: dict | None) -> list[str]:
    lines = [REPORT_TITLE, ""]
    if settings.quick:
        lines += [
            "> **Quick smoke run (`--quick`), not the reproduction.** A few hundred episodes or "
            "fewer, 2 seeds, few graphs: these numbers show that the pipeline works end to end; "
            "they say nothing about the paper's claims. The verdicts below are computed the same "
            "way as for a full run, on these tiny trainings.",
            "",
        ]
    if run_info:
        lines += [
            f"Command: `{run_info.get('command', '')}`  ",
            f"Finished: {run_info.get('finished', '')}, "
            f"grid wall time {run_info.get('wall_s', 0):.0f} s (this invocation).  ",
        ]
    return lines + [
        f"Settings: seeds {settings.resolved_seeds()} (base seed {settings.seed}), "
        f"episodes {settings.episodes or ('quick' if settings.quick else 'paper budget')}, "
        f"quick {settings.quick}.  ",
        f"Versions: {_versions(datas)}.",
        "",
        "Numbers: values at the last evaluation point; mean over seeds with the 95% percentile "
        "bootstrap CI over seeds in brackets. T-Reward = decentralised execution (moves + "
        "imitation guards, no optimiser), RL-Reward = moves + the optimiser's guards, R-Gap = "
        "RL - T. Returns are undiscounted and unshaped, goal bonus included. Our route and graph "
        "layouts are our own (the paper publishes none), so absolute values differ from the "
        "paper's; directions and gaps are what we compare. Optimum = exact centralised optimum "
        "(`bicl.analysis.optimum`; route: over integer velocities, a lower bound on the true "
        "optimum), "
        "optimality gap = (optimum - T-Reward) / |optimum|; naive team = all robots at the best "
        "constant speed with greedy guards (`bicl.analysis.reference`).",
        "",
    ]


def _projection_lines(results: Mapping[str, Results], settings: Settings) -> list[str]:
    proj = projection(results, settings)
    if not proj:
        return []
    total = sum(p["full_s"] for p in proj)
    return [
        "## Projected full run (from this quick run's measured rates)",
        "",
        "Per cell: compile time + steady seconds per run-episode x full run-episodes "
        "(paper budget, 3 seeds, 15 graphs per Table II configuration), assuming cost "
        "linear in runs; measured on this machine under its load at the time.",
        "",
        "| cell | compile (s) | s per run-episode | projected full (h) |",
        "|---|---:|---:|---:|",
        *(
            f"| {p['cell']} | {p['compile_s']:.0f} | {p['s_per_run_episode']:.4f} | "
            f"{p['full_s'] / 3600:.2f} |"
            for p in proj
        ),
        "",
        f"Total (cells trained here, reused ones counted once): **{total / 3600:.1f} h**.",
        "",
    ]


def grid_report_markdown(
    results: Mapping[str, Results], settings: Settings, out: Path, run_info: dict | None
) -> str:
    """The text of ``REPORT.md`` from the per-target results (see :func:`build_report`)."""
    datas = [d for res in results.values() for d in res.data]
    lines = _header(datas, settings, run_info)
    claims: list[Claim] = []
    for name, t in TARGETS.items():
        res = results.get(name)
        lines += [f"## {t.title}", "", f"Paper: {t.paper}. Files: `{name}/`.", ""]
        if res is None or not res.rows:
            lines += ["Not run yet (no finished cell).", ""]
            continue
        if len(res.data) < res.n_cells:
            lines += [f"**Incomplete: {len(res.data)} of {res.n_cells} cells have results.**", ""]
        lines += t.section(res, out)
        claims += t.claims(res)
        lines += ["Cost (training wall time of each run directory, compilation included):", ""]
        lines += _cost_lines(res.data, out, res.extras) + [""]
        if res.diverged:
            lines += ["Cells that diverged or failed (left out):", ""]
            lines += [f"- {k}: {v}" for k, v in res.diverged.items()] + [""]
    lines += [
        "## Claims (`docs/reproduce.md` and the paper's text)",
        "",
        "| target | claim | verdict | evidence |",
        "|---|---|---|---|",
    ]
    for cl in claims:
        lines.append(
            f"| {cl.target} | {cl.claim} | **{cl.verdict}** | {'<br>'.join(cl.evidence) or '—'} |"
        )
    lines.append("")
    if settings.quick:
        lines += _projection_lines(results, settings)
    return "\n".join(lines)


def build_report(
    out: str | Path,
    settings: Settings,
    *,
    targets: Sequence[Target] | None = None,
    extras: Mapping[str, dict] | None = None,
    run_info: dict | None = None,
    diverged: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Write every target's files (``Target.outputs``) for the cells that have results, and
    ``OUT/REPORT.md`` over all targets. ``targets``: which targets' files to (re)write (default
    all that have any results); REPORT.md always covers every target. ``extras``: the exact
    optimum, reference teams and env throughput per environment, as the driver computed them
    (:func:`bicl.reproduce.extras.compute_extras`); None reads ``OUT/extras.json`` as it
    stands. Returns ``{target name: Results}`` plus ``"REPORT.md"``: its path."""
    out = Path(out)
    write = {t.name for t in targets} if targets is not None else set(order())
    extras = load_extras(out) if extras is None else extras
    results: dict[str, Results] = {}
    for name, t in TARGETS.items():
        datas = load_target(t, out, settings)
        if not datas:
            continue
        rows = [r for d in datas for r in cell_entries(d, extras, out)]
        keys = {extras_key(d.cell) for d in datas}
        res = Results(
            data=datas,
            rows=rows,
            n_cells=len(t.cells(settings)),
            extras={k: v for k, v in extras.items() if k in keys},
            diverged={k: v for k, v in (diverged or {}).items() if k.startswith(f"{name}/")},
            table=t.aggregate(rows) if t.aggregate is not None else None,
        )
        results[name] = res
        if name not in write:
            continue
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        write_rows(folder, "cells", rows, CELL_COLUMNS, as_json=True)
        atomic_write_json(folder / "marl_eval.json", marl_eval_export(datas))
        t.write(res, folder)
    path = atomic_write_text(
        out / "REPORT.md", grid_report_markdown(results, settings, out, run_info)
    )
    return {**results, "REPORT.md": path}
