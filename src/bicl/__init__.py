"""bicl: Bi-level Coordination Learning for multi-robot teams, in pure JAX."""

from bicl import _xla  # noqa: F401  (first: sets XLA flags before JAX starts)
from bicl.analysis.optimum import OptimumResult, exact_optimum
from bicl.errors import BiclError, InvalidParamError, TooLargeError, UnknownEnvError
from bicl.solvers.alignment import alignment_penalty, penalty_schedule
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.protocol import (
    ContinuousMoves,
    DiscreteMoves,
    Environment,
    ExactSpace,
    Step,
    step,
)
from bicl.tasks.registry import list_envs, make
from bicl.version import __version__ as __version__

__all__ = [
    "BiclError",
    "ContinuousMoves",
    "DiscreteMoves",
    "Environment",
    "ExactSpace",
    "InvalidParamError",
    "OptimumResult",
    "Step",
    "TooLargeError",
    "UnknownEnvError",
    "alignment_penalty",
    "exact_optimum",
    "list_envs",
    "make",
    "penalty_schedule",
    "solve_guards",
    "step",
]
