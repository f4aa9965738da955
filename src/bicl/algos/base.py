"""The algorithm registry: names -> the modules of Bi-CL and the baselines.

The interface they implement (:class:`Algorithm`, :class:`HParams`, :class:`TrainConfig`) is
defined in :mod:`bicl.rl.algorithm`, below the learners, and re-exported here.
"""

from __future__ import annotations

import importlib

from bicl.errors import BiclError
from bicl.rl.algorithm import Algorithm, HParams, TrainConfig

__all__ = ["ALGORITHMS", "Algorithm", "HParams", "TrainConfig", "get_algorithm"]


#: algorithm name -> "module:Class"; each algorithm is one module
ALGORITHMS: dict[str, str] = {
    "bicl": "bicl.algos.bicl:BiCL",
    "maddpg": "bicl.algos.maddpg:MADDPG",
    "qmix": "bicl.algos.qmix:QMIXBaseline",
    "mappo": "bicl.algos.mappo:MAPPO",
}


def get_algorithm(name: str) -> type[Algorithm]:
    """The algorithm class registered as ``name``."""
    if name not in ALGORITHMS:
        raise BiclError(f"unknown algorithm {name!r}; known: {', '.join(sorted(ALGORITHMS))}")
    module, cls = ALGORITHMS[name].split(":")
    return getattr(importlib.import_module(module), cls)
