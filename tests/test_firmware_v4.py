"""Protocol version 4 on the three MCUs (python, c, thumb): every refusal of issue 19's item 1
(ENABLE's gravity, TORQUE before the brake, REFERENCE against the physics, RESIDUAL, RUN, LAW
and its stability bounds) and the points an independent implementation found open in version
3, each decided in docs/protocol.md (section 17 lists them with the test here that pins it).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from mcu_bench import DESC, DT, KINDS, Bench, M, R, S, have_firmware_tools

from delta4_env.backends.serial import protocol as proto
from delta4_env.backends.serial.law import LawBounds, LawParams

pytestmark = pytest.mark.skipif(
    have_firmware_tools() is not None, reason=str(have_firmware_tools())
)
F32 = np.float32
F = proto.Fault
PID = [40.0] * 4 + [0.5] * 4 + [0.2] * 4 + [0.0] * 4  # kp, ki, kd, beta (Table 1's, T = 1)
SMC = [270.0] * 4 + [0.2] * 4 + [0.025] * 4 + [0.0] * 4  # lambda, k, eta, beta (T = 1 ms)
Q0 = 0.4  # rad: the bench's joints


@pytest.fixture(params=KINDS)
def kind(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture
def bench(kind: str):
    b = Bench(kind)
    yield b
    b.close()


def law(b: Bench, law_id: int = 1, gains=None, t: float = 1.0, phi: float = 0.0, res=0.3):
    return b.one(
        M.LAW,
        law=law_id,
        time_unit=t,
        boundary_layer=phi,
        residual_limit=res,
        gains=list(PID if gains is None else gains),
    )


def ref(b: Bench, k: int, q=Q0, dq=0.0, ddq=0.0) -> list[proto.Message]:
    def four(x):
        return list(x) if isinstance(x, (list, tuple)) else [float(x)] * 4

    return b.send(M.REFERENCE, index=k, q=four(q), dq=four(dq), ddq=four(ddq))


def run(b: Bench, r: int = 1, every: int = 1, hold: int = 5) -> proto.Message:
    return b.one(M.RUN, run=r, report_every=every, hold_periods=hold)


def reports(msgs: list[proto.Message]) -> list[proto.Message]:
    return [m for m in msgs if m.type == M.REPORT]


def running(b: Bench, n: int = 50) -> Bench:
    """ENABLED, the PID selected, samples 0..n-1 at rest at the pose, RUN, one tick."""
    b.enabled()
    assert law(b).reply == R.OK
    for k in range(n):
        ref(b, k)
    assert run(b).reply == R.OK
    b.tick()
    return b


def one_report(b: Bench) -> proto.Message:
    (rep,) = reports(b.tick())
    return rep


def in_fault(b: Bench) -> Bench:
    b.enabled()
    b.torque(math.nan)
    assert b.mcu.status().state == S.FAULT
    return b


def in_estop(b: Bench) -> Bench:
    b.enabled()
    b.one(M.ESTOP, reason=0)
    assert b.mcu.status().state == S.ESTOP
    return b


# ---- ENABLE ----------------------------------------------------------------------------------
@pytest.mark.parametrize("g", [math.nan, math.inf, 1.01, -1.01])
def test_enable_gravity_refused(bench: Bench, g: float) -> None:
    """ENABLE's gravity feed-forward: non-finite or |g| > gravity_limit (1.0 N*m) is BAD_VALUE,
    nothing changes, no fault (section 5, ENABLE)."""
    b = bench
    b.hello()
    st = b.enable([0.5, 0.5, g, 0.5])
    assert st.reply == R.BAD_VALUE and st.mcu_state == S.DISABLED and not b.mcu.servo_on
    assert not st.fault_flags & (F.BAD_COMMAND | F.WATCHDOG)
    st = b.enable(1.0)  # the bound itself is accepted
    assert st.reply == R.OK and st.mcu_state == S.ENABLED and st.mode == proto.Mode.HOLD


def test_enable_refused_by_state(kind: str) -> None:
    """IDLE: REFUSED_STATE; FAULT, ESTOP: REFUSED_FAULT; DISABLED while a stop runs: NOT_READY."""
    b = Bench(kind)
    assert b.enable().reply == R.REFUSED_STATE
    in_fault(b)
    assert b.enable().reply == R.REFUSED_FAULT
    b.close()
    b = in_estop(Bench(kind))
    assert b.enable().reply == R.REFUSED_FAULT
    b.close()
    b = Bench(kind).enabled()
    st = b.one(M.DISABLE)
    assert st.mcu_state == S.DISABLED and st.mode == proto.Mode.STOP
    st = b.enable()
    assert st.reply == R.NOT_READY and st.mcu_state == S.DISABLED
    b.stopped()
    assert b.enable().reply == R.OK
    b.close()


def test_enable_holds_with_the_gravity_it_was_sent(bench: Bench) -> None:
    """The hold's first tick outputs ENABLE's gravity (no uncommanded zero), servo on."""
    b = bench
    b.hello()
    st = b.enable([0.69, -0.2, 0.3, 0.0])
    assert st.mode == proto.Mode.HOLD and b.mcu.servo_on
    b.tick()
    assert b.mcu.torque == pytest.approx((0.69, -0.2, 0.3, 0.0), abs=1e-5)


# ---- TORQUE ----------------------------------------------------------------------------------
def test_torque_not_ready_until_the_brake_released(bench: Bench) -> None:
    """TORQUE (and RUN) are NOT_READY while the brake releases; the hold acts meanwhile."""
    b = bench
    b.hello()
    b.enable(0.3)
    st = b.torque(0.3)
    assert st.reply == R.NOT_READY and st.mode == proto.Mode.HOLD
    assert st.brake == proto.Brake.RELEASING
    b.release_brake()
    assert b.torque(0.3).reply == R.OK


def test_torque_rate_bound(bench: Bench) -> None:
    """TORQUE moves the output by at most torque_step (0.5 N*m) per frame, RATE_LIMITED while so."""
    b = bench.enabled()
    st = b.torque(1.2)
    assert st.reply == R.OK and st.fault_flags & F.RATE_LIMITED
    assert b.mcu.torque == pytest.approx((0.5,) * 4, abs=1e-6)
    assert not b.torque(1.0).fault_flags & F.RATE_LIMITED


# ---- REFERENCE -------------------------------------------------------------------------------
def _refused_in_run(b: Bench, **sample: object) -> None:
    """One sample for index 60 (beyond the buffered 50: a gap) refused: REF_ERROR, counted."""
    n0 = one_report(b).ref_rejected
    ref(b, 60, **sample)  # type: ignore[arg-type]
    rep = one_report(b)
    assert rep.fault_flags & F.REF_ERROR, sample
    assert rep.ref_rejected == n0 + 1 and rep.mcu_state == S.ENABLED


def _accepted_in_run(b: Bench, **sample: object) -> None:
    n0 = one_report(b).ref_rejected
    ref(b, 60, **sample)  # type: ignore[arg-type]
    rep = one_report(b)
    assert not rep.fault_flags & F.REF_ERROR, sample
    assert rep.ref_rejected == n0


@pytest.mark.parametrize("field", ["q", "dq", "ddq"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_reference_non_finite_refused(bench: Bench, field: str, bad: float) -> None:
    b = running(bench)
    _refused_in_run(b, **{field: [Q0 if field == "q" else 0.0] * 3 + [bad]})


def test_reference_velocity_bound(kind: str) -> None:
    """|dq_d| <= ref_velocity (15 rad/s): isolated with a stop_decel that keeps the stop's
    distance inside the range; the sample's step is consistent with its velocity."""
    b = running(Bench(kind, stop_decel=5000.0, ref_step=1.0))
    v = b.config.ref_velocity
    _refused_in_run(b, q=Q0, dq=v * 1.01)
    _accepted_in_run(b, q=Q0, dq=v * 0.99)
    b.close()


