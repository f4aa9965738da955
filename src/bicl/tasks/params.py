"""Validators for environment parameters, shared by the built-in tasks (and usable by user tasks).

Each validator takes the parameter's ``name`` and the ``value`` a user gave and returns it in a
plain form (``float``, ``int`` or a numpy array) or raises ``error`` (``InvalidParamError`` by
default) with a one-line message that names the parameter. The rules are the same everywhere:

* ``bool`` is never a number (``True`` is not ``1``), and strings are never parsed: command-line
  ``--set`` values and JSON files already give numbers. The one exception: where infinity is
  allowed, the strings ``"inf"``/``"-inf"`` (and ``"infinity"``) are read as infinity, because
  strict JSON has no infinity and our graph files and run configurations write it that way;
* NaN is always refused, and so is infinity unless ``allow_inf``;
* Python and numpy numbers and 0-d numeric arrays (numpy or JAX) are accepted;
* tables are lists (or tuples, or numpy/JAX arrays) of exactly the expected shape: ragged lists,
  wrong shapes and nested wrong types are refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from bicl.errors import InvalidParamError

__all__ = ["INF_WORDS", "INT32_MAX", "bool_matrix", "int_table", "integer", "matrix", "number"]

#: Largest count or horizon (robots, nodes, steps): JAX counts and indexes them as int32.
INT32_MAX = 2**31 - 1

#: Strings read as infinity by :func:`number` when ``allow_inf`` (lower case).
INF_WORDS = frozenset({"inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"})

ErrorType = type[InvalidParamError]


def _show(value: Any) -> str:
    """A short one-line repr of ``value`` for messages (numpy reprs span lines)."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."


def _fmt(bound: float) -> str:
    b = float(bound)
    return str(int(b)) if b.is_integer() and abs(b) < 1e15 else repr(b)


def _real(value: Any) -> float | None:
    """``value`` as a float if it is a real number (not a bool, not a string), else ``None``."""
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, int | np.integer):
        try:
            return float(value)
        except OverflowError:  # a Python int beyond float range
            return math.inf if value > 0 else -math.inf
    if isinstance(value, float | np.floating):
        return float(value)
    if isinstance(value, np.ndarray | jax.Array) and value.ndim == 0 and value.dtype.kind in "iuf":
        return float(np.asarray(value))
    return None


def _bounds(low, high, low_inclusive: bool, high_inclusive: bool) -> str:
    """``"in (0, 1]"``, ``">= 1"``, ``"< 5"`` or ``""``."""
    if low is not None and high is not None:
        left, right = "[" if low_inclusive else "(", "]" if high_inclusive else ")"
        return f"in {left}{_fmt(low)}, {_fmt(high)}{right}"
    if low is not None:
        return f"{'>=' if low_inclusive else '>'} {_fmt(low)}"
    if high is not None:
        return f"{'<=' if high_inclusive else '<'} {_fmt(high)}"
    return ""


def _inside(x: float, low, high, low_inclusive: bool, high_inclusive: bool) -> bool:
    if low is not None and not (x >= low if low_inclusive else x > low):
        return False
    return high is None or (x <= high if high_inclusive else x < high)


def number(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    allow_inf: bool = False,
    what: str | None = None,
    error: ErrorType = InvalidParamError,
) -> float:
    """``value`` as a float: a real number, not NaN, finite unless ``allow_inf``, within bounds.

    ``low``/``high`` bound the value (inclusive unless ``low_inclusive``/``high_inclusive`` is
    false). ``what`` replaces the default description of the expected value in messages, e.g.
    ``"a finite number >= 0"``. Raises ``error`` with a one-line message naming ``name``.
    """
    x = _real(value)
    if x is None and allow_inf and isinstance(value, str) and value.lower() in INF_WORDS:
        x = float(value)
    if x is None or math.isnan(x):
        raise error(f"{name} must be a number, got {'nan' if x is not None else _show(value)}")
    desc = _bounds(low, high, low_inclusive, high_inclusive)
    if math.isinf(x) and not allow_inf:
        expected = what or ("a finite number " + desc).strip()
        raise error(f"{name} must be {expected}, got {_show(value)}")
    if not _inside(x, low, high, low_inclusive, high_inclusive):
        raise error(f"{name} must be {what or desc}, got {x}")
    return x


def integer(
    name: str,
    value: Any,
    *,
    low: int | None = None,
    high: int | None = None,
    what: str | None = None,
    error: ErrorType = InvalidParamError,
) -> int:
    """``value`` as an int: an integer or an integral float (``3.0``), never a bool or a string.

    ``low``/``high`` are inclusive bounds; ``what`` replaces the default description of the
    expected value in messages. Raises ``error`` with a one-line message naming ``name``.
    """
    if isinstance(value, bool | np.bool_):
        raise error(f"{name} must be an integer, got {value!r}")
    if isinstance(value, int | np.integer):
        out = int(value)  # exact, even beyond float range
    else:
        x = _real(value)
        if x is None or math.isnan(x):
            shown = "nan" if x is not None else _show(value)
            raise error(f"{name} must be a number, got {shown}")
        if not x.is_integer():  # also refuses inf
            raise error(f"{name} must be an integer, got {_show(value)}")
        out = int(x)
    # name only the violated side: "n_robots must be >= 1", not an interval up to a size cap
    if low is not None and out < low:
        raise error(f"{name} must be {what or _bounds(low, None, True, True)}, got {_show(out)}")
    if high is not None and out > high:
        raise error(f"{name} must be {what or _bounds(None, high, True, True)}, got {_show(out)}")
    return out


