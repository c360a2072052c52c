"""Controller gains: frozen dataclasses, loaded from Table 1 (``baselines/data/table1.toml``).

Units reading of Table 1 (the paper states none): errors in degrees, u in volts of the
drives' analog torque command (+-8 V = +- the description's ``command_full_scale_torque``).
PID/SPID: Kp in V/deg, KI in V/(deg*s),
KD in V/(deg/s). SMC/SSMC with derivatives per sample (dt = 1 ms): lambda and k per sample,
eta in volts. beta (SPID, SSMC) per second: it multiplies the time integral of eq 10.

Every gain is 4 per-joint values (the diagonal of the paper's diagonal matrices); a single
number is broadcast to all joints. Gains must be finite and > 0, except beta >= 0
(beta = 0 switches the cross-coupling off: SPID = PID, SSMC = SMC). Invalid or unknown
values are refused with a message naming the gain.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from delta4_env.errors import Delta4Error

TABLE1 = "table1.toml"
Joint4 = tuple[float, float, float, float]


class GainsError(Delta4Error, ValueError):
    """A gain is missing, unknown, or has an invalid value."""


#: field metadata: strictly positive gains, and beta (may be 0: no cross-coupling)
_POSITIVE: dict[str, bool] = {"non_negative": False}
_NON_NEGATIVE: dict[str, bool] = {"non_negative": True}


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(
        v, bool | np.bool_
    )


def _joint4(name: str, value: Any) -> Joint4:
    """4 finite floats from a number or a sequence of 4 numbers, else GainsError naming it."""
    items = [value] * 4 if _is_number(value) else value
    if not isinstance(items, list | tuple | np.ndarray) or len(items) != 4:
        raise GainsError(f"gain {name} must be a number or 4 numbers, got {value!r}")
    if not all(_is_number(v) for v in items):
        raise GainsError(f"gain {name} must be a number or 4 numbers, got {value!r}")
    values = tuple(float(v) for v in items)
    if not all(math.isfinite(v) for v in values):
        raise GainsError(f"gain {name} must be finite, got {list(values)}")
    return values  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True)
class _Gains:
    """Validates and normalizes every field to 4 floats on construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            values = _joint4(f.name, getattr(self, f.name))
            if f.metadata.get("non_negative"):
                if min(values) < 0.0:
                    raise GainsError(f"gain {f.name} must be >= 0, got {list(values)}")
            elif min(values) <= 0.0:
                raise GainsError(f"gain {f.name} must be > 0, got {list(values)}")
            object.__setattr__(self, f.name, values)

    def array(self, name: str) -> np.ndarray:
        """One gain as a float64 array (4,)."""
        return np.asarray(getattr(self, name), dtype=np.float64)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))


@dataclasses.dataclass(frozen=True)
class PIDGains(_Gains):
    """Eq 12: Kp (V/deg), KI (V/(deg*s)), KD (V/(deg/s) when derivatives are per second)."""

    kp: Joint4 = dataclasses.field(metadata=_POSITIVE)
    ki: Joint4 = dataclasses.field(metadata=_POSITIVE)
    kd: Joint4 = dataclasses.field(metadata=_POSITIVE)


@dataclasses.dataclass(frozen=True)
class SPIDGains(PIDGains):
    """Eq 13: the PID gains plus the cross-coupling gain beta (1/s, eq 10)."""

    beta: Joint4 = dataclasses.field(metadata=_NON_NEGATIVE)


@dataclasses.dataclass(frozen=True)
class SMCGains(_Gains):
    """Eqs 14-20: lambda (``lam``) and k per time unit, eta (V)."""

    lam: Joint4 = dataclasses.field(metadata=_POSITIVE)
    k: Joint4 = dataclasses.field(metadata=_POSITIVE)
    eta: Joint4 = dataclasses.field(metadata=_POSITIVE)


@dataclasses.dataclass(frozen=True)
class SSMCGains(SMCGains):
    """Eqs 25-31: the SMC gains plus beta (1/s, eq 10)."""

    beta: Joint4 = dataclasses.field(metadata=_NON_NEGATIVE)


#: TOML table name -> dataclass
SECTIONS: dict[str, type[_Gains]] = {
    "pid": PIDGains,
    "spid": SPIDGains,
    "smc": SMCGains,
    "ssmc": SSMCGains,
}

G = TypeVar("G", bound=_Gains)


def from_mapping(cls: type[G], data: Mapping[str, Any], where: str) -> G:
    """Build ``cls`` from a mapping; unknown or missing keys are GainsError naming them."""
    names = cls.field_names()
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise GainsError(f"{where}: unknown gain(s) {unknown}; valid: {list(names)}")
    missing = [n for n in names if n not in data]
    if missing:
        raise GainsError(f"{where}: missing gain(s) {missing}")
    try:
        return cls(**data)
    except GainsError as exc:
        raise GainsError(f"{where}: {exc}") from None


def parse_table(data: Mapping[str, Any], source: str = TABLE1) -> dict[str, _Gains]:
    """All four gain sets from parsed TOML tables [pid], [spid], [smc], [ssmc]."""
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise GainsError(f"{source}: unknown table(s) {unknown}; valid: {list(SECTIONS)}")
    out: dict[str, _Gains] = {}
    for section, cls in SECTIONS.items():
        table = data.get(section)
        if not isinstance(table, dict):
            raise GainsError(f"{source}: missing table [{section}]")
        out[section] = from_mapping(cls, table, f"{source} [{section}]")
    return out


def load_table(path: str | Path | None = None) -> dict[str, _Gains]:
    """Parse a gains file; ``None`` loads Table 1 shipped with the package (cached)."""
    if path is None:
        return dict(_table1())
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise GainsError(f"cannot read gains file {path}: {exc.strerror}") from None
    return _parse_text(text, str(path))


def _parse_text(text: str, source: str) -> dict[str, _Gains]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GainsError(f"malformed gains file {source}: {exc}") from None
    return parse_table(data, source)


@functools.cache
def _table1() -> Mapping[str, _Gains]:
    text = resources.files("baselines").joinpath("data", TABLE1).read_text()
    return _parse_text(text, TABLE1)


def table1(section: str) -> _Gains:
    """Table 1's gains of one controller ("pid", "spid", "smc" or "ssmc")."""
    try:
        return _table1()[section]
    except KeyError:
        raise GainsError(f"no gains for {section!r} in {TABLE1}; valid: {list(SECTIONS)}") from None


def with_overrides(gains: G, overrides: Mapping[str, Any], owner: str) -> G:
    """A validated copy of ``gains`` with some fields replaced.

    Unknown names are TypeError naming them (like an unexpected keyword argument).
    """
    names = type(gains).field_names()
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise TypeError(f"{owner}: unexpected argument(s) {unknown}; gains are {list(names)}")
    return dataclasses.replace(gains, **overrides) if overrides else gains


def resolve(
    cls: type[G], section: str, gains: G | None, overrides: Mapping[str, Any], owner: str
) -> G:
    """``gains`` (or Table 1's ``section``) of type ``cls``, with ``overrides`` applied."""
    if gains is None:
        gains = table1(section)  # type: ignore[assignment]
    if type(gains) is not cls:
        raise TypeError(f"{owner}: gains must be {cls.__name__}, got {type(gains).__name__}")
    return with_overrides(gains, overrides, owner)


__all__ = [
    "SECTIONS",
    "GainsError",
    "PIDGains",
    "SMCGains",
    "SPIDGains",
    "SSMCGains",
    "from_mapping",
    "load_table",
    "parse_table",
    "resolve",
    "table1",
    "with_overrides",
]
