"""Table I: T-Reward and R-Gap of Bi-CL for each penalty scale c on the four route presets.

Cells: one per preset (``N3_M3``, ``N4_M4``, ``N5_M4``, ``N5_M4s``), Bi-CL with the five c of
:data:`TABLE1_C` x seeds. Files: ``table1.md`` / ``table1.tex`` in the paper's layout. Claims
(`docs/reproduce.md`): R-Gap shrinks as c grows, c = 0 is worst, a moderate c is best, a very
large c hurts.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

from bicl.experiments.rundir import atomic_write_text
from bicl.reproduce.claims import Claim, spearman, verdict
from bicl.reproduce.experiments import (
    ROUTE_EPISODES,
    ROUTE_PRESETS,
    Settings,
    dir_name,
    presets,
    route_cell,
)
from bicl.reproduce.tables import fmt, latex_table, mean_ci, pct, select
from bicl.reproduce.targets.base import Results, Target

#: penalty scales of Table I / the alignment figure (paper §V-A)
TABLE1_C: tuple[float, ...] = (0.0, 1.0, 5.0, 10.0, 50.0)
#: the paper's Table I ("Average reward per episode of different c_k values"), columns
#: c = 0, 1, 5, 10, 50 (beta_c = 2e-3, h = 3000)
PAPER_TABLE1: dict[str, dict[str, tuple[float, ...]]] = {
    "N3_M3": {
        "t_reward": (51.83, 53.01, 53.44, 53.17, 52.13),
        "r_gap": (1.34, 0.73, 0.26, -0.45, -0.23),
    },
    "N4_M4": {
        "t_reward": (42.10, 42.03, 44.05, 47.38, 43.56),
        "r_gap": (3.98, 1.55, -0.87, -0.39, -0.11),
    },
    "N5_M4": {
        "t_reward": (56.31, 58.27, 59.68, 60.08, 59.46),
        "r_gap": (4.79, 4.45, 1.17, -0.04, -0.15),
    },
    "N5_M4*": {
        "t_reward": (50.67, 53.39, 54.09, 54.60, 54.20),
        "r_gap": (6.54, 3.84, 1.82, -0.59, 0.27),
    },
}
_METRICS = (("t_reward", "T-Reward"), ("r_gap", "R-Gap"))


def cells(settings: Settings):
    """One Bi-CL cell per route preset, over every c of Table I."""
    return [
        route_cell("table1", dir_name(p), p, "bicl", TABLE1_C, settings) for p in presets(settings)
    ]


def _entries(rows: Sequence[dict]) -> Iterator[tuple[str, str, str, dict, float]]:
    """``(preset, metric, label, rows by c, bold c)`` per table line, in the paper's order;
    bold: the best T-Reward and the smallest |R-Gap| of the preset (the paper's bolding)."""
    for preset in ROUTE_PRESETS:
        by_c = {r["c"]: r for r in select(rows, preset=preset)}
        if not by_c:
            continue
        for metric, label in _METRICS:
            vals = {c: by_c[c][f"{metric}_mean"] for c in TABLE1_C if c in by_c}
            best = (
                max(vals, key=vals.get)
                if metric == "t_reward"
                else min(vals, key=lambda c: abs(vals[c]))
            )
            yield preset, metric, label, by_c, best


def table1_markdown(rows: Sequence[dict]) -> str:
    """Table I in the paper's layout: rows environment x {T-Reward, R-Gap}, columns c; mean
    with the 95% CI over seeds; bold: best T-Reward and smallest |R-Gap| per environment."""
    cs = list(TABLE1_C)
    head = "| Environments | Metric | " + " | ".join(f"c={c:g}" for c in cs) + " |"
    lines = [head, "|---|---|" + "---:|" * len(cs)]
    for preset, metric, label, by_c, best in _entries(rows):
        entries = []
        for c in cs:
            if c not in by_c:
                entries.append("—")
                continue
            text = mean_ci(by_c[c], metric)
            entries.append(f"**{text}**" if c == best else text)
        env = f"*{preset}*" if metric == "t_reward" else ""
        lines.append(f"| {env} | {label} | " + " | ".join(entries) + " |")
    return "\n".join(lines) + "\n"


def _tex(preset: str) -> str:
    return preset.replace("_", r"\_").replace("*", "*")


def table1_latex(rows: Sequence[dict]) -> str:
    """Table I as a booktabs LaTeX table in the paper's layout (CI in small type under each
    mean)."""
    cs = list(TABLE1_C)
    head = [
        r"        \multirow{2}{*}{Environments} & \multirow{2}{*}{Metric} & "
        r"\multirow{2}{*}{\(c_k=0\)} & \multicolumn{"
        + str(len(cs) - 1)
        + r"}{c}{\(\beta=2e^{-3}\)}\\",
        r"         \cmidrule(rl){4-"
        + str(3 + len(cs) - 1)
        + "} &  &  & "
        + " & ".join(f"\\(c={c:g}\\)" for c in cs[1:])
        + r"\\",
    ]
    out: list[str] = []
    previous = None
    for preset, metric, label, by_c, best in _entries(rows):
        if previous not in (None, preset):
            out.append(r"        \midrule")
        previous = preset
        entries = []
        for c in cs:
            if c not in by_c:
                entries.append("--")
                continue
            r = by_c[c]
            mean = fmt(r[f"{metric}_mean"])
            mean = f"\\textbf{{{mean}}}" if c == best else mean
            ci = f"{fmt(r[f'{metric}_ci_lo'])}, {fmt(r[f'{metric}_ci_hi'])}"
            entries.append(
                f"\\begin{{tabular}}{{@{{}}c@{{}}}}{mean}\\\\[-2pt]"
                f"{{\\tiny [{ci}]}}\\end{{tabular}}"
            )
        env = f"\\multirow{{2}}{{*}}{{\\textit{{{_tex(preset)}}}}}" if metric == "t_reward" else ""
        out.append(f"        {env}\n        & {label} & " + " & ".join(entries) + r" \\")
    caption = (
        r"Average reward per episode of different $c_k$ values (bicl reproduction; "
        r"mean over seeds, 95\% bootstrap CI)"
    )
    return latex_table("b", caption, "cc" + "c" * len(cs), head, out, "table_results_cts_bicl")


def _side_by_side(rows: Sequence[dict]) -> list[str]:
    lines = [
        "| Env | c | T-Reward (ours) [95% CI] | T-Reward (paper) | R-Gap (ours) [95% CI] | "
        "R-Gap (paper) | optimum | optimality gap | naive team |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for preset in ROUTE_PRESETS:
        for r in sorted(select(rows, preset=preset), key=lambda r: r["c"]):
            k = TABLE1_C.index(r["c"]) if r["c"] in TABLE1_C else None
            paper = PAPER_TABLE1[preset]
            lines.append(
                f"| {preset} | {r['c']:g} | {mean_ci(r, 't_reward')} | "
                f"{'—' if k is None else fmt(paper['t_reward'][k])} | {mean_ci(r, 'r_gap')} | "
                f"{'—' if k is None else fmt(paper['r_gap'][k])} | {fmt(r['optimum'])} | "
                f"{pct(r['optimality_gap'])} | {fmt(r['naive'])} |"
            )
    return lines


def write(results: Results, folder: Path) -> None:
    atomic_write_text(folder / "table1.md", table1_markdown(results.rows))
    atomic_write_text(folder / "table1.tex", table1_latex(results.rows))


def section(results: Results, out: Path) -> list[str]:
    rows = results.rows
    return [
        "Our Table I (paper layout):",
        "",
        table1_markdown(rows),
        "Beside the paper:",
        "",
        *_side_by_side(rows),
        "",
    ]


def claims_table1(rows: Sequence[dict]) -> list[Claim]:
    """Table I claims of `docs/reproduce.md`, each checked per route preset."""
    per_env = {}
    for preset in ROUTE_PRESETS:
        by_c = {r["c"]: r for r in select(rows, preset=preset, target="table1")}
        if set(TABLE1_C) <= set(by_c):
            per_env[preset] = by_c
    if not per_env:
        why = "not checked (no complete Table I cell: all five c values are needed)"
        return [
            Claim("table1", text, why, [])
            for text in (
                "R-Gap shrinks as c grows",
                "c = 0 gives the worst T-Reward",
                "the best T-Reward is at a moderate c (5-10)",
                "very large c (50) hurts training",
            )
        ]
    shrink, worst0, moderate, large = [], [], [], []
    ev_s, ev_w, ev_m, ev_l = [], [], [], []
    for preset, by_c in per_env.items():
        cs = sorted(by_c)
        gaps = [by_c[c]["r_gap_mean"] for c in cs]
        rho = spearman(cs, gaps)
        shrink.append(gaps[-1] < gaps[0] and rho < 0)
        sep = by_c[cs[-1]]["r_gap_ci_hi"] < by_c[cs[0]]["r_gap_ci_lo"]
        ev_s.append(
            f"{preset}: R-Gap c=0 {gaps[0]:.2f} -> c=50 {gaps[-1]:.2f}, Spearman(c, R-Gap) "
            f"{rho:+.2f}{', CIs separated' if sep else ', CIs overlap'}"
        )
        t = {c: by_c[c]["t_reward_mean"] for c in cs}
        lowest = min(t, key=t.get)
        worst0.append(lowest == 0.0)
        ev_w.append(
            f"{preset}: lowest T-Reward at c={lowest:g} ({t[lowest]:.2f}; c=0 {t[0.0]:.2f})"
        )
        best = max(t, key=t.get)
        moderate.append(best in (5.0, 10.0))
        ev_m.append(f"{preset}: best T-Reward at c={best:g} ({t[best]:.2f})")
        best_mod = max(t[5.0], t[10.0])
        rl50, rl10 = by_c[50.0]["rl_reward_mean"], by_c[10.0]["rl_reward_mean"]
        large.append(t[50.0] < best_mod and rl50 < rl10)
        ev_l.append(
            f"{preset}: c=50 T {t[50.0]:.2f} vs best of c=5/10 {best_mod:.2f}; "
            f"RL c=50 {rl50:.2f} vs c=10 {rl10:.2f}"
        )
    return [
        Claim(
            "table1",
            "R-Gap shrinks as c grows (R-Gap at c=50 below c=0 and a negative rank correlation)",
            verdict(shrink),
            ev_s,
        ),
        Claim("table1", "c = 0 gives the worst T-Reward", verdict(worst0), ev_w),
        Claim("table1", "the best T-Reward is at a moderate c (5 or 10)", verdict(moderate), ev_m),
        Claim(
            "table1",
            "very large c (50) hurts training: T-Reward and RL-Reward below c = 5/10",
            verdict(large),
            ev_l,
        ),
    ]


def claims_reduced_sensing(rows: Sequence[dict]) -> list[Claim]:
    """Reduced sensing costs (the paper's N5_M4* rows against N5_M4): a lower T-Reward at every
    c, and a larger R-Gap at c = 0, its CI above N5_M4's."""
    text = (
        "reduced sensing (N5_M4*) is below N5_M4 at every c, with a larger R-Gap at c = 0 "
        "(CIs apart)"
    )
    star = {r["c"]: r for r in select(rows, preset="N5_M4*")}
    full = {r["c"]: r for r in select(rows, preset="N5_M4")}
    cs = [c for c in TABLE1_C if c in star and c in full]
    if 0.0 not in cs:
        return [Claim("table1", text, "not checked (a cell is missing)", [])]
    below = [star[c]["t_reward_mean"] < full[c]["t_reward_mean"] for c in cs]
    wider = star[0.0]["r_gap_ci_lo"] > full[0.0]["r_gap_ci_hi"]
    ev = [
        "T-Reward N5_M4* vs N5_M4: "
        + ", ".join(
            f"c={c:g} {star[c]['t_reward_mean']:.2f} vs {full[c]['t_reward_mean']:.2f}" for c in cs
        ),
        f"R-Gap at c=0: N5_M4* {mean_ci(star[0.0], 'r_gap')} vs N5_M4 "
        f"{mean_ci(full[0.0], 'r_gap')}",
    ]
    return [Claim("table1", text, verdict([all(below) and wider]), ev)]


TARGET = Target(
    name="table1",
    title="Table I: T-Reward and R-Gap of Bi-CL for each penalty scale c (route task)",
    paper="Table I",
    algos=("bicl",),
    episodes=ROUTE_EPISODES,
    build=cells,
    files={"table1.md": (), "table1.tex": ()},
    write=write,
    section=section,
    claims=lambda results: claims_table1(results.rows) + claims_reduced_sensing(results.rows),
)
