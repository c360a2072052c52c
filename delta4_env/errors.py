"""Exceptions raised by delta4. Each names the problem so a CLI can print one line."""

from __future__ import annotations


class Delta4Error(Exception):
    """Base class for every delta4 error that is the user's or the model's to fix."""


class DescriptionError(Delta4Error, ValueError):
    """A robot description file holds an invalid or missing value."""


class UnreachablePoseError(Delta4Error, ValueError):
    """A Cartesian pose is outside the workspace (eq 3 has no real root)."""


class KinematicsError(Delta4Error, RuntimeError):
    """Forward kinematics (eq 4) did not converge."""


class PhysicsError(Delta4Error, RuntimeError):
    """The simulation diverged (non-finite state or an opened kinematic loop)."""


class BackendError(Delta4Error, RuntimeError):
    """A backend could not be created or refused an operation (e.g. a dead serial link)."""
