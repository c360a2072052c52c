"""Shared pieces of the CLI: environment options, policies by name, help from the registries.

Names in help texts and "unknown name" errors come from the registries (entry points of
``delta4.backends``, ``delta4.controllers``, ``delta4.tasks``): a plugin's names appear with no
edit here.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from delta4_env import disturbances as dist_mod
from delta4_env.backends import DEFAULT_BACKEND


def controller_names() -> tuple[str, ...]:
    """Every registered controller name (the paper's four first)."""
    import baselines

    return baselines.names()


def backend_help() -> str:
    from delta4_env.backends import usage

    return f"robot: {usage()} (default {DEFAULT_BACKEND})"


def controller_help(default: str | None = None) -> str:
    names = ", ".join(controller_names())
    tail = f" (default {default})" if default else ""
    return f"registered: {names}; NAME:ARG passes ARG as path (e.g. residual:MODEL.zip){tail}"


def add_description_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--description",
        default=None,
        metavar="TOML",
        help="robot description file (default: the shipped delta4_env/data/robot.toml)",
    )


def add_backend_argument(parser: argparse.ArgumentParser, default: str = DEFAULT_BACKEND) -> None:
    parser.add_argument("--backend", default=default, help=backend_help())


def add_env_arguments(
    parser: argparse.ArgumentParser, trajectory: bool = True, backend: bool = True
) -> None:
    """--trajectory --duration --disturbance --fault --payload --backend --seed --clear-estop
    --description."""
    if trajectory:
        parser.add_argument(
            "--trajectory",
            default="circle",
            help="built-in name (circle, figure8, helix, pick_and_place) or module:attr, a "
            "callable f(t) -> (x, y, z, theta) in m and rad importable from PYTHONPATH",
        )
        parser.add_argument(
            "--duration",
            type=float,
            default=None,
            help="seconds (default: one period of the trajectory, 10 s for the circle)",
        )
    parser.add_argument(
        "--disturbance",
        default=dist_mod.DEFAULT_PRESET,
        help=f"disturbance preset: {', '.join(dist_mod.PRESETS)} (default %(default)s)",
    )
    parser.add_argument(
        "--fault",
        default=None,
        metavar="J:SCALE@T",
        help="actuator fault: joint J (1-4) delivers SCALE x its command from T s, e.g. 2:0.5@2",
    )
    parser.add_argument(
        "--payload",
        type=float,
        default=None,
        metavar="KG",
        help="tool mass at the platform centre, kg, added to the preset's (default: none)",
    )
    if backend:
        add_backend_argument(parser)
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument(
        "--clear-estop",
        action="store_true",
        help="serial backend: clear a latched e-stop before the episode (you confirm the rig "
        "is safe; every session ends with an e-stop)",
    )
    add_description_argument(parser)


def env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of :class:`delta4_env.env.Delta4TrackEnv` from parsed options."""
    if args.fault is not None:
        dist_mod.parse_fault(args.fault)  # fail early with the spec named
    payload = getattr(args, "payload", None)
    if payload is not None and not (math.isfinite(payload) and 0.0 <= payload <= 5.0):
        raise ValueError(f"--payload must be a mass in kg within 0..5, got {payload!r}")
    kwargs: dict[str, Any] = {
        "disturbance": args.disturbance,
        "fault": args.fault,
        "backend": args.backend,
        "description": args.description,
        "payload": payload,
    }
    if str(args.backend).startswith("serial:") and getattr(args, "clear_estop", False):
        kwargs["backend_options"] = {"clear_estop": True}
    if hasattr(args, "trajectory"):
        kwargs["trajectory"] = args.trajectory
        kwargs["duration"] = args.duration
    return kwargs


def make_policy(spec: str, env: Any, gains: str | None = None) -> Any:
    """A controller or agent by name; ``name:ARG`` passes ARG as ``path`` (residual:PATH);
    ``gains`` is a gains.toml for it (``--gains``)."""
    import baselines
    from delta4_env.evaluation import core

    name, _, arg = spec.partition(":")
    base = core(env)
    options: dict[str, Any] = {"path": arg} if arg else {}
    if gains is not None:
        options["gains"] = gains
    return baselines.make(name, dt=base.dt, description=base.description, **options)
