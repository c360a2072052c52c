"""Backends by name, from the entry-point group ``delta4.backends``.

A spec is ``NAME`` or ``NAME:ARG`` (``serial:/dev/ttyACM0``): ``ARG`` fills the keyword the
backend class names in :attr:`~delta4_env.backends.base.Backend.argument`. Help texts and errors
list what is registered (:func:`usage`); nothing lists the names by hand.
"""

from __future__ import annotations

from typing import Any

from delta4_env.backends.base import Backend, PlantConfig
from delta4_env.plugins import Registry

DEFAULT_BACKEND = "pybullet"
#: The ``delta4.backends`` entry points, the default first.
BACKENDS = Registry("delta4.backends", "backend", first=(DEFAULT_BACKEND,))


def parse_spec(spec: Any) -> tuple[str, str | None]:
    """(name, argument) of ``NAME[:ARG]``; ValueError for a non-string or an empty name."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"backend must be a name such as {DEFAULT_BACKEND!r}, got {spec!r}")
    name, sep, arg = spec.strip().partition(":")
    return BACKENDS.key(name), (arg if sep else None)


def backend_class(spec: str) -> type[Backend]:
    """The registered class of ``spec`` (its argument, if any, is not checked)."""
    name, _ = parse_spec(spec)
    cls = BACKENDS.load(name)
    if not (isinstance(cls, type) and issubclass(cls, Backend)):
        raise ValueError(f"backend {name!r} is registered as {cls!r}, not a Backend subclass")
    return cls


def usage() -> str:
    """The registered specs for help texts, e.g. "pybullet, analytic, serial:PORT"."""
    out = []
    for name in BACKENDS.names():
        try:
            cls = backend_class(name)
        except ValueError:
            continue
        out.append(cls.usage or name)
    return ", ".join(out)


def make_backend(
    spec: str,
    plant: PlantConfig,
    control_dt: float = 1e-3,
    substeps: int = 1,
    **options: Any,
) -> Backend:
    """The backend named by ``spec``; an unknown name raises ValueError listing the valid ones."""
    name, arg = parse_spec(spec)
    cls = backend_class(name)
    if cls.argument is None and arg is not None:
        raise ValueError(f"backend {name!r} takes no argument, got {spec!r}")
    if cls.argument is not None:
        if not arg:
            raise ValueError(
                f"backend {name!r} needs its {cls.argument}: {cls.usage or name + ':ARG'}"
            )
        options[cls.argument] = arg
    return cls(plant, control_dt, substeps, **options)
