"""The ``bicl`` command line: a thin shell over the library.

Each sub-command lives in ``bicl.commands.<name>`` and exposes ``add_parser(subparsers)``, which
registers its parser with ``func=`` set to a function ``(args) -> int``. Input errors
(``BiclError``) print one line and exit with code 2, before anything is written.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from bicl.errors import BiclError

# sub-command modules, in the order ``bicl --help`` lists them
COMMANDS: tuple[str, ...] = (
    "train",
    "eval",
    "compare",
    "reproduce",
    "demo",
    "reference",
    "optimum",
    "infoloss",
    "bench",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage too)
        sys.stderr.write(f"bicl: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bicl", description="Bi-level Coordination Learning for robot teams")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"bicl.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bicl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BiclError as err:
        sys.stderr.write(f"bicl: error: {err}\n")
        return 2
    except OSError as err:  # disk full, read-only, name too long, permission: name the path
        where = " ".join(str(f) for f in (err.filename, err.filename2) if f is not None)
        what = err.strerror or type(err).__name__
        sys.stderr.write(f"bicl: error: {what}{': ' + where if where else ''}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("bicl: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
