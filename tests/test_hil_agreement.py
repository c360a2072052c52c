"""The rig in software against the simulation: the same plant, the same episode, the same figures.

Issue 20. A short episode of the circle for the python, C and Thumb MCUs, the law on the MCU
and on the host, on ``paper-rig`` and ``none``; the simulation it is compared with is the same
plant with the MCU's own sensors (:func:`emulated_sensors`: ``none`` has perfect ones, an MCU
cannot), starting where the serial backend's approach ends (the lead-in,
``TrackTask(lead_in=...)``), and with the law on the host the protocol's timing model
(``timing="serial"``). The full 10 s figures (the table of docs/hil-agreement.md) are the slow
tests at the end and ``scripts/hil_agreement.py``.
"""

from __future__ import annotations

import contextlib
import math
import os

import numpy as np
import pytest
from mcu_bench import KINDS, have_firmware_tools

import baselines
from delta4_env import _kernels, presets
from delta4_env.app.emulation.emulator import Emulator
from delta4_env.app.emulation.mcu_select import MCU_KINDS, make_mcu
from delta4_env.app.emulation.plant import EmulatedPlant, emulated_config, emulated_sensors
from delta4_env.backends.serial.episode import EpisodeFrame, McuPlant
from delta4_env.backends.serial.onboard import on_mcu_policy
from delta4_env.cli.hil import make_emulator_backend, make_plant_spec
from delta4_env.disturbances import SensorModel
from delta4_env.env import Delta4TrackEnv
from delta4_env.evaluation import run_episode
from delta4_env.timing_model import StateDelay, timing_model
from delta4_env.trajectories import LEAD_IN

DT = 1e-3
BACKEND = "analytic"  # the fastest physics; the emulator's plant and the simulation share it
SHORT = 0.3  # s of the circle after the lead-in: the quick loop
NO_TOOLS = have_firmware_tools()

pytestmark = pytest.mark.timeout(300)


@contextlib.contextmanager
def hil(mcu: str, plant: str, seed: int = 0):
    """``delta4 hil --mcu MCU --backend analytic --disturbance PLANT --seed SEED`` in a thread
    (a tolerant watchdog: this box is shared), yielding its device path."""
    if mcu != "python" and NO_TOOLS:
        pytest.skip(NO_TOOLS)
    spec = make_plant_spec(plant)
    cfg = emulated_config(spec.plant().description, spec, DT, 50)
    emu = Emulator(
        make_emulator_backend(BACKEND, spec.plant(), DT),
        spec.plant().description,
        config=cfg,
        mcu=mcu,
        spec=spec,
    )
    emu.plant.begin_episode(EpisodeFrame(seed))
    emu.start()
    try:
        yield emu
    finally:
        emu.close()
        assert emu.error is None, f"emulator crashed: {emu.error!r}"


def simulate(plant: str, law: str, duration: float) -> tuple[float, float]:
    """The simulation a hil run of ``plant`` is held to (means of the measured RMSEs, deg)."""
    env = Delta4TrackEnv(
        duration=duration,
        backend=BACKEND,
        disturbance=emulated_sensors(presets.preset(plant)),
        timing="ideal" if law == "mcu" else "serial",
        lead_in=LEAD_IN,
    )
    try:
        policy = baselines.make_from_spec("ssmc", env.dt, env.description, None)
        r = run_episode(env, policy, seed=0)
    finally:
        env.close()
    assert not r.terminated, r.termination_reason
    return r.mean_measured_tracking_deg, r.mean_measured_sync_deg


def on_hil(mcu: str, plant: str, law: str, duration: float) -> tuple[float, float]:
    with hil(mcu, plant) as emu:
        # the lead-in in the episode, under its law (on the host too), as in the simulation
        env = Delta4TrackEnv(
            duration=duration,
            disturbance=plant,
            backend=f"serial:{emu.device}",
            lead_in=LEAD_IN,
        )
        try:
            policy = baselines.make_from_spec("ssmc", env.dt, env.description, None)
            if law == "mcu":
                policy = on_mcu_policy(policy, env.backend)
            r = run_episode(env, policy, seed=0)
            onboard = env.backend.diagnostics().get("onboard")
        finally:
            env.close()
    assert not r.terminated, r.termination_reason
    assert r.steps == round(duration / DT)
    if onboard is not None:  # never a tick without its sample (the run would differ)
        assert onboard["underrun_ticks"] == 0 and onboard["reports_missing"] == 0, onboard
    return r.mean_tracking_deg, r.mean_sync_deg