def test_reference_acceleration_bound(bench: Bench) -> None:
    b = running(bench)
    _refused_in_run(b, ddq=[0.0, 0.0, 0.0, 201.0])
    _accepted_in_run(b, ddq=[0.0, 0.0, 0.0, 199.0])


def test_reference_joint_range(kind: str) -> None:
    """q_d within [ref_lower, ref_upper] (the description's range); isolated from the step check."""
    b = running(Bench(kind, ref_step=10.0))
    lo, hi = DESC.joint_lower, DESC.joint_upper
    _refused_in_run(b, q=[Q0, Q0, Q0, hi + 0.01])
    _refused_in_run(b, q=[lo - 0.01, Q0, Q0, Q0])
    _accepted_in_run(b, q=[Q0, Q0, Q0, hi - 0.01])
    b.close()


def test_reference_stop_distance_inside_the_range(kind: str) -> None:
    """Where a controlled stop from the sample would end, q_d + dq_d |dq_d| / (2 stop_decel),
    must be inside the range: 2 rad/s toward the upper limit 0.1 rad before it is refused
    (0.2 rad of braking), away from it accepted."""
    b = running(Bench(kind, ref_step=10.0))
    q = DESC.joint_upper - 0.1
    _refused_in_run(b, q=q, dq=2.0)
    _accepted_in_run(b, q=q, dq=-2.0)
    b.close()


