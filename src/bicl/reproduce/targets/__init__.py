"""The paper's tables and figures, one module each; the registry derives everything else.

Each module of :data:`MODULES` defines ``TARGET``, a :class:`~bicl.reproduce.targets.base.Target`
holding that table's or figure's paper numbers, cells, files, figures, report section and claims.
The registry (:data:`TARGETS`), the report's order (:func:`order`) and the command line's choices
(:func:`choices`) come from these modules: adding a target is adding one module and its line in
:data:`MODULES` (or :func:`load` of a module from elsewhere).
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence

from bicl.algos.base import ALGORITHMS
from bicl.errors import BiclError
from bicl.reproduce.experiments import Cell, Settings
from bicl.reproduce.targets.base import Results, Target

__all__ = [
    "MODULES",
    "TARGETS",
    "Results",
    "Target",
    "all_cells",
    "check_algorithms",
    "choices",
    "load",
    "order",
    "register",
    "targets_of",
]

#: the target modules, in the report's order. ``all`` runs them in this order too: table1 first,
#: so that fig-alignment and the Bi-CL cells of fig-route-baselines can reuse its run directories
MODULES: tuple[str, ...] = tuple(
    f"{__name__}.{m}"
    for m in ("table1", "fig_alignment", "fig_route_baselines", "table2", "fig_observability")
)
#: name -> target, in the order they were registered
TARGETS: dict[str, Target] = {}


def register(target: Target) -> Target:
    """Add ``target`` to the registry (after the others); a taken name is an error."""
    if target.name in TARGETS or target.name == "all":
        raise BiclError(f"a reproduction target named {target.name!r} exists already")
    TARGETS[target.name] = target
    return target


def load(module: str) -> Target:
    """Import ``module`` and register its ``TARGET``."""
    return register(importlib.import_module(module).TARGET)


def order() -> tuple[str, ...]:
    """The target names in the report's (and ``all``'s) order."""
    return tuple(TARGETS)


def choices() -> tuple[str, ...]:
    """What ``bicl reproduce`` accepts: every target, and ``all``."""
    return (*order(), "all")


def targets_of(name: str) -> list[Target]:
    """The targets a command-line name stands for (``all`` = every target, in order)."""
    if name == "all":
        return list(TARGETS.values())
    if name not in TARGETS:
        raise BiclError(f"unknown target {name!r}; choose from {', '.join(choices())}")
    return [TARGETS[name]]


def all_cells(settings: Settings, groups: bool = True) -> list[Cell]:
    """Every cell of every target under ``settings`` (the candidates for reuse), with the
    targets' training groups (:meth:`Target.training_groups`) unless ``groups`` is False."""
    return [
        c
        for t in TARGETS.values()
        for c in (t.training_groups(settings) if groups else []) + t.cells(settings)
    ]


def check_algorithms(targets: Sequence[Target]) -> None:
    """A :class:`BiclError` naming every algorithm the targets need that is not registered."""

    missing: dict[str, list[str]] = {}
    for t in targets:
        for algo in t.algos:
            if algo not in ALGORITHMS:
                missing.setdefault(algo, []).append(t.name)
    if missing:
        need = "; ".join(f"{a} (for {', '.join(ts)})" for a, ts in missing.items())
        raise BiclError(
            f"algorithms not available yet: {need}; registered: {', '.join(sorted(ALGORITHMS))} "
            "(bicl.algos.base.ALGORITHMS)"
        )


for _module in MODULES:
    load(_module)
