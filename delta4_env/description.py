"""The robot description: one frozen dataclass, loaded from a TOML file shipped in the package.

Every other part of delta4 (kinematics, the PyBullet model, the analytic model, the controllers'
unit map, the safety layer) derives its numbers from a :class:`RobotDescription`.
Invalid values are refused at load time with a message naming the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from delta4_env.errors import DescriptionError

DEFAULT_DESCRIPTION = "robot.toml"


@dataclasses.dataclass(frozen=True)
class RobotDescription:
    """Geometry, inertia, limits, drive and friction of the 4-DOF parallel robot (SI units).

    Geometry follows Fig. 3 of the paper: arm i's motor axis B_i sits at ``base_radius`` on
    azimuth alpha_i, the upper arm (L1) swings in the radial-vertical plane with q = 0 horizontal
    and q > 0 downwards, a parallelogram of two rods (L2) joins it to the platform point D_i at
    ``platform_radius``. The platform is two halves sliding along y by s; theta = s / theta_lever.
    """

    name: str
    arm_azimuths: tuple[float, float, float, float]
    base_radius: float
    platform_radius: float
    upper_arm_length: float
    lower_arm_length: float
    rod_spacing: float
    theta_lever: float
    half_sign: tuple[float, float, float, float]
    home_pose: tuple[float, float, float, float]
    upper_arm_mass: float
    upper_arm_radius: float
    rotor_inertia: float
    rod_mass: float
    rod_radius: float
    platform_half_mass: float
    platform_half_inertia: float
    payload_mass: float
    joint_lower: float
    joint_upper: float
    max_joint_velocity: float
    slide_limit: float
    peak_torque: float
    rated_torque: float
    command_full_scale_volts: float
    command_full_scale_torque: float
    encoder_bits: int
    coulomb_friction: tuple[float, float, float, float]
    viscous_friction: tuple[float, float, float, float]

    # ---- derived quantities -------------------------------------------------------------
    # Derived arrays are computed once per description (read-only: kinematics calls them in
    # every evaluation, and a fresh np.stack each time dominated its cost).
    @functools.cached_property
    def radial(self) -> np.ndarray:
        """Unit radial vectors r_i (4, 3) at each arm azimuth."""
        a = np.asarray(self.arm_azimuths)
        return _frozen(np.stack([np.cos(a), np.sin(a), np.zeros(4)], axis=1))

    @functools.cached_property
    def tangent(self) -> np.ndarray:
        """Unit motor-axis vectors u_i (4, 3); rotating about u_i by q > 0 lowers the arm."""
        a = np.asarray(self.arm_azimuths)
        return _frozen(np.stack([-np.sin(a), np.cos(a), np.zeros(4)], axis=1))

    @functools.cached_property
    def base_points(self) -> np.ndarray:
        """Motor-axis centres B_i (4, 3)."""
        return _frozen(self.base_radius * self.radial)

    @property
    def encoder_resolution(self) -> float:
        """One encoder count in rad."""
        return 2.0 * math.pi / (2**self.encoder_bits)

    def with_changes(self, **changes: Any) -> RobotDescription:
        """A validated copy with some fields changed (model-error studies)."""
        new = dataclasses.replace(self, **changes)
        validate(new)
        return new


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _positive(data: dict[str, Any], section: str, key: str) -> float:
    value = _number(data, section, key)
    if not value > 0.0:
        raise DescriptionError(f"{section}.{key} must be > 0, got {value!r}")
    return value


def _non_negative(data: dict[str, Any], section: str, key: str) -> float:
    value = _number(data, section, key)
    if not value >= 0.0:
        raise DescriptionError(f"{section}.{key} must be >= 0, got {value!r}")
    return value


def _number(data: dict[str, Any], section: str, key: str) -> float:
    try:
        value = data[section][key]
    except KeyError:
        raise DescriptionError(f"missing field {section}.{key}") from None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DescriptionError(f"{section}.{key} must be a finite number, got {value!r}")
    return float(value)


def _four(data: dict[str, Any], section: str, key: str, minimum: float | None = None) -> tuple:
    try:
        value = data[section][key]
    except KeyError:
        raise DescriptionError(f"missing field {section}.{key}") from None
    if not isinstance(value, list) or len(value) != 4:
        raise DescriptionError(f"{section}.{key} must be a list of 4 numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise DescriptionError(f"{section}.{key} must hold finite numbers, got {v!r}")
        if minimum is not None and v < minimum:
            raise DescriptionError(f"{section}.{key} must be >= {minimum}, got {v!r}")
        out.append(float(v))
    return tuple(out)


def from_dict(data: dict[str, Any]) -> RobotDescription:
    """Build and validate a description from the parsed TOML tables."""
    for section in ("geometry", "inertia", "limits", "drive", "friction"):
        if not isinstance(data.get(section), dict):
            raise DescriptionError(f"missing table [{section}]")
    geo = data["geometry"]
    half_a = geo.get("half_a_arms")
    half_b = geo.get("half_b_arms")
    for key, value in (("half_a_arms", half_a), ("half_b_arms", half_b)):
        if not isinstance(value, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise DescriptionError(f"geometry.{key} must be a list of arm numbers, got {value!r}")
    if sorted(half_a + half_b) != [1, 2, 3, 4]:
        raise DescriptionError(
            "geometry.half_a_arms and geometry.half_b_arms must split arms 1..4 between them, "
            f"got {half_a!r} and {half_b!r}"
        )
    half_sign = tuple(1.0 if i in half_a else -1.0 for i in (1, 2, 3, 4))
    bits = data["drive"].get("encoder_bits")
    if isinstance(bits, bool) or not isinstance(bits, int) or not 4 <= bits <= 32:
        raise DescriptionError(f"drive.encoder_bits must be an integer in 4..32, got {bits!r}")
    desc = RobotDescription(
        name=str(data.get("name", "unnamed")),
        arm_azimuths=tuple(math.radians(a) for a in _four(data, "geometry", "arm_azimuths_deg")),
        base_radius=_positive(data, "geometry", "base_radius"),
        platform_radius=_positive(data, "geometry", "platform_radius"),
        upper_arm_length=_positive(data, "geometry", "upper_arm_length"),
        lower_arm_length=_positive(data, "geometry", "lower_arm_length"),
        rod_spacing=_positive(data, "geometry", "rod_spacing"),
        theta_lever=_positive(data, "geometry", "theta_lever"),
        half_sign=half_sign,
        home_pose=_four(data, "geometry", "home_pose"),
        upper_arm_mass=_positive(data, "inertia", "upper_arm_mass"),
        upper_arm_radius=_positive(data, "inertia", "upper_arm_radius"),
        rotor_inertia=_non_negative(data, "inertia", "rotor_inertia"),
        rod_mass=_positive(data, "inertia", "rod_mass"),
        rod_radius=_positive(data, "inertia", "rod_radius"),
        platform_half_mass=_positive(data, "inertia", "platform_half_mass"),
        platform_half_inertia=_positive(data, "inertia", "platform_half_inertia"),
        payload_mass=_non_negative(data, "inertia", "payload_mass"),
        joint_lower=math.radians(_number(data, "limits", "joint_lower_deg")),
        joint_upper=math.radians(_number(data, "limits", "joint_upper_deg")),
        max_joint_velocity=_positive(data, "limits", "max_joint_velocity"),
        slide_limit=_positive(data, "limits", "slide_limit"),
        peak_torque=_positive(data, "drive", "peak_torque"),
        rated_torque=_positive(data, "drive", "rated_torque"),
        command_full_scale_volts=_positive(data, "drive", "command_full_scale_volts"),
        command_full_scale_torque=_positive(data, "drive", "command_full_scale_torque"),
        encoder_bits=bits,
        coulomb_friction=_four(data, "friction", "coulomb", minimum=0.0),
        viscous_friction=_four(data, "friction", "viscous", minimum=0.0),
    )
    validate(desc)
    return desc


def validate(desc: RobotDescription) -> None:
    """Cross-field checks: joint limits ordered, and the home pose reachable (eq 3 has a root)."""
    if not desc.joint_lower < desc.joint_upper:
        raise DescriptionError("limits.joint_lower_deg must be below limits.joint_upper_deg")
    if desc.rated_torque > desc.peak_torque:
        raise DescriptionError("drive.rated_torque must not exceed drive.peak_torque")
    if desc.command_full_scale_torque > desc.peak_torque:
        raise DescriptionError("drive.command_full_scale_torque must not exceed drive.peak_torque")
    if desc.rod_spacing >= 2 * desc.platform_radius:
        raise DescriptionError("geometry.rod_spacing must be below twice geometry.platform_radius")
    reach = desc.upper_arm_length + desc.lower_arm_length
    gap = abs(desc.base_radius - desc.platform_radius) + desc.rod_spacing / 2
    if reach <= gap:
        raise DescriptionError(
            f"geometry.lower_arm_length too short to reach: L1 + L2 = {reach:.3f} m "
            f"<= base/platform radius gap {gap:.3f} m"
        )
    from delta4_env import kinematics  # local import: kinematics depends on this module

    try:
        q = kinematics.inverse(desc, np.asarray(desc.home_pose))
    except Exception as exc:
        raise DescriptionError(
            f"geometry.lower_arm_length / upper_arm_length: the home pose is unreachable ({exc})"
        ) from None
    if np.any(q < desc.joint_lower) or np.any(q > desc.joint_upper):
        raise DescriptionError(
            "limits.joint_lower_deg/joint_upper_deg exclude the home pose "
            f"(q = {np.degrees(q).round(2).tolist()} deg)"
        )


def load(path: str | Path | None = None) -> RobotDescription:
    """Load a description; ``None`` loads the one shipped with the package."""
    try:
        if path is None:
            text = resources.files("delta4_env.data").joinpath(DEFAULT_DESCRIPTION).read_text()
            source = DEFAULT_DESCRIPTION
        else:
            source = str(path)
            text = Path(path).read_text()
    except IsADirectoryError:
        raise DescriptionError(f"robot description {path} is a directory, not a file") from None
    except OSError as exc:
        raise DescriptionError(f"cannot read robot description {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise DescriptionError(f"robot description {path} is not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DescriptionError(f"malformed robot description {source}: {exc}") from None
    try:
        return from_dict(data)
    except DescriptionError as exc:  # name the file with the field
        raise DescriptionError(f"robot description {source}: {exc}") from None
    except (TypeError, ValueError) as exc:  # a value of a type no check expected
        raise DescriptionError(f"robot description {source}: invalid value ({exc})") from None