def test_reference_consistency_and_the_jump_never_realised(bench: Bench) -> None:
    """A sample inconsistent with its predecessor (a 0.3 deg step at rest; ref_step 0.05 deg)
    is refused, and so is every later sample that would realise it (checked against the latest
    accepted one): the buffer runs dry, the run ends in the controlled stop, never in the jump."""
    b = running(bench)
    jump = Q0 + math.radians(0.3)
    n0 = one_report(b).ref_rejected
    for k in range(50, 60):
        ref(b, k, q=jump)
    rep = one_report(b)
    assert rep.ref_rejected == n0 + 10 and rep.fault_flags & F.REF_ERROR
    out = b.advance(0.1)
    ev = [m for m in out if m.type == M.STATE and m.reply == R.EVENT]
    assert ev and ev[0].fault_flags & F.BUFFER_UNDERRUN and ev[0].mode == proto.Mode.STOP
    taus = [r.tau_applied for r in reports(out)]
    assert max(abs(t) for tau in taus for t in tau) < 0.05  # the law never chased the jump
    # a step within ref_step is accepted
    b2 = running(Bench(b.mcu.kind))
    for k in range(50, 60):
        ref(b2, k, q=Q0 + math.radians(0.04))
    assert not one_report(b2).fault_flags & F.REF_ERROR
    b2.close()


def test_reference_window_refused(bench: Bench) -> None:
    """index < run_tick (late) or >= run_tick + 256 (beyond the buffer) is refused."""
    b = running(bench)
    n0 = one_report(b).ref_rejected
    tick = one_report(b).tick
    ref(b, tick - 1)
    ref(b, tick + 256 + 5)
    rep = one_report(b)
    assert rep.ref_rejected == n0 + 2 and rep.fault_flags & F.REF_ERROR


def test_reference_refused_without_a_law_or_outside_enabled(bench: Bench) -> None:
    b = bench
    b.hello()
    ref(b, 0)  # DISABLED, no law
    assert b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR
    assert law(b).reply == R.OK  # LAW is accepted in DISABLED
    ref(b, 0)  # DISABLED with a law: still refused
    assert b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR
    b.enable()
    b.release_brake()
    ref(b, 0)
    assert not b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR


# ---- RESIDUAL --------------------------------------------------------------------------------
def test_residual_refusals(bench: Bench) -> None:
    """Non-finite, no law, not ENABLED: refused, REF_ERROR, counted like a REFERENCE."""
    b = bench
    b.hello()
    b.send(M.RESIDUAL, tau=[0.1] * 4)  # DISABLED
    assert b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR
    b.enable()
    b.release_brake()
    b.send(M.RESIDUAL, tau=[0.1] * 4)  # ENABLED, no law
    assert b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR
    law(b)
    for k in range(50):
        ref(b, k)
    run(b)
    n0 = one_report(b).ref_rejected
    b.send(M.RESIDUAL, tau=[0.1, 0.1, math.inf, 0.1])
    rep = one_report(b)
    assert rep.fault_flags & F.REF_ERROR and rep.ref_rejected == n0 + 1
    assert rep.tau_applied == pytest.approx([0.0] * 4, abs=1e-4)


