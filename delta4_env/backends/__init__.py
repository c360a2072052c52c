"""Backends: the robot behind the environment, chosen by name.

``pybullet`` (default), ``analytic`` and ``serial:PORT``. :func:`make_backend` is the one
factory used by the env and the CLI.
"""

from __future__ import annotations

from delta4_env.backends.base import Backend, ExternalForce, PlantConfig

BACKENDS = ("pybullet", "analytic", "serial:PORT")
DEFAULT_BACKEND = "pybullet"


def make_backend(
    spec: str,
    plant: PlantConfig,
    control_dt: float = 1e-3,
    substeps: int = 1,
    **options: object,
) -> Backend:
    """The backend named by ``spec``; an unknown name raises ValueError listing the valid ones."""
    if not isinstance(spec, str):
        raise ValueError(f"backend must be a name, got {spec!r}")
    if spec == "pybullet":
        from delta4_env.backends.pybullet_backend import PyBulletBackend

        return PyBulletBackend(plant, control_dt, substeps, **options)
    if spec == "analytic":
        from delta4_env.backends.analytic import AnalyticBackend

        return AnalyticBackend(plant, control_dt, substeps, **options)
    if spec.startswith("serial:"):
        port = spec.partition(":")[2]
        if not port:
            raise ValueError("backend 'serial:PORT' needs a port, e.g. serial:/dev/ttyACM0")
        from delta4_env.hardware.host import SerialBackend

        return SerialBackend(port, plant.description, control_dt, **options)
    raise ValueError(f"unknown backend {spec!r}: choose one of {', '.join(BACKENDS)}")


__all__ = ["BACKENDS", "Backend", "ExternalForce", "PlantConfig", "make_backend"]
