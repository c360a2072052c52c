"""The scenarios of issue 19 on :class:`~.stop_scenarios.Rig` (module doc there).

Each scenario builds the rig, brings the arm under the host's control at the home pose (23.2
deg, gravity 0.69 N*m per joint), triggers its event, runs ``after`` s more and measures from
the trigger. ``python -m delta4_env.app.emulation.stop_cases`` or ``scripts/stop_sag.py``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from delta4_env.app.emulation.brake import BrakeSpec, brake_spec
from delta4_env.app.emulation.stop_scenarios import (
    DT,
    V4,
    LawHost,
    M,
    Result,
    Rig,
    TorqueHost,
    _measure,
)
from delta4_env.backends.serial import protocol as proto

SETTLE = 0.3  # s under the host's control before the trigger
AFTER = 1.0  # s measured after it


def _rest(rig: Rig) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    q0 = rig.q().copy()
    return lambda t: (q0, np.zeros(4))


def _moving(rig: Rig, speed: float = 2.0, accel: float = 20.0):
    """Down at ``speed`` rad/s after a ramp at ``accel``, all four joints (platform down)."""
    q0 = rig.q().copy()
    t1 = speed / accel

    def ref(t: float) -> tuple[np.ndarray, np.ndarray]:
        if t < t1:
            return q0 + 0.5 * accel * t * t, np.full(4, accel * t)
        return q0 + 0.5 * accel * t1 * t1 + speed * (t - t1), np.full(4, speed)

    return ref, t1 + 0.05  # trigger 50 ms into the constant speed


def _torque_session(rig: Rig, ref=None, settle: float = SETTLE) -> TorqueHost:
    rig.hello()
    rig.enable()
    host = TorqueHost(rig, ref or _rest(rig))
    rig.run(settle, host)
    return host


def _stall(duration: float | None, moving: bool):
    def scenario(rig: Rig) -> int:
        rig.hello()
        rig.enable()
        if moving:
            ref, at = _moving(rig)
        else:
            ref, at = _rest(rig), SETTLE
        host = TorqueHost(rig, ref)
        rig.run(at, host)
        i0 = len(rig.rows)
        host.alive = False
        if duration is None:
            rig.run(AFTER)
        else:
            rig.run(duration, host)
            host.alive = True
            rig.run(AFTER - duration, host)
        return i0

    return scenario


def _enable_silence(rig: Rig) -> int:
    rig.hello()
    i0 = len(rig.rows)
    rig.send(
        M.ENABLE, gravity=[float(x) for x in np.clip(rig.gravity(rig.q()), -0.99, 0.99)]
    ) if V4 else rig.send(M.ENABLE)
    rig.run(AFTER)
    return i0


def _law_session(rig: Rig, ref=None) -> LawHost:
    """Torque mode at rest, then the Table 1 PID on the MCU holding the pose (or ``ref``)."""
    _torque_session(rig, settle=0.1)
    q0 = rig.q().copy()
    host = LawHost(rig, ref or (lambda k: (q0, np.zeros(4))))
    host.law()
    host.start()
    rig.run(SETTLE, host)
    return host


def _streamer_killed(rig: Rig) -> int:
    host = _law_session(rig)
    i0 = len(rig.rows)
    host.streaming = False
    rig.run(AFTER, host)
    return i0


def _streamer_killed_moving(rig: Rig) -> int:
    """The law on the MCU tracking a descent at 1 rad/s (after a 0.25 s ramp), the streamer
    killed 0.3 s in: the buffer (200 ms) runs on, then the underrun's controlled stop."""
    _torque_session(rig, settle=0.1)
    q0 = rig.q().copy()
    vmax, t1 = 1.0, 0.25

    def ref(k: int) -> tuple[np.ndarray, np.ndarray]:
        t = k * DT
        if t < t1:
            return q0 + 0.5 * vmax / t1 * t * t, np.full(4, vmax * t / t1)
        return q0 + 0.5 * vmax * t1 + vmax * (t - t1), np.full(4, vmax)

    host = LawHost(rig, ref)
    host.law()
    host.start()
    rig.run(0.3, host)
    i0 = len(rig.rows)
    host.streaming = False
    rig.run(AFTER, host)
    return i0


def _agent_killed(rig: Rig) -> int:
    host = _law_session(rig)
    host.agent = np.full(4, 0.2)
    rig.run(0.2, host)
    i0 = len(rig.rows)
    host.agent = None
    rig.run(AFTER, host)
    return i0


def _ref_jump(deg: float):
    def scenario(rig: Rig) -> int:
        q0 = rig.q().copy()
        jump = np.array([math.radians(deg), 0.0, 0.0, 0.0])
        k_jump = round(SETTLE / DT) + 250  # beyond the prefill: streamed live
        host = LawHost(rig, lambda k: (q0 + (jump if k >= k_jump else 0.0), np.zeros(4)))
        _torque_session(rig, settle=0.1)
        host.law()
        host.start()
        rig.run(k_jump / 1000 - host.lead / 1000, host)
        i0 = len(rig.rows)
        rig.run(AFTER, host)
        return i0

    return scenario


def _ref_beyond_limits(rig: Rig) -> int:
    q0 = rig.q().copy()
    speed = 1.0
    up = rig.desc.joint_upper

    def ref(k: int) -> tuple[np.ndarray, np.ndarray]:
        t = max(0.0, k * DT - 0.2)
        return q0 + speed * t, np.full(4, speed if k * DT > 0.2 else 0.0)

    host = LawHost(rig, ref)
    _torque_session(rig, settle=0.1)
    host.law()
    host.start()
    cross = 0.2 + (up - q0[0]) / speed  # the reference leaves the joint range
    rig.run(cross - 0.15, host)
    i0 = len(rig.rows)
    rig.run(AFTER, host)
    return i0