def test_residual_bounded_by_the_law_and_stale_after_a_timeout(bench: Bench) -> None:
    """Clamped at LAW's residual_limit (0.3 here); after residual_timeout_periods (30) without a
    RESIDUAL it decays to zero at residual_step per tick, RESIDUAL_STALE set, the run goes on."""
    b = running(bench, n=200)
    b.send(M.RESIDUAL, tau=[2.0] * 4)
    taus = [one_report(b) for _ in range(29)]
    assert taus[-1].tau_applied == pytest.approx([0.3] * 4, abs=1e-3)
    assert not taus[-1].fault_flags & F.RESIDUAL_STALE
    later = [one_report(b) for _ in range(12)]
    stale = [r for r in later if r.fault_flags & F.RESIDUAL_STALE]
    assert stale and stale[-1].tau_applied == pytest.approx([0.0] * 4, abs=0.01)  # the law
    assert all(r.mcu_state == S.ENABLED and r.mode == proto.Mode.RUN for r in later)


def _stream(b: Bench, ticks: int) -> list[proto.Message]:
    """Tick ``ticks`` times, keeping the buffer 100 samples ahead (at rest at the pose)."""
    reps = []
    for _ in range(ticks):
        rep = one_report(b)
        ref(b, rep.tick + 100)
        reps.append(rep)
    return reps


def test_residual_cleared_at_run_and_law(bench: Bench) -> None:
    """Peer point 'does the residual survive RUN 0 or a new run': never; LAW clears it too.
    Read after the new run's bumpless transfer (200 ticks): the pure law's output alone."""
    b = running(bench, n=100)
    b.send(M.RESIDUAL, tau=[0.2] * 4)
    assert _stream(b, 10)[-1].tau_applied[0] > 0.19
    assert run(b, r=0).mode == proto.Mode.HOLD
    for k in range(100):
        ref(b, k)
    assert run(b).reply == R.OK  # a new run starts with no residual
    assert _stream(b, 210)[-1].tau_applied == pytest.approx([0.0] * 4, abs=0.01)
    b.send(M.RESIDUAL, tau=[0.2] * 4)
    assert _stream(b, 10)[-1].tau_applied[0] > 0.19
    run(b, r=0)
    assert law(b).reply == R.OK  # LAW clears it as well (and empties the buffer)
    for k in range(100):
        ref(b, k)
    run(b)
    assert _stream(b, 210)[-1].tau_applied == pytest.approx([0.0] * 4, abs=0.01)


# ---- RUN -------------------------------------------------------------------------------------
def test_run_refusals_in_order(kind: str) -> None:
    """Peer point 'RUN in FAULT/ESTOP': REFUSED_FAULT (IDLE, DISABLED: REFUSED_STATE); then,
    ENABLED: running -> OK; no law or no sample 0 -> REFUSED_STATE; the brake not released ->
    NOT_READY; run not 1, report_every 0, the first sample off the pose -> BAD_VALUE."""
    b = Bench(kind)
    assert run(b).reply == R.REFUSED_STATE  # IDLE
    b.hello()
    assert run(b).reply == R.REFUSED_STATE  # DISABLED
    in_fault(b)
    assert run(b).reply == R.REFUSED_FAULT
    b.close()
    b = in_estop(Bench(kind))
    assert run(b).reply == R.REFUSED_FAULT
    b.close()
    b = Bench(kind)
    b.hello()
    b.enable()
    assert run(b).reply == R.REFUSED_STATE  # no law
    law(b)
    assert run(b).reply == R.REFUSED_STATE  # no sample for index 0
    ref(b, 0)
    assert run(b).reply == R.NOT_READY  # the brake still releasing
    b.release_brake()
    assert run(b, r=2).reply == R.BAD_VALUE
    assert run(b, every=0).reply == R.BAD_VALUE
    assert run(b).reply == R.OK
    assert run(b).reply == R.OK  # running: a retransmission, nothing to do
    b.close()