def flag(name: str, value: Any, *, error: ErrorType = InvalidParamError) -> bool:
    """``value`` as a bool: ``true``/``false`` only (not 0/1, not a string)."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise error(f"{name} must be true or false, got {_show(value)}")


# --------------------------------------------------------------------------------------------
# tables


def _describe(shape: tuple[int | None, ...], noun: str) -> str:
    """``"a list of rows of 4 numbers"``, ``"a 3x3 matrix of 0/1 entries"``, ..."""
    if len(shape) == 1:
        return f"a list of {'' if shape[0] is None else f'{shape[0]} '}{noun}"
    if all(s is not None for s in shape):
        return f"a {'x'.join(str(s) for s in shape)} matrix of {noun}"
    inner = _describe(shape[1:], noun)[len("a list of ") :] if len(shape) == 2 else "lists"
    rows = "rows" if shape[0] is None else f"{shape[0]} rows"
    return f"a list of {rows} of {inner}"


def _table(
    name: str,
    value: Any,
    shape: tuple[int | None, ...],
    leaf: Callable[[Any], Any],
    dtype: type,
    noun: str,
    what: str | None,
    error: ErrorType,
) -> np.ndarray:
    """An array of ``shape`` (``None`` = any size) whose entries pass ``leaf``.

    ``leaf(x)`` returns the converted entry or a string naming what it should have been. Lists,
    tuples and numpy/JAX arrays are walked as nested lists, so entries of arrays obey the same
    rules as entries of lists (a bool array is not a table of numbers).
    """
    ndim = len(shape)
    expected = what or _describe(shape, noun)

    def bad_shape() -> InvalidParamError:
        return error(f"{name} must be {expected}, got {_show(value)}")

    def walk(v: Any, path: tuple[int, ...]) -> Any:
        if isinstance(v, np.ndarray | jax.Array):
            v = np.asarray(v).tolist()  # Python scalars, so bools stay bools
        if len(path) == ndim:
            out = leaf(v)
            if isinstance(out, str):
                where = "".join(f"[{i}]" for i in path)
                raise error(f"{name} must hold {out} only, got {_show(v)} at {where}")
            return out
        if not isinstance(v, list | tuple):
            raise bad_shape()
        return [walk(x, (*path, i)) for i, x in enumerate(v)]

    nested = walk(value, ())
    try:
        arr = np.asarray(nested, dtype=dtype)
    except ValueError:  # ragged rows
        raise bad_shape() from None
    if arr.size == 0 and arr.ndim < ndim:  # [] for a table: no rows
        arr = arr.reshape(0, *(0 if s is None else s for s in shape[1:]))
    if arr.ndim != ndim or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        raise bad_shape()
    return arr


def _float_leaf(allow_inf: bool) -> Callable[[Any], float | str]:
    def leaf(v: Any) -> float | str:
        x = _real(v)
        if x is None or math.isnan(x):
            return "numbers"
        if math.isinf(x) and not allow_inf:
            return "finite numbers"
        return x

    return leaf


def _int_leaf(v: Any) -> int | str:
    if isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_):
        out = int(v)
    else:
        x = _real(v)
        if x is None or not x.is_integer():  # NaN and inf are not integers
            return "integers"
        out = int(x)
    return out if -(2**63) <= out < 2**63 else "64-bit integers"


def _bit_leaf(v: Any) -> bool | str:
    if isinstance(v, bool | np.bool_):
        return bool(v)
    x = _real(v)
    return bool(x) if x in (0.0, 1.0) else "0/1 entries"


def matrix(
    name: str,
    value: Any,
    shape: tuple[int | None, ...],
    *,
    allow_inf: bool = False,
    what: str | None = None,
    error: ErrorType = InvalidParamError,
) -> np.ndarray:
    """float64 array of ``shape`` (``None`` = any size; ``(None, 4)`` = rows of 4 numbers).

    Entries follow :func:`number` (no bools, strings or NaN; no infinity unless ``allow_inf``).
    An empty list is a table with no rows. ``what`` replaces the default description of the
    expected shape in messages. Raises ``error`` with a one-line message naming ``name``.
    """
    return _table(name, value, shape, _float_leaf(allow_inf), np.float64, "numbers", what, error)


def int_table(
    name: str,
    value: Any,
    width: int,
    *,
    what: str | None = None,
    error: ErrorType = InvalidParamError,
) -> np.ndarray:
    """int64 array ``[k, width]`` of integers (integral floats accepted), e.g. ``[[u, v], ...]``.

    An empty list gives ``k = 0``. Raises ``error`` with a one-line message naming ``name``.
    """
    return _table(name, value, (None, width), _int_leaf, np.int64, "integers", what, error)


def bool_matrix(
    name: str,
    value: Any,
    shape: tuple[int, ...],
    *,
    what: str | None = None,
    error: ErrorType = InvalidParamError,
) -> np.ndarray:
    """bool array of exactly ``shape`` whose entries are bools or the numbers 0 and 1.

    Other numbers (``2``, ``0.5``) are refused rather than read as true. Raises ``error`` with a
    one-line message naming ``name``.
    """
    return _table(name, value, shape, _bit_leaf, bool, "0/1 entries", what, error)
