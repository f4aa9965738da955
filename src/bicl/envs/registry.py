"""Name -> environment factories. ``bicl.make`` is the only place that reads env names."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from bicl.envs.protocol import Environment
from bicl.errors import UnknownEnvError

# family -> factory(rest_of_name or None, **overrides)
_FAMILIES: dict[str, Callable[..., Environment]] = {}
_LISTERS: dict[str, Callable[[], list[str]]] = {}


def register(family: str, factory: Callable[..., Environment], lister: Callable[[], list[str]]):
    """Register a task family: ``make("family/rest", **kw)`` calls ``factory("rest", **kw)``."""
    _FAMILIES[family] = factory
    _LISTERS[family] = lister


def list_envs() -> list[str]:
    """Every named environment that ``make`` accepts."""
    _load_builtin()
    return [name for lister in _LISTERS.values() for name in lister()]


def make(name: str, **overrides: Any) -> Environment:
    """Build an environment by name, e.g. ``make("route/N4_M4", v_max=2.0)``.

    Raises ``UnknownEnvError`` (a ``ValueError``) for unknown names and ``InvalidParamError``
    for invalid overrides.
    """
    _load_builtin()
    if not isinstance(name, str) or not name:
        raise UnknownEnvError(f"environment name must be a non-empty string, got {name!r}")
    family, _, rest = name.partition("/")
    if family not in _FAMILIES:
        raise UnknownEnvError(
            f"unknown environment {name!r}; families: {', '.join(sorted(_FAMILIES))}"
        )
    return _FAMILIES[family](rest or None, **overrides)


# Task modules that register themselves on import; a new built-in task adds its module here.
_BUILTIN = ("bicl.envs.route", "bicl.envs.graph")


def _load_builtin() -> None:
    import importlib

    for module in _BUILTIN:
        importlib.import_module(module)
