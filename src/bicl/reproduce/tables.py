"""Writing rows: CSV/JSON files and the number formats of the Markdown and LaTeX tables."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path

from bicl.experiments.rundir import atomic_write_json, atomic_write_text


def csv_text(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """``rows`` as CSV with header ``columns``: empty for None, per-seed lists as JSON, floats
    by ``repr`` (every digit kept)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        out = []
        for k in columns:
            v = r.get(k)
            if v is None:
                out.append("")
            elif isinstance(v, list):
                out.append(json.dumps(v))  # per-seed values: a JSON list in one cell
            elif isinstance(v, float):
                out.append(repr(v))
            else:
                out.append(str(v))
        w.writerow(out)
    return buf.getvalue()


def write_rows(
    folder: Path, stem: str, rows: Sequence[dict], columns: Sequence[str], as_json: bool = False
) -> None:
    """``<stem>.csv`` in ``folder`` (and ``<stem>.json``, one record per row, if ``as_json``)."""
    atomic_write_text(folder / f"{stem}.csv", csv_text(rows, columns))
    if as_json:
        atomic_write_json(folder / f"{stem}.json", [{k: r.get(k) for k in columns} for r in rows])


def fmt(v: float | None, digits: int = 2) -> str:
    """A number for a table; ``—`` for None or a non-finite value."""
    return (
        "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"
    )


def mean_ci(r: dict, metric: str) -> str:
    """``mean [lo, hi]`` of ``metric`` in a row."""
    return f"{fmt(r[f'{metric}_mean'])} [{fmt(r[f'{metric}_ci_lo'])}, {fmt(r[f'{metric}_ci_hi'])}]"


def pct(v: float | None) -> str:
    """A fraction as a percentage; ``—`` for None or a non-finite value."""
    return "—" if v is None or not math.isfinite(v) else f"{v:.1%}"


def episode_text(v: int | None) -> str:
    """A convergence episode in words."""
    return "not converged" if v is None else f"episode {v}"


def latex_table(
    placement: str, caption: str, spec: str, head: Sequence[str], body: Sequence[str], label: str
) -> str:
    """A booktabs LaTeX table in the paper's style: ``head`` lines between the top and middle
    rules, then ``body``."""
    return (
        "\n".join(
            [
                rf"\begin{{table}}[{placement}]",
                r"    \centering",
                rf"    \caption{{{caption}}}",
                r"    \small",
                r"    \setlength{\tabcolsep}{2.5pt}",
                rf"    \begin{{tabular}}{{{spec}}}",
                r"        \toprule",
                *head,
                r"        \midrule",
                *body,
                r"        \bottomrule",
                r"    \end{tabular}",
                rf"    \label{{{label}}}",
                r"\end{table}",
            ]
        )
        + "\n"
    )


def select(rows: Sequence[dict], **where) -> list[dict]:
    """The rows whose keys equal ``where``'s values."""
    return [r for r in rows if all(r.get(k) == v for k, v in where.items())]


def image(out: Path, rel: str, alt: str) -> list[str]:
    """A Markdown image line for ``rel`` (relative to ``out``) if that figure has been drawn."""
    return [f"![{alt}]({rel})", ""] if (out / rel).exists() else []
