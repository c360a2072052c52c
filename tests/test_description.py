"""The robot description: the shipped file loads, the dataclass is frozen, bad values are refused.

Every invalid file is a copy of the shipped ``robot.toml`` with one line changed, written to
``tmp_path``; the error must be a :class:`DescriptionError` (a ValueError) naming the field.
"""

from __future__ import annotations

import dataclasses
import math
import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from delta4_env import description, kinematics
from delta4_env.description import RobotDescription
from delta4_env.errors import DescriptionError

SHIPPED = resources.files("delta4_env.data").joinpath("robot.toml").read_text()


def variant(tmp_path: Path, key: str, value: str | None, name: str = "robot.toml") -> Path:
    """The shipped TOML with the line ``key = ...`` replaced by ``key = value`` (None: deleted)."""
    pattern = re.compile(rf"^{re.escape(key)}\s*=.*$", re.MULTILINE)
    assert len(pattern.findall(SHIPPED)) == 1, f"{key} must occur once in robot.toml"
    text = pattern.sub("" if value is None else f"{key} = {value}", SHIPPED)
    path = tmp_path / name
    path.write_text(text)
    return path


def load_error(path: Path) -> str:
    with pytest.raises(DescriptionError) as info:
        description.load(path)
    assert isinstance(info.value, ValueError)
    return str(info.value)


# ---- the shipped description -----------------------------------------------------------------


def test_shipped_description_loads_with_the_documented_values():
    desc = description.load()
    assert isinstance(desc, RobotDescription)
    assert desc.name == "par4-paper-rig"
    np.testing.assert_allclose(np.degrees(desc.arm_azimuths), [45.0, 135.0, 225.0, 315.0])
    assert (desc.base_radius, desc.platform_radius) == (0.200, 0.080)
    assert (desc.upper_arm_length, desc.lower_arm_length) == (0.300, 0.550)
    assert desc.home_pose == (0.0, 0.0, -0.5, 0.0)
    assert desc.half_sign == (1.0, -1.0, -1.0, 1.0)  # arms 1, 4 on half A
    assert desc.peak_torque == 3.8 and desc.rated_torque == 1.3
    assert desc.joint_lower == pytest.approx(math.radians(-30.0))
    assert desc.joint_upper == pytest.approx(math.radians(80.0))
    assert desc.encoder_resolution == pytest.approx(2 * math.pi / 2**17)
    # derived geometry: unit radial/tangent vectors, orthogonal, base points at R
    np.testing.assert_allclose(np.linalg.norm(desc.radial, axis=1), 1.0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", desc.radial, desc.tangent), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(desc.base_points, axis=1), 0.200)


def test_loading_the_shipped_file_by_path_gives_the_same_description(tmp_path):
    path = tmp_path / "copy.toml"
    path.write_text(SHIPPED)
    assert description.load(path) == description.load()
    assert description.load(str(path)) == description.load()


def test_description_is_frozen():
    desc = description.load()
    with pytest.raises(dataclasses.FrozenInstanceError):
        desc.upper_arm_length = 0.5  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        desc.peak_torque = 100.0  # type: ignore[misc]
    assert desc.upper_arm_length == 0.300


def test_with_changes_returns_a_validated_copy():
    desc = description.load()
    longer = desc.with_changes(upper_arm_length=0.31)
    assert longer.upper_arm_length == 0.31 and desc.upper_arm_length == 0.300
    with pytest.raises(DescriptionError, match=r"geometry\.lower_arm_length"):
        desc.with_changes(lower_arm_length=0.1)


# ---- invalid values, each named --------------------------------------------------------------


def test_negative_mass_names_the_field(tmp_path):
    message = load_error(variant(tmp_path, "upper_arm_mass", "-0.35"))
    assert "inertia.upper_arm_mass" in message
    assert "-0.35" in message


def test_zero_mass_is_refused(tmp_path):
    assert "inertia.rod_mass" in load_error(variant(tmp_path, "rod_mass", "0.0"))


def test_lower_arm_too_short_names_the_field(tmp_path):
    # L1 + L2 = 0.4 m is longer than the radius gap, but the home pose Z = -0.5 m is out of reach
    message = load_error(variant(tmp_path, "lower_arm_length", "0.1"))
    assert "geometry.lower_arm_length" in message


def test_arms_too_short_to_span_the_radius_gap_name_the_field(tmp_path):
    # R - r + s/2 = 0.15 m; L1 + L2 = 0.1 m cannot reach at all
    path = variant(tmp_path, "upper_arm_length", "0.05", "step1.toml")
    text = re.sub(
        r"^lower_arm_length\s*=.*$", "lower_arm_length = 0.05", path.read_text(), flags=re.MULTILINE
    )
    path.write_text(text)
    message = load_error(path)
    assert "geometry.lower_arm_length" in message
    assert "too short" in message


def test_missing_field_is_named(tmp_path):
    message = load_error(variant(tmp_path, "base_radius", None))
    assert "missing field geometry.base_radius" in message


def test_missing_table_is_named(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(SHIPPED.replace("[friction]", "[not_friction]"))
    assert "[friction]" in load_error(path)


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("base_radius", '"wide"', "geometry.base_radius"),
        ("rotor_inertia", "true", "inertia.rotor_inertia"),
        ("peak_torque", "nan", "drive.peak_torque"),
        ("max_joint_velocity", "inf", "limits.max_joint_velocity"),
        ("joint_lower_deg", '"-30"', "limits.joint_lower_deg"),
        ("coulomb", '[0.0, "a", 0.0, 0.0]', "friction.coulomb"),
        ("coulomb", "[0.0, 0.0, 0.0]", "friction.coulomb"),
        ("viscous", "[0.0, -0.1, 0.0, 0.0]", "friction.viscous"),
        ("encoder_bits", "17.5", "drive.encoder_bits"),
        ("home_pose", "[0.0, 0.0, -0.5]", "geometry.home_pose"),
    ],
)
def test_non_number_or_wrong_shape_names_the_field(tmp_path, key, value, field):
    assert field in load_error(variant(tmp_path, key, value))


