"""The studies' errors, which name the study's parameters as the library spells them.

A message that tells the user what to do names a parameter of the study call
(``continue with resume=True``); a front end words it its own way (the CLI: ``--resume``) with
:meth:`StudyError.worded`. A bad value of one argument is a :class:`StudyArgumentError`, an
:class:`~delta4_env.errors.ArgumentError` (the CLI shows it under the argument's flag).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from delta4_env.errors import ArgumentError, Delta4Error


@dataclasses.dataclass(frozen=True)
class Param:
    """A parameter of the study call named in a message: ``resume=True`` (a value to pass),
    ``out`` (the parameter itself)."""

    name: str
    value: Any = None

    def spelled(self, flag: Callable[[str], str | None]) -> str:
        """The front end's name (``flag(name)``, e.g. ``--resume``), else the library's."""
        named = flag(self.name)
        if named is not None:
            return named
        return self.name if self.value is None else f"{self.name}={self.value!r}"


#: The remedy of a study that stopped short: run it again with ``resume=True``.
RESUME = Param("resume", True)


def _library(name: str) -> None:
    return None


class StudyError(Delta4Error, ValueError):
    """A study cannot run or did not finish: unreachable cluster, unusable study directory,
    trials that kept failing. Built from text and :class:`Param` parts."""

    def __init__(self, *parts: str | Param) -> None:
        self.parts = parts
        super().__init__(self.worded(_library))

    def worded(self, flag: Callable[[str], str | None]) -> str:
        """The message with each named parameter spelled by ``flag`` (None: the library's)."""
        return "".join(p if isinstance(p, str) else p.spelled(flag) for p in self.parts)


class StudyArgumentError(ArgumentError, StudyError):
    """A bad value of the study argument ``argument``, worded as an
    :class:`~delta4_env.errors.ArgumentError` (``"address 'x': expected HOST:PORT"``);
    ``parts`` may name other parameters (:class:`Param`)."""

    def __init__(self, argument: str, *parts: str | Param) -> None:
        first = parts[0] if parts else ""
        gap = "" if isinstance(first, str) and first.startswith(":") else " "
        self.parts = (Param(argument), gap, *parts)
        self.argument = argument
        self.problem = StudyError.worded(self, _library)[len(argument) + len(gap) :]
        ValueError.__init__(self, StudyError.worded(self, _library))

    def renamed(self, name: str) -> str:
        """ArgumentError's: the message with the argument called ``name``."""
        return self.worded(lambda n: name if n == self.argument else None)