@pytest.mark.parametrize(
    ("q", "dq", "ok"),
    [
        (Q0 + math.radians(0.45), 0.0, True),
        (Q0 + math.radians(0.55), 0.0, False),  # first_tolerance 0.5 deg
        (Q0 - math.radians(2.0), 0.0, False),  # issue 19's "a first sample 2 deg off"
        (Q0, 0.04, True),
        (Q0, 0.06, False),  # first_velocity 0.05 rad/s
    ],
)
def test_run_first_sample_at_the_pose_at_rest(bench: Bench, q: float, dq: float, ok: bool) -> None:
    b = bench.enabled()
    law(b)
    ref(b, 0, q=[Q0, Q0, q, Q0], dq=[0.0, 0.0, dq, 0.0])
    st = run(b)
    assert st.reply == (R.OK if ok else R.BAD_VALUE)
    assert st.mcu_state == S.ENABLED and st.mode == (proto.Mode.RUN if ok else proto.Mode.HOLD)


def test_tracking_supervision(bench: Bench) -> None:
    """|q_d - q| > track_limit (3 deg) for track_periods (20) ticks: TRACKING, the controlled
    stop; 19 ticks then back within: nothing. (Overspeed off: the bench's joints jump.)"""
    b = running(Bench(bench.mcu.kind, hard_velocity=1e6), n=250)
    b.q = [Q0, Q0, Q0 + math.radians(3.5), Q0]
    for _ in range(19):
        b.tick()
    b.q = [Q0] * 4
    b.tick()
    assert b.mcu.status().state == S.ENABLED
    b.q = [Q0, Q0, Q0 + math.radians(3.5), Q0]
    out = b.advance(0.021)
    ev = [m for m in out if m.type == M.STATE and m.reply == R.EVENT]
    assert ev and ev[0].fault_flags & F.TRACKING and ev[0].mode == proto.Mode.STOP
    b.close()


# ---- LAW -------------------------------------------------------------------------------------
def _pid(**set_) -> list[float]:
    g = list(PID)
    names = {"kp": 0, "ki": 1, "kd": 2, "beta": 3}
    for name, v in set_.items():
        g[4 * names[name] + 3] = v  # joint 4
    return g


def _smc(**set_) -> list[float]:
    g = list(SMC)
    names = {"lam": 0, "k": 1, "eta": 2, "beta": 3}
    for name, v in set_.items():
        g[4 * names[name] + 3] = v
    return g


DT32 = float(F32(DT))
LAW_CASES = {  # name: (law, gains, T, phi, residual_limit, accepted)
    "pid_table1": (1, PID, 1.0, 0.0, 0.3, True),
    "smc_table1": (3, SMC, DT32, 0.0, 0.3, True),
    "law_5": (5, PID, 1.0, 0.0, 0.3, False),
    "T_below_one_period": (3, SMC, float(np.nextafter(F32(DT), F32(0))), 0.0, 0.3, False),
    "T_1e-6": (3, SMC, 1e-6, 0.0, 0.3, False),
    "T_above_1s": (1, PID, 1.5, 0.0, 0.3, False),
    "T_nan": (1, PID, math.nan, 0.0, 0.3, False),
    "phi_negative": (3, SMC, DT32, -1.0, 0.3, False),
    "phi_above_1e6": (3, SMC, DT32, 2e6, 0.3, False),
    "residual_limit_negative": (1, PID, 1.0, 0.0, -0.1, False),
    "residual_limit_above_torque_limit": (1, PID, 1.0, 0.0, 1.4, False),
    "residual_limit_torque_limit": (1, PID, 1.0, 0.0, float(F32(1.3)), True),
    "gain_nan": (1, _pid(ki=math.nan), 1.0, 0.0, 0.3, False),
    "eta_negative": (3, _smc(eta=-0.01), DT32, 0.0, 0.3, False),
    "ki_negative": (1, _pid(ki=-0.1), 1.0, 0.0, 0.3, False),
    "beta_above_1e3": (2, _pid(beta=1001.0), 1.0, 0.0, 0.3, False),
    "eta_above_full_scale": (3, _smc(eta=9.0), DT32, 1e6, 0.3, False),
    "eta_sign_above_1V": (3, _smc(eta=1.5), DT32, 0.0, 0.3, False),
    "eta_sign_1V": (3, _smc(eta=1.0), DT32, 0.0, 0.3, True),
    "eta_8V_sign": (3, _smc(eta=8.0), DT32, 0.0, 0.3, False),  # issue 19's chattering case
    "kp_1e5": (1, _pid(kp=1e5), 1.0, 0.0, 0.3, False),  # issue 19's limit cycle
    "kp_eff_above_100": (1, _pid(kp=101.0, kd=0.3), 1.0, 0.0, 0.3, False),
    "kp_eff_100": (1, _pid(kp=100.0, kd=0.3), 1.0, 0.0, 0.3, True),
    "kd_eff_above_0.9": (1, _pid(kd=0.95), 1.0, 0.0, 0.3, False),
    "kd_eff_0.9": (1, _pid(kd=0.9), 1.0, 0.0, 0.3, True),
    "kd_below_0.002_kp": (1, _pid(kd=0.079), 1.0, 0.0, 0.3, False),
    "kd_0.002_kp": (1, _pid(kd=0.081), 1.0, 0.0, 0.3, True),
    "ki_above_20_kp": (1, _pid(ki=801.0), 1.0, 0.0, 0.3, False),
    "ki_20_kp": (1, _pid(ki=799.0), 1.0, 0.0, 0.3, True),
    "spid_coupling_kp_eff": (2, _pid(kp=90.0, kd=0.3, beta=10.0), 1.0, 0.0, 0.3, False),
}