def test_cross_field_checks_name_the_fields(tmp_path):
    msg = load_error(variant(tmp_path, "rated_torque", "4.0"))
    assert "drive.rated_torque" in msg
    msg = load_error(variant(tmp_path, "joint_upper_deg", "-40.0"))
    assert "limits.joint_lower_deg" in msg
    msg = load_error(variant(tmp_path, "joint_upper_deg", "20.0"))  # home q = 23.18 deg
    assert "joint_upper_deg" in msg and "home pose" in msg
    msg = load_error(variant(tmp_path, "half_a_arms", "[1, 2]"))
    assert "geometry.half_a_arms" in msg


def test_malformed_toml_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(SHIPPED.replace("base_radius = 0.200", "base_radius = = 0.200"))
    message = load_error(path)
    assert "malformed" in message
    assert str(path) in message


def test_nonexistent_path_names_the_path(tmp_path):
    path = tmp_path / "no" / "such" / "robot.toml"
    message = load_error(path)
    assert str(path) in message


def test_home_pose_of_the_shipped_file_is_reachable_inside_the_limits():
    desc = description.load()
    q = kinematics.inverse(desc, np.asarray(desc.home_pose))
    assert np.all(q > desc.joint_lower) and np.all(q < desc.joint_upper)


# ---- regressions of fixed library bugs ---------------------------------------------------------


@pytest.mark.parametrize("value", ["5", '[1, "x"]'])
def test_non_list_half_arms_names_the_field(tmp_path, value):
    assert "geometry.half_a_arms" in load_error(variant(tmp_path, "half_a_arms", value))


def test_undecodable_file_names_the_path(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00 not toml")
    assert str(path) in load_error(path)
