"""The route comparison: Bi-CL (c = 10) against MADDPG and QMIX on the route presets (the
paper's "Performance Comparisons in Different Scenarios").

Cells per preset: ``<preset>-bicl`` (Table I's c = 10 runs serve it), ``<preset>-maddpg``,
``<preset>-qmix``. Files: ``curves.csv`` and ``fig_route_baselines.png``. Claims: comparable
final reward, faster convergence, higher starting reward.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from bicl.reproduce.cells import CURVE_COLUMNS, CellData, curve_rows
from bicl.reproduce.claims import (
    COMPARABLE_TOL,
    Claim,
    comparable,
    episodes_or_never,
    verdict,
)
from bicl.reproduce.experiments import (
    BASELINE_C,
    NO_C,
    ROUTE_EPISODES,
    ROUTE_PRESETS,
    Settings,
    dir_name,
    method_name,
    presets,
    route_cell,
)
from bicl.reproduce.tables import episode_text, fmt, image, mean_ci, pct, select, write_rows
from bicl.reproduce.targets.base import Results, Target

NAME = "fig-route-baselines"
FIGURE = "fig_route_baselines.png"
BASELINES = ("maddpg", "qmix")


def cells(settings: Settings):
    """Per preset: Bi-CL at the baseline comparisons' c, then each baseline."""
    out = []
    for p in presets(settings):
        out.append(route_cell(NAME, f"{dir_name(p)}-bicl", p, "bicl", (BASELINE_C,), settings))
        for algo in BASELINES:
            out.append(route_cell(NAME, f"{dir_name(p)}-{algo}", p, algo, NO_C, settings))
    return out


def _series(d: CellData, c: float, metric: str, label: str, ls: str = "-") -> dict:
    a = d.curves[c][metric]
    return {
        "label": label,
        "episodes": d.episodes,
        "mean": a.mean(axis=1),
        "lo": a.min(axis=1),
        "hi": a.max(axis=1),
        "ls": ls,
    }


def plot_route_baselines(datas: Sequence[CellData], path: Path) -> Path | None:
    """One panel per preset: Bi-CL's RL-Reward (solid) and T-Reward (dashed), each baseline's
    return."""
    from bicl.experiments import plots  # lazy: matplotlib, only when the figure is drawn

    panels = []
    for preset in ROUTE_PRESETS:
        mine = [d for d in datas if d.cell.meta.get("preset") == preset]
        if not mine:
            continue
        series = []
        for d in mine:
            c = d.cell.c[0]
            name = method_name(d.cell.algo, c)
            if d.cell.algo == "bicl":
                series.append(_series(d, c, "rl_reward", f"{name} RL-Reward"))
                series.append(_series(d, c, "t_reward", f"{name} T-Reward", "--"))
            else:
                series.append(_series(d, c, "t_reward", name))
        panels.append({"title": f"route/{preset}", "series": series})
    if not panels:
        return None
    return plots.plot_method_panels(
        panels, path, title="Bi-CL vs baselines (mean over seeds, band: range over seeds)"
    )


def write(results: Results, folder: Path) -> None:
    write_rows(folder, "curves", curve_rows(results.data), CURVE_COLUMNS)
    plot_route_baselines(results.data, folder / FIGURE)


def section(results: Results, out: Path) -> list[str]:
    return [
        *image(out, f"{NAME}/{FIGURE}", "route baselines"),
        "| preset | method | final T-Reward [95% CI] | start reward | converged at | "
        "optimum | optimality gap |",
        "|---|---|---:|---:|---:|---:|---:|",
        *(
            f"| {r['preset']} | {r['method']} | {mean_ci(r, 't_reward')} | "
            f"{fmt(r['start_reward_mean'])} | {episode_text(r['convergence_episode'])} | "
            f"{fmt(r['optimum'])} | {pct(r['optimality_gap'])} |"
            for r in results.rows
        ),
        "",
    ]


def claims_route_baselines(rows: Sequence[dict]) -> list[Claim]:
    """Route comparison claims (`docs/reproduce.md`): Bi-CL c = 10 vs MADDPG, QMIX, per preset."""
    same, faster, higher = [], [], []
    ev_c, ev_f, ev_h = [], [], []
    mine = select(rows, target=NAME)
    for preset in ROUTE_PRESETS:
        ours = select(mine, preset=preset, algo="bicl")
        for b in BASELINES:
            theirs = select(mine, preset=preset, algo=b)
            if not ours or not theirs:
                continue
            o, t = ours[0], theirs[0]
            name = f"{preset} vs {t['method']}"
            same.append(comparable(o, t))
            ev_c.append(f"{name}: T {o['t_reward_mean']:.2f} vs {t['t_reward_mean']:.2f}")
            faster.append(
                episodes_or_never(o["convergence_episode"])
                < episodes_or_never(t["convergence_episode"])
            )
            ev_f.append(
                f"{name}: converged at {episode_text(o['convergence_episode'])} vs "
                f"{episode_text(t['convergence_episode'])}"
            )
            higher.append(o["start_reward_mean"] > t["start_reward_mean"])
            ev_h.append(
                f"{name}: start {o['start_reward_mean']:.2f} vs {t['start_reward_mean']:.2f}"
            )
    return [
        Claim(
            NAME,
            f"comparable final reward (T-Reward at most {COMPARABLE_TOL:.0%} below, or CIs "
            "overlap)",
            verdict(same),
            ev_c,
        ),
        Claim(
            NAME,
            "faster convergence (earlier convergence episode; not converged counts as never)",
            verdict(faster),
            ev_f,
        ),
        Claim(
            NAME,
            "higher starting reward (RL-Reward over the first 10% of the evaluation points)",
            verdict(higher),
            ev_h,
        ),
    ]


TARGET = Target(
    name=NAME,
    title="Route comparison: Bi-CL (c = 10) vs MADDPG vs QMIX learning curves",
    paper="Fig. 'Performance Comparisons in Different Scenarios'",
    algos=("bicl", *BASELINES),
    episodes=ROUTE_EPISODES,
    build=cells,
    files={"curves.csv": CURVE_COLUMNS, FIGURE: ()},
    write=write,
    section=section,
    claims=lambda results: claims_route_baselines(results.rows),
)