def _first_off(rig: Rig) -> int:
    _torque_session(rig, settle=0.1)
    q0 = rig.q().copy()
    off = q0 + np.array([math.radians(2.0), 0.0, 0.0, 0.0])
    host = LawHost(rig, lambda k: (off, np.zeros(4)))
    host.law()
    i0 = len(rig.rows)
    host.start()
    rig.run(AFTER, host)
    return i0


def _law_out_of_bounds(rig: Rig) -> int:
    _torque_session(rig, settle=0.1)
    q0 = rig.q().copy()
    host = LawHost(rig, lambda k: (q0, np.zeros(4)))
    i0 = len(rig.rows)
    host.law(((1e5,) * 4, (0.0,) * 4, (0.0,) * 4, (0.0,) * 4))
    host.start()
    rig.run(AFTER, host)
    return i0


def _session_end(reason: int):
    def scenario(rig: Rig) -> int:
        host = _torque_session(rig)
        i0 = len(rig.rows)
        host.alive = False
        for _ in range(3):
            rig.send(M.ESTOP, reason=reason)
        rig.run(AFTER)
        return i0

    return scenario


def _hello_mid_run(rig: Rig) -> int:
    host = _law_session(rig)
    i0 = len(rig.rows)
    host.streaming = False
    rig.hello()
    rig.run(AFTER)
    return i0


SCENARIOS: dict[str, Callable[[Rig], int]] = {
    "enable_silence": _enable_silence,
    "stall_10ms_rest": _stall(0.010, False),
    "stall_100ms_rest": _stall(0.100, False),
    "stall_forever_rest": _stall(None, False),
    "stall_10ms_moving": _stall(0.010, True),
    "stall_100ms_moving": _stall(0.100, True),
    "stall_forever_moving": _stall(None, True),
    "streamer_killed": _streamer_killed,
    "streamer_killed_moving": _streamer_killed_moving,
    "agent_killed": _agent_killed,
    "ref_jump_0.3deg": _ref_jump(0.3),
    "ref_jump_5deg": _ref_jump(5.0),
    "ref_beyond_limits": _ref_beyond_limits,
    "first_sample_2deg_off": _first_off,
    "law_out_of_bounds": _law_out_of_bounds,
    "session_end": _session_end(int(proto.EstopReason.HOST_CLOSE)),
    "hello_mid_run": _hello_mid_run,
    "estop_frame": _session_end(int(proto.EstopReason.OPERATOR)),
    "brake_too_weak": _stall(None, False),
    "brake_stuck_released": _stall(None, False),
}
BRAKE_CASES = {  # scenarios that bring their own brake (with --brake real)
    "brake_too_weak": BrakeSpec(static_torque=0.3),
    "brake_stuck_released": BrakeSpec(stuck_released=True),
}


# Scenarios whose trigger comes while the arm moves: the sag is the travel after standstill
# (the braking distance from the trigger is in ``sag_deg`` and cannot be 0.2 deg).
MOVING = {
    "stall_10ms_moving",
    "stall_100ms_moving",
    "stall_forever_moving",
    "streamer_killed_moving",
    "ref_beyond_limits",
}
NO_STOP = {"agent_killed"}  # not a stop: the run goes on, the residual decayed (RESIDUAL_STALE)
BRAKE_FAULT = set(BRAKE_CASES)  # a brake that cannot hold: the stop ends in a powered hold


def goal(r: dict) -> tuple[str, bool]:
    """Issue 19's goal for a result row (``dataclasses.asdict`` of a v4 :class:`Result`, NaN as
    None) and whether it is met: with a brake, braked at standstill within 0.2 deg; without one
    (or with a brake that cannot hold), a powered hold within 0.5 deg; never a joint limit."""
    name, brake = r["scenario"], r["brake"]
    if r["end"] == "n/a":
        return "n/a (needs a brake)", True
    sag = r["settle_sag_deg"] if name in MOVING else r["sag_deg"]
    which = "settle" if name in MOVING else "sag"
    if r["limit_reached"] or sag is None:
        return "no joint limit, at rest", False
    if name in NO_STOP:
        return f"run goes on, {which} <= 0.5", r["end"] == "powered hold" and sag <= 0.5
    if brake == "real" and name not in BRAKE_FAULT:
        return f"braked, {which} <= 0.2", r["end"] == "braked" and sag <= 0.2
    return f"powered hold, {which} <= 0.5", r["end"] == "powered hold" and sag <= 0.5


def run_scenario(name: str, kind: str = "python", brake: str = "real") -> Result:
    """Play scenario ``name`` on MCU ``kind`` with ``--brake`` ``brake``; its measurements."""
    if name not in SCENARIOS:
        raise ValueError(f"scenario must be one of {', '.join(SCENARIOS)}, got {name!r}")
    spec = brake_spec(brake)
    if spec is not None and name in BRAKE_CASES:
        spec = BRAKE_CASES[name]
    elif name in BRAKE_CASES:
        return dataclasses.replace(_skip(name, kind, brake), note="needs a brake")
    rig = Rig(kind, spec)
    try:
        i0 = SCENARIOS[name](rig)
        return _measure(rig, name, kind, brake, i0)
    finally:
        rig.close()


def _skip(name: str, kind: str, brake: str) -> Result:
    nan = math.nan
    return Result(
        name,
        kind,
        brake,
        proto.PROTOCOL_VERSION,
        nan,
        nan,
        None,
        None,
        None,
        nan,
        False,
        "n/a",
        "n/a",
        "n/a",
    )