@pytest.mark.parametrize("case", list(LAW_CASES))
def test_law_refusals(bench: Bench, case: str) -> None:
    """Every LAW bound of section 16 / 8c on each MCU: BAD_VALUE, nothing changed, no fault;
    the host's LawParams.check (the firmware's d4_law_check in Python) agrees."""
    law_id, gains, t, phi, res, ok = LAW_CASES[case]
    b = bench.enabled()
    st = law(b, law_id, gains, t, phi, res)
    assert st.reply == (R.OK if ok else R.BAD_VALUE), case
    assert st.mcu_state == S.ENABLED and not st.fault_flags & F.BAD_COMMAND
    if law_id <= 4:
        params = LawParams(
            proto.Law(law_id),
            t,
            phi,
            tuple(tuple(gains[4 * p + j] for j in range(4)) for p in range(4)),
            res,
        )
        assert params.check(LawBounds()) == ok
    if not ok:  # nothing changed: no law selected, so a run cannot start
        ref(b, 0)
        assert run(b).reply == R.REFUSED_STATE


def test_law_refused_by_state(kind: str) -> None:
    """LAW: IDLE and during a run REFUSED_STATE; FAULT, ESTOP REFUSED_FAULT; DISABLED OK."""
    b = Bench(kind)
    assert law(b).reply == R.REFUSED_STATE
    b.hello()
    assert law(b).reply == R.OK
    in_fault(b)
    assert law(b).reply == R.REFUSED_FAULT
    b.close()
    b = in_estop(Bench(kind))
    assert law(b).reply == R.REFUSED_FAULT
    b.close()
    b = running(Bench(kind))
    assert law(b).reply == R.REFUSED_STATE
    b.close()


def test_law_bounds_compared_in_float32(bench: Bench) -> None:
    """Peer point 'T's lower bound in double on one MCU, float32 on the others': every LAW
    bound is compared in float32 on every MCU. A kd at the float32 neighbour of 0.002 x kp
    where the double comparison would answer the other way; and T at one period exactly."""
    b = bench.enabled()
    case = None
    for kp in np.arange(F32(10), F32(100), F32(0.37), dtype=F32):
        lim = F32(0.002) * kp
        for kd in (np.nextafter(lim, F32(0)), lim, np.nextafter(lim, F32(1))):
            f32_ok = not kd < lim
            if f32_ok != (not float(kd) < 0.002 * float(kp)):
                case = (float(kp), float(kd), f32_ok)
                break
        if case:
            break
    assert case is not None
    kp, kd, f32_ok = case
    st = law(b, 1, _pid(kp=kp, kd=kd))
    assert st.reply == (R.OK if f32_ok else R.BAD_VALUE)
    assert law(b, 3, SMC, DT32).reply == R.OK  # T = float32(period): the bound itself


