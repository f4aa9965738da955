"""Helpers shared by sub-commands: ``--set key=value`` overrides and building the environment."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from bicl.errors import BiclError
from bicl.tasks.protocol import Environment
from bicl.tasks.registry import make


def parse_key_values(
    items: list[str] | None, flag: str, valid: Callable[[str], bool], what: str
) -> dict[str, Any]:
    """Parse ``["key=value", ...]`` given with ``flag`` into a dict; values are JSON when they
    parse, else strings (``v_max=2`` gives ``2``, ``zones=[[1,2,3,4]]`` a nested list,
    ``name=abc`` the string ``"abc"``). A missing ``=``, a key ``valid`` refuses (``what``
    says what it must be) or a repeated key is a ``BiclError``."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            raise BiclError(f"{flag} expects key=value, got {item!r}")
        if not valid(key):
            raise BiclError(f"{flag} key must be {what}, got {key!r} in {item!r}")
        if key in out:
            raise BiclError(f"{flag} {key} given twice")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Parse ``--set key=value`` items (environment parameters: :func:`parse_key_values`)."""
    return parse_key_values(items, "--set", str.isidentifier, "a parameter name")


def make_env_from_args(name: str, sets: list[str] | None) -> Environment:
    """``bicl.make(name, **parse_overrides(sets))``; every input error is a ``BiclError``."""

    return make(name, **parse_overrides(sets))


def add_set_argument(parser) -> None:
    """Add the repeatable ``--set KEY=VALUE`` option (stored in ``args.sets``) to ``parser``."""
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an environment parameter (value parsed as JSON when possible); repeatable",
    )


def console():
    """A rich console for tables on stdout; when stdout is not a terminal (a pipe, a log) it
    is 120 columns wide instead of rich's 80, so result tables are never cut short."""
    import sys

    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=120)
