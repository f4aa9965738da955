"""The observability figure (beyond the paper): T-Reward and R-Gap of Bi-CL against the number of
teammates each robot observes, for a few penalty scales (route ``N5_M4``).

Cells: one per neighbour count ``k = 0 .. n - 1`` (``comm_neighbours = k``: robot ``i``
observes ``i+1 .. i+k``, `docs/environments.md`), Bi-CL with the c of :data:`OBS_C` x seeds.
``k = 2`` is the preset's own network, ``k = 1`` that of ``N5_M4*``. Files:
``observability.csv`` and ``fig_observability.png``. Claims: the R-Gap at c = 0 shrinks as
robots observe more teammates, and with every teammate observed it is small.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from bicl.reproduce.claims import Claim, spearman, verdict
from bicl.reproduce.experiments import ROUTE_EPISODES, Settings, check_preset, route_cell
from bicl.reproduce.tables import fmt, image, mean_ci, write_rows
from bicl.reproduce.targets.base import Results, Target
from bicl.tasks.registry import make

#: penalty scales: none, small, the paper's best region
OBS_C: tuple[float, ...] = (0.0, 1.0, 10.0)
FIGURE = "fig_observability.png"
COLUMNS = (
    "observed",
    "c",
    "t_reward_mean",
    "t_reward_ci_lo",
    "t_reward_ci_hi",
    "r_gap_mean",
    "r_gap_ci_lo",
    "r_gap_ci_hi",
    "seeds",
    "episodes",
)


def cells(settings: Settings):
    """One Bi-CL cell per neighbour count on the study's preset (``route/N5_M4``)."""

    preset = check_preset(settings.observability_preset)
    out = []
    for k in range(make(f"route/{preset}").n_robots):
        cell = route_cell("fig-observability", f"k{k}", preset, "bicl", OBS_C, settings)
        overrides = {**cell.overrides, "comm_neighbours": k}
        meta = {**cell.meta, "observed": k}
        out.append(dataclasses.replace(cell, overrides=overrides, meta=meta))
    return out


def aggregate(rows: Sequence[dict]) -> list[dict]:
    """The figure's rows: one per (observed teammates, c), sorted."""
    out = []
    for r in rows:
        k = int(r["cell"].removeprefix("k"))
        out.append({"observed": k, **{c: r[c] for c in COLUMNS if c != "observed"}})
    return sorted(out, key=lambda r: (r["observed"], r["c"]))


def _band(rows: Sequence[dict], metric: str) -> tuple[list, list, list]:
    return tuple([r[f"{metric}_{k}"] for r in rows] for k in ("mean", "ci_lo", "ci_hi"))


def plot_observability(table: Sequence[dict], path: Path) -> Path | None:
    """Two panels against observed teammates: T-Reward and R-Gap, a line per c with CIs."""
    from bicl.experiments import plots  # lazy: matplotlib, only when the figure is drawn

    if not table:
        return None
    series = {}
    for r in table:
        series.setdefault(r["c"], []).append(r)
    return plots.plot_metric_panels(
        {
            f"c = {c:g}": {
                "x": [r["observed"] for r in rs],
                **{m: _band(rs, m) for m in ("t_reward", "r_gap")},
            }
            for c, rs in sorted(series.items())
        },
        panels=(("t_reward", "T-Reward"), ("r_gap", "R-Gap (RL-Reward - T-Reward)")),
        xlabel="teammates each robot observes (comm_neighbours)",
        path=path,
        title="Bi-CL by observation (mean and 95% CI over seeds)",
    )


def write(results: Results, folder: Path) -> None:
    table = results.table or []
    write_rows(folder, "observability", table, COLUMNS)
    plot_observability(table, folder / FIGURE)


def section(results: Results, out: Path) -> list[str]:
    table = results.table or []
    return [
        *image(out, f"fig-observability/{FIGURE}", "observability figure"),
        "| observed teammates | c | T-Reward [95% CI] | R-Gap [95% CI] |",
        "|---:|---:|---:|---:|",
        *(
            f"| {r['observed']} | {r['c']:g} | {mean_ci(r, 't_reward')} | {mean_ci(r, 'r_gap')} |"
            for r in table
        ),
        "",
    ]


def claims_observability(table: Sequence[dict]) -> list[Claim]:
    """R-Gap at c = 0 falls as robots observe more, and is near 0 with full observation."""
    at0 = sorted((r for r in table if r["c"] == 0.0), key=lambda r: r["observed"])
    if len(at0) < 2 or [r["observed"] for r in at0] != list(range(len(at0))):
        why = "not checked (cells missing)"
        return [
            Claim("fig-observability", "R-Gap at c = 0 shrinks as more is observed", why, []),
        ]
    ks, gaps = [r["observed"] for r in at0], [r["r_gap_mean"] for r in at0]
    rho = spearman(ks, gaps)
    ev = [
        "R-Gap at c = 0 by observed teammates: "
        + ", ".join(f"{r['observed']}: {fmt(r['r_gap_mean'])}" for r in at0),
        f"Spearman rank correlation {rho:.2f}",
    ]
    full, none = at0[-1], at0[0]
    return [
        Claim(
            "fig-observability",
            "R-Gap at c = 0 shrinks as robots observe more teammates (rank correlation < -0.5)",
            verdict([rho < -0.5]),
            ev,
        ),
        Claim(
            "fig-observability",
            "with every teammate observed the R-Gap at c = 0 is below that with none observed "
            "(CIs apart)",
            verdict([full["r_gap_ci_hi"] < none["r_gap_ci_lo"]]),
            [
                f"none observed: {mean_ci(none, 'r_gap')}",
                f"all observed: {mean_ci(full, 'r_gap')}",
            ],
        ),
    ]


TARGET = Target(
    name="fig-observability",
    title="Observability figure: T-Reward and R-Gap against observed teammates (route N5_M4)",
    paper="beyond the paper (its partial observability, varied)",
    algos=("bicl",),
    episodes=ROUTE_EPISODES,
    build=cells,
    files={"observability.csv": COLUMNS, FIGURE: ()},
    write=write,
    section=section,
    claims=lambda results: claims_observability(results.table or []),
    aggregate=aggregate,
)
