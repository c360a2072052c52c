"""The holding brake of each joint, as the emulator's plant sees it (``delta4 hil --brake``).

A spring-applied, power-released brake (the B option of the HG-KN43; figures of the HG-KR43B
class: 1.3 N*m static friction torque, ~30 ms release, ~20 ms engage; Mitsubishi's servo
motor manuals, docs/hardware-bringup.md): the brake output of the MCU energises the coil; the
disc lets go ``release_time`` after the coil is energised and grips ``engage_time`` after it is
de-energised. Gripping, it is a friction clutch: a stiff spring (``stiffness``, with damping)
from the joint to a lock point, the torque saturating at ``static_torque``; a larger load
slides the lock point (the brake slips, kinetic torque = static torque: the worst case).
``backlash`` is the play between shaft and disc: the joint moves freely within it.

``none`` is a motor without a brake: nothing holds the arm once the torque is off.
The model acts through a torque added to the motor torque at each plant step, computed from
the state at the step's start (explicit; the spring is stable at 1 ms on the lightest joint
inertia, 0.012 kg*m^2: k dt^2 / J = 0.17, c dt / J = 0.5).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

BRAKES = ("real", "none")


@dataclasses.dataclass(frozen=True)
class BrakeSpec:
    """One joint's brake; the same on the four joints."""

    static_torque: float = 1.3  # N*m: HG-KR43B-class static friction torque (1.2x the 0.84 peak)
    release_time: float = 0.030  # s: coil energised -> free
    engage_time: float = 0.020  # s: coil de-energised -> gripping
    backlash: float = math.radians(0.1)  # rad: play between shaft and disc (see the notes)
    stiffness: float = 2000.0  # N*m/rad: the gripping disc and shaft (0.02 deg at 0.69 N*m)
    damping: float = 6.0  # N*m*s/rad
    stuck_released: bool = False  # a failed brake: the disc never grips (a test case)

    def __post_init__(self) -> None:
        for name in ("static_torque", "release_time", "engage_time", "backlash"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"brake {name} must be finite and >= 0, got {v!r}")


def brake_spec(kind: str) -> BrakeSpec | None:
    """The brake of ``--brake KIND``: ``real`` (the B option) or ``none``."""
    if kind == "real":
        return BrakeSpec()
    if kind == "none":
        return None
    raise ValueError(f"brake must be one of {', '.join(BRAKES)}, got {kind!r}")


class BrakeModel:
    """The four joints' brakes: the coil command in, the brake torque out, every period."""

    def __init__(self, spec: BrakeSpec | None, dt: float, q: np.ndarray) -> None:
        self.spec = spec
        self.dt = float(dt)
        self.gripping = spec is not None  # the springs hold at power-on
        self._coil = False
        self._since = math.inf  # s since the coil last changed
        self.lock = np.asarray(q, dtype=float).copy()  # the disc's position, rad
        self.slipping = np.zeros(4, dtype=bool)

    def torque(self, coil: bool, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The brake torque over the next period (N*m per joint), for the coil state now."""
        spec = self.spec
        if spec is None:
            return np.zeros(4)
        if coil != self._coil:
            self._coil, self._since = coil, 0.0
        else:
            self._since += self.dt
        if spec.stuck_released or (coil and self.gripping and self._since >= spec.release_time):
            self.gripping = False
        elif not coil and not self.gripping and self._since >= spec.engage_time:
            self.gripping = True
            self.lock = np.asarray(q, dtype=float).copy()  # grips where the shaft is
        if not self.gripping:
            self.slipping[:] = False
            return np.zeros(4)
        half = 0.5 * spec.backlash
        off = np.asarray(q, dtype=float) - self.lock
        stretch = np.sign(off) * np.maximum(np.abs(off) - half, 0.0)
        engaged = stretch != 0.0
        tau = -spec.stiffness * stretch - spec.damping * np.asarray(dq, dtype=float) * engaged
        self.slipping = np.abs(tau) > spec.static_torque
        if np.any(self.slipping):  # the disc slides: the lock point follows, the torque saturates
            lim = spec.static_torque
            tau = np.clip(tau, -lim, lim)
            excess = stretch - (-tau / spec.stiffness)
            self.lock = np.where(self.slipping, self.lock + excess, self.lock)
        return tau
