"""Statistics for reporting: bootstrap CIs, IQM, convergence episode (`docs/training.md`)."""

from __future__ import annotations

import numpy as np


def bootstrap_ci(
    values, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean over ``values`` (e.g. one value per seed)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return (float("nan"), float("nan"))
    if v.size == 1:
        return (float(v[0]), float(v[0]))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return (float(lo), float(hi))


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% of values (Agarwal et al., 2021)."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if v.size == 0:
        return float("nan")
    lo, hi = int(np.floor(0.25 * v.size)), int(np.ceil(0.75 * v.size))
    return float(v[lo:hi].mean()) if hi > lo else float(v.mean())


def convergence_index(curve, window: int = 10, tol: float = 0.01) -> int | None:
    """First evaluation index ``i`` after which the curve stays within ``tol * |curve[i]|`` of
    ``curve[i]`` for ``window`` consecutive evaluation points; None if it never does."""
    c = np.asarray(curve, dtype=np.float64)
    for i in range(len(c) - window):
        ref = c[i]
        if np.all(np.abs(c[i + 1 : i + 1 + window] - ref) <= tol * max(abs(ref), 1e-12)):
            return i
    return None


def convergence_episode(curve, episodes, window: int = 10, tol: float = 0.01) -> int | None:
    """The training episode of :func:`convergence_index` (None if not converged)."""
    i = convergence_index(curve, window, tol)
    return None if i is None else int(np.asarray(episodes)[i])
