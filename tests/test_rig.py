"""The rig model (delta4_env/rig): every parameter sourced and in range; switches; files."""

from __future__ import annotations

import dataclasses

import pytest

from delta4_env.description import load
from delta4_env.disturbances import make_plant
from delta4_env.rig import GROUPS, PARAMETERS, RigError, RigModel

DESC = load()


def test_every_parameter_has_a_range_a_unit_group_and_a_source():
    assert {p.group for p in PARAMETERS} == set(GROUPS)
    for p in PARAMETERS:
        assert p.low <= p.value <= p.high and p.low < p.high, p.name
        assert p.source.startswith("[") and len(p.source) > 20, p.name


def test_groups_switch_their_sources_off():
    rig = RigModel({"coulomb": 0.1, "loop_delay": 5e-4, "tool_mass": 0.05, "link_mass_scale": 1.25})
    on = rig.disturbances(DESC)
    assert on.coulomb == (0.1,) * 4 and on.loop_delay == 5e-4
    assert on.payload_mass == 0.05 and on.link_mass_error == pytest.approx(0.25)
    plant = make_plant(DESC, on).description
    assert plant.upper_arm_mass == pytest.approx(1.25 * DESC.upper_arm_mass)
    assert plant.payload_mass == pytest.approx(DESC.payload_mass + 0.05)
    off = rig.only(["encoder"])
    assert off.disturbances(DESC).coulomb == (0.0,) * 4 and off.disturbances(DESC).loop_delay == 0
    assert off.description(DESC) is DESC
    assert off.disturbances(DESC).quantize_encoder


def test_the_offset_is_given_in_volts_and_applied_in_newton_metres():
    rig = RigModel({"drive_offset_volts": (0.02, 0, 0, -0.01), "torque_at_full_scale": 1.3})
    offset = rig.disturbances(DESC).drive_offset
    assert offset == pytest.approx((0.02 * 1.3 / 8, 0.0, 0.0, -0.01 * 1.3 / 8))


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"coulomb": 1.0}, "outside"),
        ({"nosuch": 1.0}, "unknown rig parameter"),
        ({"tool_mass": (0.02, 0.03)}, "one value"),
        ({"drive_gain": float("nan")}, "finite"),
    ],
)
def test_bad_values_are_refused(values, match):
    with pytest.raises(RigError, match=match):
        RigModel(values)


def test_a_rig_file_round_trips_and_errors_name_the_file(tmp_path):
    rig = RigModel({"coulomb": (0.02, 0.03, 0.04, 0.05), "ripple_amplitude": 0.01})
    path = tmp_path / "preset.toml"
    path.write_text(rig.to_toml())
    back = RigModel.from_toml(path)
    assert back == rig  # 6 significant digits are enough for these values
    bad = tmp_path / "bad.toml"
    bad.write_text("[rig]\ncoulomb = 9.0\n")
    with pytest.raises(RigError, match=f"{bad}.*coulomb"):
        RigModel.from_toml(bad)


@pytest.mark.slow  # ~12 s: the batch loops compile per process
def test_the_batched_path_runs_the_drive_chain_like_the_env():
    """A rig with every drive-chain source on (fractional delay, lag, per-drive gain and
    offset) plus ripple and encoder: the batched analytic episodes equal the single-env ones
    (measured: bit for bit), and the chain changes the result (the test can fail)."""
    from delta4_env.app.episodes import batched
    from delta4_env.app.episodes import single as episodes
    from delta4_env.env import Delta4TrackEnv

    rig = RigModel(
        {
            "torque_at_full_scale": 1.3,
            "loop_delay": 7.5e-4,
            "drive_lag": 1.2e-3,
            "drive_gain": (0.97, 1.0, 1.02, 1.03),
            "drive_offset_volts": (0.03, -0.01, 0.0, 0.02),
            "ripple_amplitude": 0.05,
        }
    )
    desc, dist = rig.description(DESC), rig.disturbances(DESC)

    class Case:
        def __init__(self, seed: int) -> None:
            self.episode_seed = seed

        def disturbances(self):
            return dist

        def as_dict(self):
            return {"scenario": self.episode_seed}

    fast = batched.run_scenarios([Case(0), Case(5)], ["pid", "ssmc"], "circle", 0.6, desc)
    env = Delta4TrackEnv(backend="analytic", disturbance=dist, description=desc, duration=0.6)
    ideal = Delta4TrackEnv(
        backend="analytic", description=desc, duration=0.6,
        disturbance=rig.only(["encoder", "ripple"]).disturbances(DESC),
    )  # fmt: skip
    try:
        for row in fast:
            policy = episodes.make_policy(row["controller"], env.dt, desc)
            one = episodes.run_policy(env, policy, row["scenario"])
            for key in ("tracking_rmse_deg", "sync_rmse_deg", "tracking_j2", "sync_34"):
                assert row[key] == pytest.approx(one[key], rel=1e-12), key
            assert row["saturated_fraction"] == one["saturated_fraction"]
            policy = episodes.make_policy(row["controller"], env.dt, desc)
            other = episodes.run_policy(ideal, policy, row["scenario"])
            assert abs(other["sync_rmse_deg"] / row["sync_rmse_deg"] - 1) > 1e-3
    finally:
        env.close()
        ideal.close()


def test_the_named_calibrated_preset_is_the_shipped_rig_file():
    """``paper-rig-calibrated`` (a literal in disturbances.py, which the rig package imports)
    is the disturbance set of delta4_env/data/rig-calibrated.toml, to its 6 digits."""
    from importlib.resources import files

    from delta4_env.presets import preset

    rig = RigModel.from_toml(files("delta4_env") / "data" / "rig-calibrated.toml")
    assert rig.description(DESC) == DESC  # the rated mapping is the description's own
    named, shipped = preset("paper-rig-calibrated"), rig.disturbances(DESC)
    for field in dataclasses.fields(named):
        a, b = getattr(named, field.name), getattr(shipped, field.name)
        if isinstance(a, float) or (isinstance(a, tuple) and all(isinstance(x, float) for x in a)):
            assert a == pytest.approx(b, rel=1e-5), field.name
        else:
            assert a == b, field.name


def test_a_rig_file_is_a_disturbance_preset_on_the_command_line(tmp_path):
    """``--disturbance DIR/preset.toml``: the shipped rig file gives the named preset; a rig
    whose mapping is not the description's (datasheet) is refused, naming both mappings."""
    from importlib.resources import files

    from delta4_env.presets import preset

    path = str(files("delta4_env") / "data" / "rig-calibrated.toml")
    assert (
        preset(path).encoder_counts_per_rev == preset("paper-rig-calibrated").encoder_counts_per_rev
    )
    datasheet = tmp_path / "datasheet.toml"
    datasheet.write_text("[rig]\ntorque_at_full_scale = 3.8\n")
    with pytest.raises(ValueError, match=r"3.8 N m at 8 V.*1.3 N m"):
        preset(str(datasheet))
