"""Who observes whom: the fixed communication networks shared by the built-in tasks.

A task's observation model is one of three (`docs/environments.md`, "Observation models"):

* a **ring network** of ``comm_neighbours = k``: robot ``i`` receives the states of the ``k``
  robots after it on a ring, ``i+1, ..., i+k (mod n)``. Every robot observes exactly ``k``
  teammates, so ``k`` runs from 0 (each robot alone) to ``n - 1`` (everyone). The paper presets
  use it;
* an explicit ``comm_graph``: any fixed bool[n, n] matrix, ``comm_graph[i, j]`` = ``i``
  observes ``j``;
* a **sensing range** (the task's radius parameter): ``i`` observes ``j`` while they are close,
  so the neighbourhood changes as the robots move.

Only one of them may be given; the range is the fallback when neither network is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from bicl.tasks.params import ErrorType, bool_matrix, integer

__all__ = ["NETWORK_KEYS", "comm_network", "paper_neighbours", "ring_network", "with_observation"]

#: The parameters that name a fixed network.
NETWORK_KEYS = ("comm_graph", "comm_neighbours")


def paper_neighbours(n_robots: int) -> int:
    """Teammates each robot observes in the paper presets: half the team, rounded down."""
    return n_robots // 2


def with_observation(
    preset: Mapping[str, Any], overrides: Mapping[str, Any], range_key: str
) -> dict[str, Any]:
    """``preset`` updated by ``overrides``, where an observation model the user chose replaces
    the preset's: any of ``comm_graph``, ``comm_neighbours`` or ``range_key`` in ``overrides``
    drops the preset's values of all three."""
    keys = (*NETWORK_KEYS, range_key)
    if any(k in overrides for k in keys):
        preset = {k: v for k, v in preset.items() if k not in keys}
    return {**preset, **overrides}


def ring_network(n_robots: int, k: int) -> np.ndarray:
    """bool[n, n]: robot ``i`` observes ``i+1, ..., i+k`` (mod n); no self-links."""
    idx = np.arange(n_robots)
    ahead = (idx[None, :] - idx[:, None]) % n_robots  # steps from i forward to j
    return (ahead >= 1) & (ahead <= k)


def comm_network(
    cfg: Mapping[str, Any],
    given: set[str] | frozenset[str],
    n_robots: int,
    range_key: str,
    error: ErrorType,
) -> np.ndarray | None:
    """The fixed network of a task's parameters ``cfg``, or None (observe by ``range_key``).

    ``given`` are the parameter names the caller set (preset or user), so that a network and a
    range set together are refused rather than one silently ignored. Raises ``error`` with a
    one-line message naming the parameters.
    """
    chosen = [k for k in (*NETWORK_KEYS, range_key) if k in given and cfg[k] is not None]
    if len(chosen) > 1:
        raise error(
            f"{' and '.join(chosen)} both choose whom a robot observes; set one of them "
            f"(and the other to null, e.g. --set {chosen[0]}=null)"
        )
    if cfg["comm_graph"] is not None:
        return bool_matrix("comm_graph", cfg["comm_graph"], (n_robots, n_robots), error=error)
    if cfg["comm_neighbours"] is not None:
        k = integer(
            "comm_neighbours",
            cfg["comm_neighbours"],
            low=0,
            high=n_robots - 1,
            what=f"an integer in [0, n_robots - 1 = {n_robots - 1}] (teammates observed)",
            error=error,
        )
        return ring_network(n_robots, k)
    return None
