"""Algorithms: one module each, behind the :class:`bicl.algos.base.Algorithm` interface."""

from bicl.algos.base import ALGORITHMS, Algorithm, HParams, TrainConfig, get_algorithm

__all__ = ["ALGORITHMS", "Algorithm", "HParams", "TrainConfig", "get_algorithm"]
