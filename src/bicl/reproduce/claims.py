"""Claims of `docs/reproduce.md` and their verdicts, computed from the rows (never by hand):
the pieces every target's checks share."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

#: "comparable" final reward (route comparison, Table II): at most this fraction of |baseline|
#: below the baseline, or overlapping 95% CIs
COMPARABLE_TOL = 0.05


@dataclasses.dataclass
class Claim:
    """One checked claim: ``verdict`` is ``held``, ``partly held (k/n)``, ``did not hold`` or
    ``not checked`` (with why); ``evidence`` lists the numbers the verdict rests on."""

    target: str
    claim: str
    verdict: str
    evidence: list[str]


def verdict(results: Sequence[bool]) -> str:
    """The verdict of a claim checked once per preset / configuration."""
    if not results:
        return "not checked"
    k = sum(bool(r) for r in results)
    if k == len(results):
        return "held"
    if k == 0:
        return "did not hold"
    return f"partly held ({k}/{len(results)})"


def overlap(a: dict, b: dict, metric: str = "t_reward") -> bool:
    """Whether the 95% CIs of ``metric`` in rows ``a`` and ``b`` overlap."""
    return not (
        a[f"{metric}_ci_hi"] < b[f"{metric}_ci_lo"] or b[f"{metric}_ci_hi"] < a[f"{metric}_ci_lo"]
    )


def comparable(ours: dict, base: dict) -> bool:
    """Bi-CL's final T-Reward is not clearly below the baseline's (see COMPARABLE_TOL)."""
    slack = COMPARABLE_TOL * abs(base["t_reward_mean"])
    return ours["t_reward_mean"] >= base["t_reward_mean"] - slack or overlap(ours, base)


def episodes_or_never(v: int | None) -> float:
    """A convergence episode for comparison: not converged counts as never (infinity)."""
    return math.inf if v is None else float(v)


def _ranks(v: Sequence[float]) -> np.ndarray:
    """Ranks with ties averaged (R-Gaps are often exactly equal, e.g. 0 once aligned)."""
    v = np.asarray(v, np.float64)
    order = np.argsort(v, kind="stable")
    ranks = np.empty(len(v))
    ranks[order] = np.arange(len(v), dtype=np.float64)
    for value in np.unique(v):
        tie = v == value
        ranks[tie] = ranks[tie].mean()
    return ranks


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (0 when either side is constant)."""
    rx, ry = _ranks(x), _ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])