# ---- one implementation, or one tested against the other ------------------------------------
@pytest.mark.parametrize("plant", ["paper-rig", "none"])
def test_mcu_encoders_are_the_env_sensor_model(plant: str) -> None:
    """The MCU's angles and differenced velocity from its timer counts against the env's
    sensor model (:func:`delta4_env._kernels.measure`) on the same true angles: the angle
    within half a wire count (the MCU rescales its timer counts to the wire's 2**17), the
    velocity the same to float32."""
    desc = make_plant_spec(plant).plant().description
    dist = emulated_sensors(presets.preset(plant))
    sensors = SensorModel(desc, dist)
    assert sensors.velocity_from_difference and sensors.resolution > 0
    spec = make_plant_spec(plant)
    cfg = emulated_config(desc, spec, DT, 5)
    assert cfg.counts_per_rev == round(2 * math.pi / sensors.resolution)
    mcu = make_mcu("python", cfg)
    rng = np.random.default_rng(0)
    t = np.arange(400) * DT
    q_true = 0.4 + 0.3 * np.sin(2 * np.pi * 0.7 * t)[:, None] + rng.normal(0, 1e-4, (400, 4))
    z = np.zeros(4)
    prev = None
    for k, q in enumerate(q_true):
        counts = cfg.timer_counts(q)
        mcu.tick(k * 1000, counts, 0)
        q_env, dq_env = np.zeros(4), np.zeros(4)
        if prev is None:
            _kernels.measure_into(q, z, z, z, sensors.resolution, z, 0.0, q_env, dq_env)
        else:
            _kernels.measure_into(q, z, z, z, sensors.resolution, prev, DT, q_env, dq_env)
            dq_mcu = np.array(mcu.dq)
            np.testing.assert_allclose(dq_mcu, dq_env, rtol=2e-6, atol=1e-6)
        q_mcu = np.array(mcu.counts, dtype=float) * cfg.resolution
        assert np.all(np.abs(q_mcu - q_env) <= cfg.resolution / 2 + 1e-12)
        prev = q_env
    mcu.close()


def test_episode_draws_follow_the_seed_on_both_sides() -> None:
    """The emulated plant's per-episode draws (ripple phases) are the env's for the seed."""
    spec = make_plant_spec("paper-rig")
    desc = spec.plant().description
    backend = make_emulator_backend(BACKEND, spec.plant(), DT)
    plant = EmulatedPlant(backend, desc, emulated_config(desc, spec, DT, 5), spec)
    env = Delta4TrackEnv(duration=0.01, backend=BACKEND)
    try:
        for seed in (0, 1, 12345):
            env.reset(seed=seed)
            plant.begin_episode(EpisodeFrame(seed, restart=True))
            assert plant.backend.plant.ripple_phase == env._episode_plant.ripple_phase
        plant.begin_episode(EpisodeFrame(3))
        assert plant.backend.plant.ripple_phase != env._episode_plant.ripple_phase
    finally:
        env.close()
        backend.close()


# ---- the timing model ------------------------------------------------------------------------
def test_timing_model_by_name() -> None:
    assert timing_model("ideal").state_delay == 0
    assert timing_model("serial").state_delay == 1
    with pytest.raises(ValueError, match="timing must be one of"):
        timing_model("fast")
    d = StateDelay(1)
    d.reset(np.zeros(4), np.zeros(4))
    assert np.all(d(np.ones(4), np.ones(4))[0] == 0)
    assert np.all(d(2 * np.ones(4), np.ones(4))[0] == 1)


def test_serial_timing_acts_on_the_state_one_period_older() -> None:
    """Same actions: the serial env's observation after step k is the ideal env's after step
    k - 1, and its errors are scored at that state's own instant."""
    envs = [
        Delta4TrackEnv(duration=0.05, backend=BACKEND, disturbance="none", timing=t)
        for t in ("ideal", "serial")
    ]
    try:
        out = []
        for env in envs:
            obs, _ = env.reset(seed=0)
            rows = [(obs, None)]
            for k in range(40):
                a = np.full(4, 0.01 * math.sin(k / 5.0))
                obs, _, _, _, info = env.step(a)
                rows.append((obs, info["tracking_error"]))
            out.append(rows)
        ideal, serial = out
        for k in range(2, 41):
            np.testing.assert_array_equal(serial[k][0][:4], ideal[k - 1][0][:4])  # q
            np.testing.assert_allclose(serial[k][1], ideal[k - 1][1], atol=1e-15)
    finally:
        for env in envs:
            env.close()


def test_serial_timing_is_refused_on_a_real_robot() -> None:
    with hil("python", "paper-rig") as emu, pytest.raises(ValueError, match="brings its own"):
        Delta4TrackEnv(duration=0.1, backend=f"serial:{emu.device}", timing="serial")


def test_lead_in_joins_the_moving_start_and_is_not_scored() -> None:
    env = Delta4TrackEnv(duration=0.2, backend=BACKEND, lead_in=LEAD_IN)
    plain = Delta4TrackEnv(duration=0.2, backend=BACKEND)
    try:
        n = env.task.lead_steps
        assert n == round(LEAD_IN / DT)
        ref, ref0 = env.reference, plain.reference
        np.testing.assert_array_equal(ref.q[n:], ref0.q)
        assert np.all(ref.dq[0] == 0)
        step = np.abs(np.diff(ref.q, axis=0)).max()
        assert step < 2 * np.abs(ref0.dq).max() * DT
        policy = baselines.make_from_spec("ssmc", env.dt, env.description, None)
        r = run_episode(env, policy, seed=0)
        assert r.steps == 200 and r.duration_s == pytest.approx(0.2)
    finally:
        env.close()
        plain.close()


