"""Value checks that name what they check: one line a user can act on.

Shared by the CLI (:mod:`delta4_env.cli.common`), the training configuration
(:mod:`agents.config`) and anything else that validates user numbers. ``error`` picks the
exception class (a ``ValueError`` subclass, e.g. ``ConfigError``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def check_int(
    value: Any,
    name: str,
    low: int,
    high: int | None = None,
    why: str = "",
    error: type[ValueError] = ValueError,
) -> int:
    """``value`` as an int within low..high, else ``error`` naming ``name`` (``why``: a reason
    appended to the upper bound, e.g. " (what a machine can hold)")."""
    if isinstance(value, bool) or not isinstance(value, int):
        span = f"{low}..{high}" if high is not None else f">= {low}"
        raise error(f"{name} must be an integer {span}, got {value!r}")
    if value < low:
        raise error(f"{name} must be >= {low}, got {value}")
    if high is not None and value > high:
        raise error(f"{name} must be <= {high}{why}, got {value}")
    return value


def check_number(
    value: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    unit: str = "",
    error: type[ValueError] = ValueError,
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
        raise error(f"{name} must be {what}, got {value!r}")
    return float(value)


def read_text(path: Any, what: str, error: type[Exception] = ValueError) -> str:
    """The UTF-8 text of the file ``path``; every failure one ``error`` naming ``what`` and the
    path (not found, a directory, unreadable, not UTF-8)."""
    p = Path(path)
    try:
        return p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise error(f"{what} {p} not found") from None
    except IsADirectoryError:
        raise error(f"{what} {p} is a directory") from None
    except UnicodeDecodeError:
        raise error(f"{what} {p} is not UTF-8 text") from None
    except OSError as exc:
        raise error(f"cannot read {what} {p} ({exc.strerror or exc})") from None
