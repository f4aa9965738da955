"""Lower-level (guard) solvers."""

from bicl.solvers.lower_level import solve_guards

__all__ = ["solve_guards"]