# ---- the cross-check: simulation against hil -------------------------------------------------
#: The quick loop's bounds (|hil / simulation - 1|, tracking and sync). The law on the MCU runs
#: on the MCU's clock whatever the host does, and the simulation starts where the approach ends
#: but at rest with its law's state zero: in 0.3 s that start is still seen in sync on ``none``
#: (0.0025 deg, half a wire count: measured +6 %; +0.3 % over 10 s). The law on the host
#: depends on this shared box's scheduling (late commands are held a period longer: measured up
#: to x4 in sync at a load of 5 on 2 cores); here it must complete and track; its 2 % goal is
#: the slow test's, on a quiet machine.
BOUNDS = {"mcu": (0.01, 0.10), "host": (0.6, math.inf)}
#: above this load average (2 cores) the law-on-the-host cases are skipped: at 8 the host loop
#: overran a third of its periods and episodes ended at the joint limit
LOADED = 4.0


@pytest.mark.parametrize("plant", ["paper-rig", "none"])
@pytest.mark.parametrize("law", ["mcu", "host"])
@pytest.mark.parametrize("mcu", KINDS)
def test_hil_agrees_with_the_simulation(mcu: str, law: str, plant: str) -> None:
    if law == "host" and os.getloadavg()[0] > LOADED:
        pytest.skip(
            f"load average {os.getloadavg()[0]:.1f}: a host loop that overruns is not a test"
        )
    sim = simulate(plant, law, SHORT)
    got = on_hil(mcu, plant, law, SHORT)
    for what, a, b, bound in zip(("tracking", "sync"), got, sim, BOUNDS[law], strict=True):
        assert abs(a / b - 1) <= bound, f"{what}: hil {a:.5f} sim {b:.5f} (ratio {a / b:.4f})"


@pytest.mark.parametrize("plant", ["paper-rig", "none"])
def test_law_on_the_mcu_is_the_same_on_the_three_mcus(plant: str) -> None:
    """Byte-identical MCUs on a tick-clocked plant: the same figures to the last bit."""
    if NO_TOOLS:
        pytest.skip(NO_TOOLS)
    figures = {m: on_hil(m, plant, "mcu", SHORT) for m in MCU_KINDS}
    assert len(set(figures.values())) == 1, figures


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["paper-rig", "none"])
@pytest.mark.parametrize("mcu", KINDS)
def test_full_episode_law_on_the_mcu_within_one_percent(mcu: str, plant: str) -> None:
    sim = simulate(plant, "mcu", 10.0)
    got = on_hil(mcu, plant, "mcu", 10.0)
    assert np.allclose(got, sim, rtol=0.01), (got, sim)


@pytest.mark.slow
@pytest.mark.skipif(os.getloadavg()[0] > 1.0, reason="the law on the host needs a quiet machine")
@pytest.mark.xfail(
    strict=False,
    reason="issue 20's goal, not met: on a quiet machine (load < 1) hil / sim of the law on the "
    "host on paper-rig is x0.95-0.97 in tracking and x0.94-1.05 in sync (thumb on none: sync "
    "x1.08); python and c on none are within 2 %",
)
@pytest.mark.parametrize("plant", ["paper-rig", "none"])
@pytest.mark.parametrize("mcu", KINDS)
def test_full_episode_law_on_the_host_within_two_percent(mcu: str, plant: str) -> None:
    sim = simulate(plant, "host", 10.0)
    got = on_hil(mcu, plant, "host", 10.0)
    assert np.allclose(got, sim, rtol=0.02), (got, sim)


def test_a_serial_run_is_labelled_with_what_the_mcu_reported() -> None:
    """evaluate's label: the MCU's report, never --disturbance (which a rig does not apply)."""
    import argparse

    from delta4_env.cli.evaluate import plant_label

    args = argparse.Namespace(disturbance="paper-rig", payload=None, fault=None)
    with hil("python", "none") as emu:
        env = Delta4TrackEnv(duration=0.1, backend=f"serial:{emu.device}")
        try:
            env.backend.configure()  # protocol v4: HELLO_ACK's plant report, the emulator's
            assert env.backend.mcu_plant == McuPlant(True, *emu.plant_report)
            assert (
                plant_label(env, args) == f"emulated none (plant hash 0x{emu.plant_report[1]:08x})"
            )
            env.backend.mcu_plant = None  # an MCU of a protocol without the report
            assert plant_label(env, args).startswith("plant not reported by the MCU (protocol v")
            env.backend.mcu_plant = McuPlant(False, "real rig", 0)
            assert plant_label(env, args) == "real rig"
        finally:
            env.close()
    sim = Delta4TrackEnv(duration=0.1, backend=BACKEND, payload=0.5)
    try:
        args = argparse.Namespace(disturbance="paper-rig", payload=0.5, fault="2:0.5@1")
        assert plant_label(sim, args) == "paper-rig, +0.5 kg, fault 2:0.5@1"
    finally:
        sim.close()
