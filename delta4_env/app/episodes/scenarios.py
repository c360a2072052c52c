"""The documented scenario distribution of ``delta4 robustness`` (docs/studies.md).

A scenario perturbs the ``paper-rig`` preset (README, "Disturbance model"); every draw is
independent and uniform unless said otherwise:

========================  =====================================  ===================================
parameter                 range                                  source
========================  =====================================  ===================================
payload                   0 .. 0.15 kg                           issue 10; README: +0.05 kg already
                                                                 saturates the classical laws
friction scale            x0.5 .. x2 (log-uniform), Coulomb and  issue 10 around paper-rig's
                          viscous together                       0.04-0.08 N m, 0.01 N m s/rad
ripple scale              x0.5 .. x2 (log-uniform)               issue 10, around 0.35 N m
angle noise std           0 .. 4e-5 rad                          0-2x the ``noise`` preset
velocity noise std        0 .. 0.02 rad/s                        0-2x the ``noise`` preset
actuator fault            joint 1..4, scale 0.4 .. 1, from       issue 10; the paper's "if one of
                          0 .. the episode's duration            the actuators fails"
external push             0 .. 5 N, horizontal, random azimuth,  the ``push`` preset (3 N, 3 s);
                          on at 0.1-0.8 T for 0.05-0.3 T         "or has an external force"
========================  =====================================  ===================================

T is the episode's duration. Each scenario also carries its episode seed (the ripple phases and
the noise sequence): the same scenario is identical for every controller (paired comparisons).
Scenario ``i`` of study seed ``S`` is drawn from ``numpy.random.default_rng([S, i])`` alone, so
a worker rebuilds any scenario from (S, i, T) without being sent it, and a study of N samples is
the first N scenarios of any larger one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from delta4_env.backends.base import ExternalForce
from delta4_env.disturbances import ActuatorFault, Disturbances
from delta4_env.presets import PAPER_RIG

#: Ranges of the distribution (the table above), SI units.
PAYLOAD_KG = (0.0, 0.15)
FRICTION_SCALE = (0.5, 2.0)
RIPPLE_SCALE = (0.5, 2.0)
ANGLE_NOISE_RAD = (0.0, 4e-5)
VELOCITY_NOISE_RAD_S = (0.0, 0.02)
FAULT_SCALE = (0.4, 1.0)
PUSH_N = (0.0, 5.0)
PUSH_ON = (0.1, 0.8)  # fraction of the duration
PUSH_LENGTH = (0.05, 0.3)  # fraction of the duration

#: Columns of a scenario in the CSV, in order.
FIELDS: tuple[str, ...] = (
    "scenario",
    "episode_seed",
    "payload_kg",
    "friction_scale",
    "ripple_scale",
    "angle_noise_rad",
    "velocity_noise_rad_s",
    "fault_joint",
    "fault_scale",
    "fault_start_s",
    "push_fx_n",
    "push_fy_n",
    "push_on_s",
    "push_off_s",
)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One draw of the distribution; ``fault_joint`` counted from 1 (as on the CLI)."""

    scenario: int
    episode_seed: int
    payload_kg: float
    friction_scale: float
    ripple_scale: float
    angle_noise_rad: float
    velocity_noise_rad_s: float
    fault_joint: int
    fault_scale: float
    fault_start_s: float
    push_fx_n: float
    push_fy_n: float
    push_on_s: float
    push_off_s: float

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def disturbances(self, base: Disturbances = PAPER_RIG) -> Disturbances:
        """The scenario as a :class:`Disturbances` derived from ``base`` (paper-rig)."""
        f, r = self.friction_scale, self.ripple_scale
        return dataclasses.replace(
            base,
            coulomb=tuple(c * f for c in base.coulomb),
            viscous=tuple(v * f for v in base.viscous),
            ripple_amplitude=tuple(a * r for a in base.ripple_amplitude),
            angle_noise_std=self.angle_noise_rad,
            velocity_noise_std=self.velocity_noise_rad_s,
            payload_mass=base.payload_mass + self.payload_kg,
            external_force=ExternalForce(
                (self.push_fx_n, self.push_fy_n, 0.0), self.push_on_s, self.push_off_s
            ),
            fault=ActuatorFault(self.fault_joint - 1, self.fault_scale, self.fault_start_s),
        )


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw(study_seed: int, index: int, duration: float) -> Scenario:
    """Scenario ``index`` of the study seeded ``study_seed``, for episodes of ``duration`` s."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    rng = np.random.default_rng([int(study_seed) & 0xFFFFFFFF, int(index)])
    payload = float(rng.uniform(*PAYLOAD_KG))
    friction = _loguniform(rng, *FRICTION_SCALE)
    ripple = _loguniform(rng, *RIPPLE_SCALE)
    angle_noise = float(rng.uniform(*ANGLE_NOISE_RAD))
    velocity_noise = float(rng.uniform(*VELOCITY_NOISE_RAD_S))
    fault_joint = int(rng.integers(1, 5))
    fault_scale = float(rng.uniform(*FAULT_SCALE))
    fault_start = float(rng.uniform(0.0, duration))
    push = float(rng.uniform(*PUSH_N))
    azimuth = float(rng.uniform(0.0, 2.0 * math.pi))
    on = float(rng.uniform(*PUSH_ON)) * duration
    length = float(rng.uniform(*PUSH_LENGTH)) * duration
    seed = int(rng.integers(0, 2**31 - 1))
    return Scenario(
        scenario=int(index),
        episode_seed=seed,
        payload_kg=payload,
        friction_scale=friction,
        ripple_scale=ripple,
        angle_noise_rad=angle_noise,
        velocity_noise_rad_s=velocity_noise,
        fault_joint=fault_joint,
        fault_scale=fault_scale,
        fault_start_s=fault_start,
        push_fx_n=push * math.cos(azimuth),
        push_fy_n=push * math.sin(azimuth),
        push_on_s=on,
        push_off_s=on + length,
    )


def draw_many(study_seed: int, indices: range | list[int], duration: float) -> list[Scenario]:
    """:func:`draw` for each index."""
    return [draw(study_seed, i, duration) for i in indices]


def chunks(n: int, size: int) -> list[range]:
    """Scenario indices 0..n-1 cut into consecutive ranges of at most ``size``."""
    if n < 1 or size < 1:
        raise ValueError(f"chunks: n and size must be >= 1, got {n}, {size}")
    return [range(lo, min(n, lo + size)) for lo in range(0, n, size)]
