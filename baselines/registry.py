"""Name -> controller factory registry: ``make("ssmc")``; other modules may ``register`` more.

A factory is any callable ``factory(dt=..., description=..., **overrides)`` returning a
:class:`baselines.controller.Policy` (the controller classes themselves are factories).
Names are case-insensitive.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from baselines.controller import Policy
from baselines.pid import PID, SPID
from baselines.smc import SMC, SSMC
from delta4_env.description import RobotDescription

Factory = Callable[..., Policy]

#: The paper's four controllers, in its order. :func:`names` also lists later registrations.
CONTROLLERS: tuple[str, ...] = ("pid", "spid", "smc", "ssmc")


@dataclass(frozen=True)
class _Entry:
    factory: Factory
    display_name: str


_REGISTRY: dict[str, _Entry] = {}


def _key(name: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"controller name must be a non-empty string, got {name!r}")
    return name.strip().lower()


def register(
    name: str, factory: Factory, *, display_name: str | None = None, replace: bool = False
) -> None:
    """Register ``factory`` under ``name`` (case-insensitive); ``display_name`` for plots.

    Registering a taken name is a ValueError unless ``replace=True``.
    """
    key = _key(name)
    if not callable(factory):
        raise TypeError(f"factory for {key!r} must be callable, got {factory!r}")
    if key in _REGISTRY and not replace:
        raise ValueError(f"controller {key!r} is already registered")
    label = display_name or getattr(factory, "display_name", None) or key.upper()
    _REGISTRY[key] = _Entry(factory, str(label))


def _entry(name: str) -> _Entry:
    key = _key(name)
    try:
        return _REGISTRY[key]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(names())}") from None


def names() -> tuple[str, ...]:
    """Every registered name, in registration order."""
    return tuple(_REGISTRY)


def display_name(name: str) -> str:
    """The label of a registered controller, e.g. "SSMC"."""
    return _entry(name).display_name


def make(
    name: str,
    dt: float = 1e-3,
    description: RobotDescription | None = None,
    **overrides: Any,
) -> Policy:
    """A fresh controller by name; ``overrides`` are gains or options (TypeError if unknown)."""
    return _entry(name).factory(dt=dt, description=description, **overrides)


for _cls in (PID, SPID, SMC, SSMC):
    register(_cls.name, _cls, display_name=_cls.display_name)
