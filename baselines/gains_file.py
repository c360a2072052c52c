"""``gains.toml``: one controller's gains in a file (written by ``delta4 tune``).

Format::

    controller = "ssmc"          # a section of Table 1: pid, spid, smc or ssmc

    [gains]                      # every gain of that controller, a number or 4 numbers
    lam = [270.0, 270.0, 250.0, 240.0]
    k = [0.2, 0.18, 0.15, 0.2]
    eta = [0.025, 0.025, 0.025, 0.025]
    beta = [2.0, 2.0, 2.0, 2.0]

    [meta]                       # optional, free: how the gains were found
    objective = "sync"

Units are Table 1's (see :mod:`baselines.gains`). :func:`load_gains` validates the gains with
the controller's own dataclass; every error names the file and the field.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from baselines.gains import SECTIONS, GainsError, _Gains, from_mapping
from delta4_env.checks import read_text

TOP_KEYS = ("controller", "gains", "meta")


def load_gains(path: str | Path) -> tuple[str, _Gains]:
    """(controller name, gains object) from a gains file; GainsError naming file and field."""
    path = Path(path)
    return parse_gains(read_text(path, "gains file", GainsError), str(path))


def parse_gains(text: str, source: str = "gains.toml") -> tuple[str, _Gains]:
    """:func:`load_gains` of a file's text; ``source`` names it in errors."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GainsError(f"malformed gains file {source}: {exc}") from None
    unknown = sorted(set(doc) - set(TOP_KEYS))
    if unknown:
        raise GainsError(f"{source}: unknown key(s) {unknown}; valid: {list(TOP_KEYS)}")
    name = doc.get("controller")
    if not isinstance(name, str):
        raise GainsError(f"{source}: 'controller' must be one of {list(SECTIONS)}, got {name!r}")
    key = name.strip().lower()
    if key not in SECTIONS:
        raise GainsError(f"{source}: controller {name!r} has no gains; valid: {list(SECTIONS)}")
    table = doc.get("gains")
    if not isinstance(table, dict):
        raise GainsError(f"{source}: missing table [gains]")
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise GainsError(f"{source}: 'meta' must be a table")
    return key, from_mapping(SECTIONS[key], table, f"{source} [gains]")


def load_meta(path: str | Path) -> dict[str, Any]:
    """The ``[meta]`` table of a gains file (empty if none); the file is validated first."""
    load_gains(path)
    return dict(tomllib.loads(Path(path).read_text()).get("meta", {}))


def _value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{where}: {v!r} cannot be written to TOML")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x, where) for x in v) + "]"
    if hasattr(v, "item"):  # numpy scalars
        return _value(v.item(), where)
    raise ValueError(f"{where}: cannot write {type(v).__name__} {v!r} to TOML")


def dumps_gains(name: str, gains: _Gains, meta: Mapping[str, Any] | None = None) -> str:
    """The text of a gains file; ``meta`` holds numbers, strings, booleans or lists of them."""
    key = name.strip().lower()
    if key not in SECTIONS:
        raise GainsError(f"controller {name!r} has no gains; valid: {list(SECTIONS)}")
    if type(gains) is not SECTIONS[key]:
        raise GainsError(
            f"gains for {key!r} must be {SECTIONS[key].__name__}, got {type(gains).__name__}"
        )
    lines = [
        "# Controller gains (units of Table 1, see baselines/gains.py); "
        "read by baselines.gains_file.load_gains",
        f"controller = {_value(key, 'controller')}",
        "",
        "[gains]",
    ]
    lines += [f"{f} = {_value(list(getattr(gains, f)), f)}" for f in gains.field_names()]
    if meta:
        lines += ["", "[meta]"]
        for k, v in meta.items():
            if v is None:
                continue
            lines.append(f"{k} = {_value(v, f'meta.{k}')}")
    return "\n".join(lines) + "\n"


def save_gains(
    path: str | Path, name: str, gains: _Gains, meta: Mapping[str, Any] | None = None
) -> Path:
    """Write a gains file (re-read and checked before returning)."""
    path = Path(path)
    text = dumps_gains(name, gains, meta)
    parse_gains(text, str(path))
    path.write_text(text)
    return path


__all__ = ["dumps_gains", "load_gains", "load_meta", "parse_gains", "save_gains"]
