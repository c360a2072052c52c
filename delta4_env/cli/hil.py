"""`delta4 hil`: serve the MCU emulator (the rig in software) on a pseudo-terminal.

The first stdout line is ``device: PATH``; point a host at it, e.g.
``--backend serial:PATH`` or ``SerialBackend(PATH, description)``. Serves until SIGINT or
SIGTERM, then exits 0 after printing the emulator's counters on stderr.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from delta4_env import description as description_mod
from delta4_env.backends.base import Backend, PlantConfig

PLANTS = ("pybullet", "analytic", "integrator")


def make_plant_config(disturbance: str | None) -> PlantConfig:
    """The robot behind the emulator: the nominal description, or a disturbance preset's plant."""
    nominal = description_mod.load()
    if not disturbance:
        return PlantConfig(description=nominal)
    try:
        from delta4_env.disturbances import make_plant
    except ImportError as exc:
        raise ValueError(f"disturbance presets are not available in this build ({exc})") from None
    return make_plant(nominal, disturbance)


def make_emulator_backend(name: str, plant: PlantConfig, control_dt: float) -> Backend:
    """The simulated robot: ``integrator`` (a toy double integrator) or a delta4 backend."""
    if name == "integrator":
        from delta4_env.hardware.toy_plant import DoubleIntegratorBackend

        return DoubleIntegratorBackend(control_dt)
    if name not in PLANTS:
        raise ValueError(f"unknown emulator backend {name!r}: choose one of {', '.join(PLANTS)}")
    try:
        from delta4_env.backends import make_backend

        return make_backend(name, plant, control_dt)
    except ImportError as exc:
        raise ValueError(
            f"emulator backend {name!r} is not available ({exc}): try --backend integrator"
        ) from None


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction in [0, 1], got {text}")
    return value


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "hil",
        help="serve the MCU emulator on a pseudo-terminal (hardware-in-the-loop without hardware)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--backend", default="pybullet", choices=PLANTS, help="simulated robot")
    p.add_argument("--disturbance", default=None, metavar="PRESET", help="plant disturbance preset")
    p.add_argument(
        "--corrupt-frames",
        type=_fraction,
        default=0.0,
        metavar="FRACTION",
        help="fraction of frames (each direction) with one byte corrupted",
    )
    p.add_argument(
        "--drop-bytes",
        type=_fraction,
        default=0.0,
        metavar="FRACTION",
        help="probability that each byte (each direction) is lost",
    )
    p.add_argument(
        "--latency-ms",
        type=float,
        default=0.0,
        metavar="X",
        help="added latency on MCU -> host frames (ms)",
    )
    p.add_argument(
        "--watchdog-periods",
        type=int,
        default=5,
        metavar="N",
        help="torque watchdog: zero torque after N control periods without a command",
    )
    p.add_argument("--control-dt", type=float, default=1e-3, metavar="S", help="control period")
    p.add_argument("--seed", type=int, default=0, help="fault injection seed")
    p.add_argument(
        "--busy-poll",
        action="store_true",
        help="spin instead of sleeping between frames (MCU-like latency, one core busy)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from delta4_env.hardware.emulator import Emulator
    from delta4_env.hardware.faults import FaultConfig

    faults = FaultConfig(
        drop_bytes=args.drop_bytes,
        corrupt_frames=args.corrupt_frames,
        latency_s=args.latency_ms * 1e-3,
        seed=args.seed,
    )
    if args.watchdog_periods < 1:
        raise ValueError("--watchdog-periods must be >= 1")
    plant = make_plant_config(args.disturbance)
    backend = make_emulator_backend(args.backend, plant, args.control_dt)
    emu = Emulator(
        backend,
        plant.description,
        watchdog_periods=args.watchdog_periods,
        faults=faults,
        busy_poll=args.busy_poll,
    )
    stop = threading.Event()

    def _on_signal(signum: int, frame: object) -> None:
        stop.set()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"device: {emu.device}", flush=True)
        print(
            f"delta4 hil: serving the MCU emulator ({args.backend} plant, watchdog "
            f"{args.watchdog_periods} x {args.control_dt * 1e3:g} ms); Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
        emu.serve(stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        emu.close()
    st = emu.stats()
    summary = {
        "frames_rx": st.frames_rx,
        "bad_frames_rx": st.bad_frames_rx,
        "frames_tx": st.frames_tx,
        "torque_commands": st.torque_commands,
        "watchdog_trips": st.watchdog_trips,
        "watchdog_latency_ms": [round(x * 1e3, 3) for x in st.watchdog_latencies_s],
        "mcu_state": st.mcu_state.name,
    }
    print(f"delta4 hil: stopped {json.dumps(summary)}", file=sys.stderr, flush=True)
    if emu.error is not None:
        print(f"delta4 hil: error: emulator failed: {emu.error}", file=sys.stderr)
        return 1
    return 0
