"""Name -> environment factories. ``bicl.make`` is the only place that reads env names.

A name is ``family/rest`` for a registered family (``route/N4_M4``, ``graph/dense_3_10/0``), or
a user task ``path/to/file.py:factory`` / ``package.module:factory``: ``factory(**overrides)``
(a function or the Environment class itself) must return an :class:`Environment`
(``docs/protocol.md``).
"""

from __future__ import annotations

import fnmatch
import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bicl.errors import InvalidParamError, UnknownEnvError
from bicl.tasks.protocol import Environment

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


def _globbing(part: str) -> bool:
    """A shell-style pattern, unless the name itself is registered (``route/N5_M4*``)."""
    return any(ch in part for ch in "*?[") and part not in list_envs()


def is_pattern(name: str) -> bool:
    """Whether ``name`` names a group: a shell-style pattern (``*``, ``?``, ``[...]``) that is
    not itself a registered name, and/or several names or patterns joined by commas."""
    if not isinstance(name, str) or ":" in name:
        return False
    return "," in name or _globbing(name)


def expand(name: str) -> list[str]:
    """The environment names a name stands for: itself, or for a group (:func:`is_pattern`,
    e.g. ``graph/dense_3_10/*`` or ``graph/dense_3_10/0,graph/dense_3_10/1``) every named
    environment each part matches, in order, without repeats. A part that matches nothing
    is an ``UnknownEnvError``."""
    if not is_pattern(name):
        return [name]
    names: list[str] = []
    for part in name.split(","):
        part = part.strip()
        if not _globbing(part):
            matched = [part]
        else:
            matched = [n for n in list_envs() if fnmatch.fnmatchcase(n, part)]
        if not part or not matched:
            raise UnknownEnvError(
                f"no environment matches {part!r}; e.g. graph/dense_3_10/* (one configuration's "
                "graphs) or names joined by commas"
            )
        names += [n for n in matched if n not in names]
    return names


def make(name: str, **overrides: Any) -> Environment:
    """Build an environment by name, e.g. ``make("route/N4_M4", v_max=2.0)``.

    Raises ``UnknownEnvError`` (a ``ValueError``) for unknown names and ``InvalidParamError``
    for invalid overrides.
    """
    _load_builtin()
    if not isinstance(name, str) or not name:
        raise UnknownEnvError(f"environment name must be a non-empty string, got {name!r}")
    if ":" in name:
        return _make_user_task(name, overrides)
    family, _, rest = name.partition("/")
    if family not in _FAMILIES:
        raise UnknownEnvError(
            f"unknown environment {name!r}; families: {', '.join(sorted(_FAMILIES))}"
        )
    return _FAMILIES[family](rest or None, **overrides)


# Task modules that register themselves on import; a new built-in task adds its module here.
_BUILTIN = ("bicl.tasks.route.env", "bicl.tasks.graph.spec")


def _load_builtin() -> None:
    for module in _BUILTIN:
        importlib.import_module(module)


def for_class(env: Any, table: dict) -> tuple[bool, Any]:
    """``(found, value)``: the entry of ``table`` (class -> value) for ``env``'s class or its
    nearest base class in it, so a subclass of a built-in task gets its base's entry."""
    for cls in type(env).__mro__:
        if cls in table:
            return True, table[cls]
    return False, None


# ---- user tasks: ``file.py:factory`` or ``module:factory`` ----------
_USER_MODULES: dict[str, Any] = {}


def canonical_name(name: str) -> str:
    """``name`` with a user task's file made absolute (what a run directory records, so that
    ``--resume`` finds the file from any working directory); other names unchanged."""
    where, sep, attr = name.rpartition(":")
    if sep and where.endswith(".py"):
        return f"{Path(where).expanduser().resolve()}:{attr}"
    return name


def _user_module(where: str):
    if where.endswith(".py"):
        path = Path(where).expanduser().resolve()
        key = str(path)
        if key not in _USER_MODULES:
            if not path.is_file():
                raise UnknownEnvError(f"task file {where} does not exist")
            # a stable module name per file: dataclasses and pickling look classes up in it
            digest = hashlib.sha256(key.encode()).hexdigest()[:12]
            mod_name = f"bicl_user_task_{path.stem}_{digest}"
            spec = importlib.util.spec_from_file_location(mod_name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            try:
                spec.loader.exec_module(module)
            except Exception as err:  # the user's code: report it on one line
                del sys.modules[mod_name]
                raise UnknownEnvError(
                    f"cannot import task file {where}: {type(err).__name__}: {err}"
                ) from None
            _USER_MODULES[key] = module
        return _USER_MODULES[key]
    try:
        return importlib.import_module(where)
    except Exception as err:
        raise UnknownEnvError(
            f"cannot import task module {where!r}: {type(err).__name__}: {err}"
        ) from None


def _make_user_task(name: str, overrides: dict[str, Any]) -> Environment:
    where, _, attr = name.rpartition(":")
    if not where or not attr.isidentifier():
        raise UnknownEnvError(f"a user task is FILE.py:FACTORY or MODULE:FACTORY, got {name!r}")
    factory = getattr(_user_module(where), attr, None)
    if not callable(factory):
        raise UnknownEnvError(f"{where} defines no callable {attr!r}")
    try:
        env = factory(**overrides)
    except (TypeError, ValueError) as err:
        if isinstance(err, InvalidParamError):
            raise
        raise InvalidParamError(f"{name}: {err}") from None
    if not isinstance(env, Environment):
        raise InvalidParamError(f"{name} returned {type(env).__name__}, not a bicl.Environment")
    return env