# ---- the peer points -------------------------------------------------------------------------
def test_underrun_holds_the_pose_at_rest(kind: str) -> None:
    """Peer points 'REPORT tick during a hold' and 'what the law targets while the last sample
    is held': the tick is the run tick and advances; the law targets the last sample's pose
    at rest (dq_d = ddq_d = 0): two runs whose last samples differ only in dq_d and ddq_d output
    the same torque in every held tick."""
    held = []
    for last_dq, last_ddq in ((0.0, 0.0), (0.02, 5.0)):
        b = Bench(kind).enabled()
        assert law(b).reply == R.OK
        for k in range(9):
            ref(b, k, q=Q0 + 0.001)  # 0.06 deg above the joints: the law pushes
        ref(b, 9, q=Q0 + 0.001, dq=last_dq, ddq=last_ddq)
        assert run(b, hold=5).reply == R.OK
        reps = reports(b.advance(0.0151))
        assert [r.tick for r in reps] == list(range(len(reps)))
        held.append([r.tau_applied for r in reps if r.fault_flags & F.UNDERRUN_HOLD])
        b.close()
    assert len(held[0]) == 5 and held[0] == held[1]


def test_ref_error_clears_outside_a_run(bench: Bench) -> None:
    """Peer point 'REF_ERROR never clears outside a run': it is live, cleared by the next
    STATE, HELLO_ACK or REPORT that carried it, in or out of a run."""
    b = bench.enabled()
    law(b)
    ref(b, 0, q=math.nan)
    assert b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR
    assert not b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR
    ref(b, 0, q=math.nan)
    assert b.hello().fault_flags & F.REF_ERROR
    assert not b.one(M.HEARTBEAT).fault_flags & F.REF_ERROR


def test_reference_refusals_counted(bench: Bench) -> None:
    """Peer point 'refusals are counted in no field': REPORT ref_rejected counts every refused
    REFERENCE and RESIDUAL since boot (u16), including those refused outside a run."""
    b = bench.enabled()
    ref(b, 0)  # no law: refused
    b.send(M.RESIDUAL, tau=[0.1] * 4)  # no law: refused
    law(b)
    for k in range(50):
        ref(b, k)
    run(b)
    assert one_report(b).ref_rejected == 2
    ref(b, 70, q=math.nan)
    ref(b, 71, ddq=500.0)
    b.send(M.RESIDUAL, tau=[math.nan] * 4)
    assert one_report(b).ref_rejected == 5


def test_bandwidth_figures_match_the_layout(bench: Bench) -> None:
    """Peer point 'section 2's bandwidth figures are version 1's': the frame sizes on the wire
    (TORQUE 26 B, STATE 74 B, REFERENCE 62 B, RESIDUAL 26 B, REPORT 77 B) and section 2's text."""
    b = bench.enabled()
    sizes = {
        "TORQUE": len(proto.encode(M.TORQUE, 1, tau=[0.0] * 4)),
        "REFERENCE": len(proto.encode(M.REFERENCE, 1, index=0, q=[0.0] * 4, dq=[0.0] * 4,
                                      ddq=[0.0] * 4)),
        "RESIDUAL": len(proto.encode(M.RESIDUAL, 1, tau=[0.0] * 4)),
        "STATE": len(b.mcu.receive(proto.encode(M.HEARTBEAT, 99), b.now_us)),
    }  # fmt: skip
    law(b)
    for k in range(20):
        ref(b, k)
    run(b)
    b.now_us = (b.now_us // 1000 + 1) * 1000
    sizes["REPORT"] = len(b.mcu.tick(b.now_us, b.config.timer_counts(b.q), 0))
    assert sizes == {"TORQUE": 26, "REFERENCE": 62, "RESIDUAL": 26, "STATE": 74, "REPORT": 77}
    text = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| bandwidth at 1 kHz"))
    for figure in ("26 B/period", "74 B/period", "62 B/period", "26 B per RESIDUAL",
                   "77 B/period"):  # fmt: skip
        assert figure in row, figure
