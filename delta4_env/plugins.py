"""Registries filled from entry points: backends, controllers and tasks, built-ins included.

delta4 registers its own backends, controllers and tasks through the same entry-point groups a
third-party package uses, so nothing in delta4 lists names by hand::

    [project.entry-points."delta4.backends"]      # a Backend subclass
    mybackend = "mypkg.backend:MyBackend"
    [project.entry-points."delta4.controllers"]   # factory(dt=, description=, **options)
    mylaw = "mypkg.law:MyLaw"
    [project.entry-points."delta4.tasks"]         # a Task subclass (registers its env id)
    mytask = "mypkg.task:MyTask"

Names are case-insensitive. An entry point is imported only when its name is used (or when
:meth:`Registry.load_all` is asked for, e.g. to read display names). ``register`` adds an object
at run time (tests, notebooks); it is refused for a taken name unless ``replace=True``.
"""

from __future__ import annotations

import importlib.metadata
import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

OWN_DISTRIBUTION = "delta4"


class Registry:
    """Name -> object, discovered from the entry-point ``group`` on first use."""

    def __init__(self, group: str, kind: str, first: tuple[str, ...] = ()) -> None:
        self.group = group
        self.kind = kind
        self.first = first
        self._entry_points: dict[str, importlib.metadata.EntryPoint] | None = None
        self._loaded: dict[str, Any] = {}
        self._runtime: dict[str, Any] = {}

    # ---- discovery -------------------------------------------------------------------------
    def _discover(self) -> dict[str, importlib.metadata.EntryPoint]:
        if self._entry_points is None:
            found: dict[str, importlib.metadata.EntryPoint] = {}
            own, others = [], []
            for ep in importlib.metadata.entry_points(group=self.group):
                dist = getattr(ep, "dist", None)
                is_own = dist is not None and dist.name == OWN_DISTRIBUTION
                (own if is_own else others).append(ep)
            rank = {name: i for i, name in enumerate(self.first)}
            own.sort(key=lambda ep: (rank.get(ep.name.lower(), len(rank)), ep.name.lower()))
            others.sort(key=lambda ep: ep.name.lower())
            for ep in own + others:  # delta4's own first (``first``, then by name), then others
                key = ep.name.strip().lower()
                if key in found:
                    log.warning(
                        "%s %r from %s ignored: the name is taken by %s",
                        self.kind,
                        key,
                        ep.value,
                        found[key].value,
                    )
                    continue
                found[key] = ep
            self._entry_points = found
        return self._entry_points

    def refresh(self) -> None:
        """Forget what was discovered (after installing a plugin in a running process)."""
        self._entry_points = None
        self._loaded.clear()

    # ---- queries ---------------------------------------------------------------------------
    def names(self) -> tuple[str, ...]:
        """Every registered name: delta4's own entry points first (those named in ``first``
        lead, in that order), then other packages' (by name), then run-time ones."""
        names = list(self._discover())
        names += [n for n in self._runtime if n not in names]
        return tuple(names)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name.strip().lower() in self.names()

    def key(self, name: str) -> str:
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"{self.kind} name must be a non-empty string, got {name!r}")
        return name.strip().lower()

    def load(self, name: str) -> Any:
        """The object registered as ``name``; ValueError listing the valid names if unknown."""
        key = self.key(name)
        if key in self._runtime:
            return self._runtime[key]
        if key in self._loaded:
            return self._loaded[key]
        ep = self._discover().get(key)
        if ep is None:
            raise ValueError(f"unknown {self.kind} {name!r}; valid: {', '.join(self.names())}")
        try:
            obj = ep.load()
        except ImportError as exc:
            raise ValueError(
                f"{self.kind} {key!r} ({ep.value}) cannot be imported: {exc}"
                " (is its optional dependency installed?)"
            ) from None
        self._loaded[key] = obj
        return obj

    def load_all(self, on_error: Callable[[str, Exception], None] | None = None) -> dict[str, Any]:
        """Every loadable entry, by name; ``on_error(name, exc)`` for those that fail."""
        out = {}
        for name in self.names():
            try:
                out[name] = self.load(name)
            except ValueError as exc:
                if on_error is not None:
                    on_error(name, exc)
        return out

    def register(self, name: str, obj: Any, *, replace: bool = False) -> None:
        """Add ``obj`` under ``name`` at run time."""
        key = self.key(name)
        if key in self.names() and not replace:
            raise ValueError(f"{self.kind} {key!r} is already registered")
        self._runtime[key] = obj
        self._loaded.pop(key, None)

    def unregister(self, name: str) -> None:
        """Remove a run-time registration (entry points stay)."""
        self._runtime.pop(self.key(name), None)
