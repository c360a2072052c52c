"""Value checks that name what they check: one line a user can act on.

Each check names the argument as the library spells it (``payload``, ``out``) and raises an
:class:`~delta4_env.errors.ArgumentError` (a ``ValueError``), which the CLI shows under the
argument's flag (``--payload``); ``error`` picks another ``ValueError`` subclass (e.g. a
configuration file's ``ConfigError``, whose messages name the file's key). Shared by the
library, the training configuration (:mod:`agents.config`) and the CLI.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

from delta4_env.errors import ArgumentError


def fail(error: type[Exception], name: str, problem: str) -> Exception:
    """The exception ``error`` for ``name`` ``problem`` (an :class:`ArgumentError` keeps the
    argument's name apart, so a front end can rename it)."""
    if issubclass(error, ArgumentError):
        return error(name, problem)
    return error(f"{name} {problem}")


def check_int(
    value: Any,
    name: str,
    low: int,
    high: int | None = None,
    why: str = "",
    error: type[Exception] = ArgumentError,
) -> int:
    """``value`` as an int within low..high, else ``error`` naming ``name`` (``why``: a reason
    appended to the upper bound, e.g. " (what a machine can hold)")."""
    if isinstance(value, bool) or not isinstance(value, int):
        span = f"{low}..{high}" if high is not None else f">= {low}"
        raise fail(error, name, f"must be an integer {span}, got {value!r}")
    if value < low:
        raise fail(error, name, f"must be >= {low}, got {value}")
    if high is not None and value > high:
        raise fail(error, name, f"must be <= {high}{why}, got {value}")
    return value


def check_number(
    value: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    unit: str = "",
    error: type[Exception] = ArgumentError,
) -> float:
    """``value`` as a finite float within [low, high] ((low, high] with ``low_open``), else
    ``error`` naming ``name``; ``unit`` names what it counts ("seconds", "kg")."""
    if low is not None and high is not None:
        span = f"in {'(' if low_open else '['}{low:g}, {high:g}]"
    elif low is not None:
        span = f"> {low:g}" if low_open else f">= {low:g}"
    else:
        span = "" if high is None else f"<= {high:g}"
    what = f"a finite number{f' of {unit}' if unit else ''}{f' {span}' if span else ''}"
    ok = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        raise fail(error, name, f"must be {what}, got {value!r}")
    return float(value)


def read_text(
    path: Any, what: str, error: type[Exception] = ValueError, argument: str | None = None
) -> str:
    """The UTF-8 text of the file ``path``; every failure one ``error`` naming ``what`` and the
    path (not found, a directory, unreadable, not UTF-8), or, given ``argument``, an
    :class:`ArgumentError` of that argument."""
    p = Path(path)
    try:
        return p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        problem = f"{what} {p} not found"
    except IsADirectoryError:
        problem = f"{what} {p} is a directory"
    except UnicodeDecodeError:
        problem = f"{what} {p} is not UTF-8 text"
    except OSError as exc:
        problem = f"cannot read {what} {p} ({exc.strerror or exc})"
    if argument is not None:
        raise ArgumentError(argument, f": {problem}") from None
    raise error(problem) from None


def check_text_file(path: Any, argument: str, what: str = "file") -> Path:
    """An existing, readable UTF-8 text file (a gains or description file), else an
    :class:`ArgumentError` of ``argument``."""
    if not isinstance(path, str | os.PathLike) or not str(path).strip():
        raise ArgumentError(argument, f"must be the path of a {what}, got {path!r}")
    read_text(path, what, argument=argument)
    return Path(path)


def check_out_dir(path: Any, argument: str = "out") -> Path:
    """A directory that is, or can be, created and written: refused (nothing created) when it
    is an existing file, lies under a file, or its nearest existing parent is not writable."""
    if not isinstance(path, str | os.PathLike) or not str(path).strip():
        raise ArgumentError(argument, f"must be a directory path, got {path!r}")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ArgumentError(argument, f"{p}: exists and is not a directory")
    parent = p
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise ArgumentError(argument, f"{p}: {parent} is a file, not a directory")
    try:  # os.access says yes to root on a read-only file system: try it
        tempfile.TemporaryDirectory(dir=parent, prefix=".delta4-probe-").cleanup()
    except OSError as exc:
        raise ArgumentError(
            argument, f"{p}: cannot write in {parent} ({exc.strerror or exc})"
        ) from None
    return p
