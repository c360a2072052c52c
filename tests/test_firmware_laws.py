"""The on-board laws (docs/protocol.md section 16) on the three MCUs: the C laws against the
Python laws of baselines/, and the run's rules (reference buffer, underrun, residual)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcu_bench import DESC, DT, KINDS, Bench, M, R, S, have_firmware_tools

import baselines
from delta4_env import trajectories
from delta4_env.backends.serial import protocol as proto
from delta4_env.backends.serial.law import law_params_from_controller

pytestmark = pytest.mark.skipif(
    have_firmware_tools() is not None, reason=str(have_firmware_tools())
)
F32 = np.float32


@pytest.fixture(params=KINDS)
def bench(request: pytest.FixtureRequest):
    b = Bench(request.param)
    yield b
    b.close()


def law_frame(b: Bench, name: str, **override: object) -> proto.Message:
    params = law_params_from_controller(baselines.make(name, dt=DT))
    fields = {
        "law": int(params.law),
        "time_unit": params.time_unit,
        "boundary_layer": params.boundary_layer,
        "residual_limit": 0.3,
        "gains": params.flat(),
    }
    fields.update(override)
    return b.one(M.LAW, **fields)


def ref_frame(b: Bench, index: int, q, dq=(0.0,) * 4, ddq=(0.0,) * 4) -> list:
    return b.send(M.REFERENCE, index=index, q=list(q), dq=list(dq), ddq=list(ddq))


def run_frame(b: Bench, run: int = 1, every: int = 1, hold: int = 5):
    return b.one(M.RUN, run=run, report_every=every, hold_periods=hold)


def reports(msgs: list[proto.Message]) -> list[proto.Message]:
    return [m for m in msgs if m.type == M.REPORT]


# ---- C laws against the Python laws ---------------------------------------------------------
@pytest.mark.parametrize("name", ["pid", "spid", "smc", "ssmc"])
def test_c_law_equals_python_law_to_float32(bench: Bench, name: str) -> None:
    """2000 ticks of the circle's joint reference, the joints off it by up to 0.1 deg: the
    torque the MCU outputs against baselines' u (float64) through the same clip and scale.
    Reported as max |du| in volts over the unclipped ticks after the bumpless transfer (the
    first transfer_periods ticks add a decaying offset from the hold's torque: section 16)."""
    b = bench
    ref = trajectories.joint_reference(DESC, trajectories.resolve("circle"), 2.5, DT)
    ctrl = baselines.make(name, dt=DT)
    ctrl.reset()
    b.q = list(ref.q[0])
    b.tick()
    b.tick()  # at the start, at rest
    b.enabled()
    assert law_frame(b, name).reply == R.OK
    n = 2000
    rng = np.random.default_rng(3)
    phase = rng.uniform(0, 2 * math.pi, 4)
    # v4: a run starts at rest at the current pose (sample 0), then the circle from sample 1
    ref_frame(b, 0, ref.q[0])
    for k in range(199):
        ref_frame(b, k + 1, ref.q[k], ref.dq[k], ref.ddq[k])
    assert run_frame(b).reply == R.OK
    reports(b.tick())  # tick 0: the rest sample
    du, n_unclipped, flips = [], 0, 0
    volts = DESC.command_full_scale_volts
    npv = float(F32(DESC.command_full_scale_torque / volts))
    for k in range(n):
        if k + 199 < len(ref.t):
            ref_frame(b, k + 200, ref.q[k + 199], ref.dq[k + 199], ref.ddq[k + 199])
        t = k * DT
        b.q = list(ref.q[k] + np.radians(0.1) * np.sin(7.0 * t + phase))
        (rep,) = reports(b.tick())
        assert rep.tick == k + 1 and rep.mcu_state == S.ENABLED
        q = np.asarray(rep.counts, float) * float(F32(b.config.resolution))
        q_d = np.asarray([float(F32(x)) for x in ref.q[k]])
        dq_d = np.asarray([float(F32(x)) for x in ref.dq[k]])
        ddq_d = np.asarray([float(F32(x)) for x in ref.ddq[k]])
        u = ctrl.compute(q, np.asarray(rep.dq), q_d, dq_d, ddq_d, DT)
        tau = np.asarray(rep.tau_applied)
        if k < b.config.transfer_periods:
            continue
        for i in range(4):
            if abs(u[i]) < volts:
                n_unclipped += 1
                d = abs(tau[i] / npv - u[i])
                if name in ("smc", "ssmc") and d > 1.9 * 0.025:  # sign(s) flipped at s ~ 0
                    flips += 1
                    continue
                du.append(d)
    worst = max(du)
    print(
        f"{name} on {b.mcu.kind}: max |du| {worst:.2e} V over {n_unclipped} unclipped "
        f"joint-ticks, {flips} sign(s) flips at s ~ 0"
    )
    assert n_unclipped > 2 * (n - b.config.transfer_periods) and worst < 2e-4 and flips <= 2


# ---- the run's rules --------------------------------------------------------------------------
def test_law_refused_out_of_range_without_fault(bench: Bench) -> None:
    b = bench.enabled()
    gains = law_params_from_controller(baselines.make("ssmc", dt=DT)).flat()
    bad = list(gains)
    bad[0] = -1.0  # lambda < 0
    st = law_frame(b, "ssmc", gains=bad)
    assert st.reply == R.BAD_VALUE and st.mcu_state == S.ENABLED
    assert law_frame(b, "ssmc", law=9).reply == R.BAD_VALUE
    assert law_frame(b, "ssmc", time_unit=math.nan).reply == R.BAD_VALUE
    eta_too_big = list(gains)
    eta_too_big[8] = 100.0  # eta beyond the full scale volts
    assert law_frame(b, "ssmc", gains=eta_too_big).reply == R.BAD_VALUE
    assert law_frame(b, "ssmc").reply == R.OK


def test_run_needs_a_law_and_its_first_sample(bench: Bench) -> None:
    b = bench.enabled()
    assert run_frame(b).reply == R.REFUSED_STATE  # no law
    law_frame(b, "ssmc")
    assert run_frame(b).reply == R.REFUSED_STATE  # no sample for tick 0
    ref_frame(b, 0, [0.4] * 4)
    assert run_frame(b, every=0).reply == R.BAD_VALUE
    assert run_frame(b).reply == R.OK
    assert run_frame(b).reply == R.OK  # a retransmitted RUN: nothing to do
    assert b.torque(0.1).reply == R.REFUSED_STATE  # the law owns the outputs
    assert law_frame(b, "pid").reply == R.REFUSED_STATE  # not while running


def test_underrun_holds_then_stops(bench: Bench) -> None:
    """The buffer runs dry after tick 9: the law holds the last sample's pose for hold_periods
    ticks (REPORT tick advancing), then FAULT with BUFFER_UNDERRUN and the controlled stop (v4;
    v3 ramped the torque to zero under servo and the arm fell): never an uncommanded torque."""
    b = bench.enabled()
    law_frame(b, "pid")
    for k in range(10):
        ref_frame(b, k, [0.408] * 4)  # 0.46 deg above the joints: a steady torque
    assert run_frame(b, hold=5).reply == R.OK
    out = []
    for _ in range(40):
        out += b.tick()
    reps = reports(out)
    taus = [r.tau_applied[0] for r in reps]
    hold_flag = [bool(r.fault_flags & proto.Fault.UNDERRUN_HOLD) for r in reps]
    assert [r.tick for r in reps] == list(range(len(reps)))
    assert not any(hold_flag[:10]) and all(hold_flag[10:])
    assert len(reps) == 10 + 5  # the 6th dry tick begins the stop
    ev = [m for m in out if m.type == M.STATE and m.reply == R.EVENT]
    assert ev[0].mcu_state == S.FAULT and ev[0].fault_flags & proto.Fault.BUFFER_UNDERRUN
    assert ev[0].mode == proto.Mode.STOP
    assert ev[0].tau_applied[0] == pytest.approx(taus[-1], abs=1e-6)  # no bump into the stop
    assert b.mcu.servo_on and b.mcu.torque != (0.0,) * 4  # decelerating, holding
    assert b.one(M.DISABLE).mcu_state == S.DISABLED  # acknowledged like any latched fault
    b.stopped()
    assert not b.mcu.servo_on and b.mcu.status().brake == proto.Brake.ENGAGED


def test_a_late_sample_resumes_the_run_during_hold(bench: Bench) -> None:
    b = bench.enabled()
    law_frame(b, "pid")
    for k in range(5):
        ref_frame(b, k, [0.4] * 4)
    run_frame(b, hold=5)
    for _ in range(7):  # ticks 0..6: 5 and 6 dry
        b.tick()
    ref_frame(b, 3, [0.4] * 4)  # late: refused, REF_ERROR
    for k in range(7, 20):
        ref_frame(b, k, [0.4] * 4)
    (rep,) = reports(b.tick())
    assert rep.tick == 7 and not rep.fault_flags & proto.Fault.UNDERRUN_HOLD
    assert rep.fault_flags & proto.Fault.REF_ERROR and rep.buffered == 12
    assert b.mcu.status().state == S.ENABLED


def test_residual_added_bounded_rate_limited_and_held(bench: Bench) -> None:
    """v4: the residual is clamped to the LAW's residual_limit (0.3 N*m here) and moves at
    most residual_step (0.05 N*m) per tick toward the one received; then it is held."""
    b = bench.enabled()
    law_frame(b, "pid")
    for k in range(30):
        ref_frame(b, k, [0.4] * 4)  # at the joints: the law outputs 0, the residual alone
    run_frame(b)
    (r0,) = reports(b.tick())
    assert r0.tau_applied == pytest.approx([0.0] * 4, abs=1e-4)
    b.send(M.RESIDUAL, tau=[0.1, -0.2, 0.0, 5.0])
    taus = [reports(b.tick())[0].tau_applied for _ in range(8)]
    assert taus[0] == pytest.approx([0.05, -0.05, 0.0, 0.05], abs=1e-4)
    assert taus[1] == pytest.approx([0.1, -0.1, 0.0, 0.1], abs=1e-4)
    assert taus[7] == pytest.approx([0.1, -0.2, 0.0, 0.3], abs=1e-3)  # 5.0 clamped to 0.3
    b.send(M.RESIDUAL, tau=[math.nan] * 4)  # refused, the old one held
    (r3,) = reports(b.tick())
    assert r3.fault_flags & proto.Fault.REF_ERROR and r3.mcu_state == S.ENABLED
    assert r3.tau_applied == pytest.approx([0.1, -0.2, 0.0, 0.3], abs=1e-3)


def test_reports_decimated(bench: Bench) -> None:
    b = bench.enabled()
    law_frame(b, "smc")
    for k in range(40):
        ref_frame(b, k, [0.4] * 4)
    run_frame(b, every=10)
    out = []
    for _ in range(35):
        out += b.tick()
    assert [r.tick for r in reports(out)] == [0, 10, 20, 30]
    st = run_frame(b, run=0)
    assert st.reply == R.OK and st.mode == proto.Mode.HOLD  # RUN 0: back under the hold
    assert b.torque(0.2).reply == R.OK  # then torque mode
