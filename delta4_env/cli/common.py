"""Shared pieces of the CLI: environment options and policy names."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

from delta4_env import disturbances as dist_mod
from delta4_env.backends import DEFAULT_BACKEND


def add_env_arguments(parser: argparse.ArgumentParser, trajectory: bool = True) -> None:
    """--trajectory --duration --disturbance --fault --backend --seed."""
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
        "--backend", default=DEFAULT_BACKEND, help="pybullet (default), analytic or serial:PORT"
    )
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument(
        "--clear-estop",
        action="store_true",
        help="serial backend: clear a latched e-stop before the episode (you confirm the rig "
        "is safe; every session ends with an e-stop)",
    )
    add_description_argument(parser)


def add_description_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--description",
        default=None,
        metavar="TOML",
        help="robot description file (default: the shipped delta4_env/data/robot.toml)",
    )


def env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of :class:`delta4_env.env.Delta4TrackEnv` from parsed options."""
    if args.fault is not None:
        dist_mod.parse_fault(args.fault)  # fail early with the spec named
    kwargs: dict[str, Any] = {
        "disturbance": args.disturbance,
        "fault": args.fault,
        "backend": args.backend,
        "description": args.description,
    }
    if str(args.backend).startswith("serial:") and getattr(args, "clear_estop", False):
        kwargs["backend_options"] = {"clear_estop": True}
    if hasattr(args, "trajectory"):
        kwargs["trajectory"] = args.trajectory
        kwargs["duration"] = args.duration
    return kwargs


def load_plugins() -> None:
    """Import optional modules that register more controllers (e.g. ``residual``, ``ctc``)."""
    for module in ("agents.registration", "baselines.ctc"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name not in (module, module.split(".")[0]):
                raise


def make_policy(spec: str, env: Any) -> Any:
    """A controller or agent by name, ``name:ARG`` passes ARG as ``path`` (e.g. residual:PATH)."""
    import baselines

    load_plugins()
    name, _, arg = spec.partition(":")
    base = env.unwrapped
    options: dict[str, Any] = {"path": arg} if arg else {}
    return baselines.make(name, dt=base.dt, description=base.description, **options)


def controller_names() -> tuple[str, ...]:
    import baselines

    load_plugins()
    return baselines.names()
