"""The alignment figure: Bi-CL's RL-Reward curve per penalty scale c, T-Reward dashed (route
``N4_M4``, the paper's "Comparison of cumulative reward for different alignment penalties").

Cell: the same training as Table I's cell of the preset (reused, nothing trains twice). Files:
``curves.csv`` and ``fig_alignment.png``. Claim: the R-Gap is large at c = 0 and closes as c
grows.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from bicl.reproduce.cells import CURVE_COLUMNS, CellData, curve_rows
from bicl.reproduce.claims import Claim, verdict
from bicl.reproduce.experiments import ROUTE_EPISODES, Settings, check_preset, dir_name, route_cell
from bicl.reproduce.tables import fmt, image, select, write_rows
from bicl.reproduce.targets.base import Results, Target
from bicl.reproduce.targets.table1 import TABLE1_C

FIGURE = "fig_alignment.png"


def cells(settings: Settings):
    """Bi-CL on the alignment preset over every c of Table I."""
    p = check_preset(settings.alignment_preset)
    return [route_cell("fig-alignment", dir_name(p), p, "bicl", TABLE1_C, settings)]


def plot_alignment(datas: Sequence[CellData], path: Path) -> Path | None:
    """One panel per c: the seed-mean RL-Reward (band: range over seeds), T-Reward dashed."""
    from bicl.experiments import plots  # lazy: matplotlib, only when the figure is drawn

    if not datas:
        return None
    d = datas[0]
    panels = []
    for c in d.cell.c:
        a = d.curves[c]
        panels.append(
            {
                "c": c,
                "episodes": d.episodes,
                "rl_mean": a["rl_reward"].mean(axis=1),
                "rl_lo": a["rl_reward"].min(axis=1),
                "rl_hi": a["rl_reward"].max(axis=1),
                "t_mean": a["t_reward"].mean(axis=1),
                "t_final": float(a["t_reward"][-1].mean()),
            }
        )
    seeds = d.curves[d.cell.c[0]]["rl_reward"].shape[1]
    return plots.plot_alignment_panels(
        panels,
        path,
        title=f"Bi-CL on {d.cell.env}: RL-Reward (mean of {seeds} seeds, band: range) and "
        "T-Reward (red dashes) per alignment penalty c",
    )


def write(results: Results, folder: Path) -> None:
    write_rows(folder, "curves", curve_rows(results.data), CURVE_COLUMNS)
    plot_alignment(results.data, folder / FIGURE)


def section(results: Results, out: Path) -> list[str]:
    return [
        *image(out, f"fig-alignment/{FIGURE}", "alignment figure"),
        "| c | RL-Reward | T-Reward | R-Gap [95% CI] |",
        "|---:|---:|---:|---:|",
        *(
            f"| {r['c']:g} | {fmt(r['rl_reward_mean'])} | {fmt(r['t_reward_mean'])} | "
            f"{fmt(r['r_gap_mean'])} [{fmt(r['r_gap_ci_lo'])}, {fmt(r['r_gap_ci_hi'])}] |"
            for r in results.rows
        ),
        "",
    ]


def claims_alignment(rows: Sequence[dict]) -> list[Claim]:
    """The alignment figure's reading (N4_M4): with small c the training reward overstates the
    decentralised one, and the gap closes as c grows."""
    by_c = {r["c"]: r for r in select(rows, target="fig-alignment")}
    if not set(TABLE1_C) <= set(by_c):
        return [
            Claim(
                "fig-alignment",
                "R-Gap is large for small c and diminishes as c grows",
                "not checked (cell missing)",
                [],
            )
        ]
    cs = sorted(by_c)
    small, big = by_c[cs[0]], by_c[cs[-1]]
    ok = [small["r_gap_ci_lo"] > 0, abs(big["r_gap_mean"]) < abs(small["r_gap_mean"])]
    ev = [
        f"c=0: RL {small['rl_reward_mean']:.2f}, T {small['t_reward_mean']:.2f}, R-Gap "
        f"{small['r_gap_mean']:.2f} [{small['r_gap_ci_lo']:.2f}, {small['r_gap_ci_hi']:.2f}]",
        f"c=50: R-Gap {big['r_gap_mean']:.2f} [{big['r_gap_ci_lo']:.2f}, {big['r_gap_ci_hi']:.2f}]",
        "R-Gap by c: " + ", ".join(f"c={c:g} {by_c[c]['r_gap_mean']:.2f}" for c in cs),
    ]
    return [
        Claim(
            "fig-alignment",
            "R-Gap is large (CI above 0) at c = 0 and smaller in magnitude at c = 50",
            verdict([all(ok)]),  # one claim, both conditions
            ev,
        )
    ]


TARGET = Target(
    name="fig-alignment",
    title="Alignment figure: RL-Reward curves per c with T-Reward dashed (route N4_M4)",
    paper="Fig. 'Comparison of cumulative reward for different alignment penalties'",
    algos=("bicl",),
    episodes=ROUTE_EPISODES,
    build=cells,
    files={"curves.csv": CURVE_COLUMNS, FIGURE: ()},
    write=write,
    section=section,
    claims=lambda results: claims_alignment(results.rows),
)
