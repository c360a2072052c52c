"""What a stop does to a gravity-loaded arm: scripted host scenarios on an emulated clock.

:class:`Rig` puts an MCU (python, c or thumb), the analytic plant (gravity, no friction: the
worst case) and the holding brakes (:mod:`.brake`) on one microsecond clock, without a pty or
wall-clock sleeps, and a scripted host talks frames to it. :func:`run_scenario` plays one of
:data:`SCENARIOS` (the cases of issue 19: ENABLE then silence, host stalls at rest and moving,
the reference streamer or the agent killed, reference jumps and limits, a first sample off the
pose, a LAW out of bounds, weak and stuck brakes, session end, HELLO mid-run, the ESTOP frame)
and measures, from the per-tick log: the sag (degrees from the pose at the trigger), the travel
after standstill, the time to standstill and to the end of the stop, the motor torque when the
brake grips, the peak torque rate, whether a joint limit was reached, and how it ended.

The module also runs on protocol version 3 (main before issue 19) so that the two can be
compared (``scripts/stop_sag.py``): there the brake follows servo-on, as the drives' MBR output.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from delta4_env import description as description_mod
from delta4_env import kinematics
from delta4_env.app.emulation.brake import BrakeModel, BrakeSpec, brake_spec
from delta4_env.app.emulation.mcu import McuConfig
from delta4_env.app.emulation.mcu_select import make_mcu
from delta4_env.backends import make_backend
from delta4_env.backends.base import PlantConfig
from delta4_env.backends.serial import protocol as proto

M = proto.MsgType
V4 = proto.PROTOCOL_VERSION >= 4
DT = 1e-3
PID_GAINS = (  # Table 1 PID (baselines/data/table1.toml): kp, ki, kd, beta per joint
    (40.0, 40.0, 36.5, 36.5),
    (0.5, 0.5, 0.001, 0.001),
    (0.2, 0.2, 0.25, 0.25),
    (0.0, 0.0, 0.0, 0.0),
)
STILL = 0.01  # rad/s: the plant at rest


class Rig:
    """An MCU, the plant and the brakes on one clock; the host's side of the link."""

    def __init__(self, kind: str, brake: str | BrakeSpec | None = "real") -> None:
        self.desc = description_mod.load()
        spec = brake_spec(brake) if isinstance(brake, str) else brake
        extra = {"brake": spec is not None} if V4 else {}
        self.config = McuConfig.from_description(self.desc, DT, 5, **extra)
        self.mcu = make_mcu(kind, self.config)
        plant = PlantConfig(description=self.desc)
        self.plant = make_backend("analytic", plant, DT)
        self._scratch = make_backend("analytic", plant, DT)
        self.pose = np.asarray(self.desc.home_pose, dtype=float)
        self.q0 = kinematics.inverse(self.desc, self.pose)
        for b in (self.plant, self._scratch):
            b.reset(self.q0, np.zeros(4), self.pose)
            b.step(np.zeros(4))
        self.plant.reset(self.q0, np.zeros(4), self.pose)
        self.brake = BrakeModel(spec, DT, self.q0)
        self.supported = spec is None  # no brake: on a support until the first servo-on
        self.parser = proto.host_parser()
        self.seq = 0
        self.now_us = 0
        self.inbox: list[proto.Message] = []
        self.rows: list[tuple] = []  # per tick: t, state, mode, brake, coil, gripping, q, tau, son
        self.run(0.2 if spec is not None else DT)  # the arm settles in the brake's play

    # ---- the link --------------------------------------------------------------------------
    def send(self, t: proto.MsgType, **fields: object) -> list[proto.Message]:
        self.seq = (self.seq + 1) & 0xFFFF
        out = self.parser.feed(self.mcu.receive(proto.encode(t, self.seq, **fields), self.now_us))
        self.inbox += out
        return out

    def tick(self) -> None:
        mcu = self.mcu
        if mcu.servo_on:
            self.supported = False
        q, dq = self.plant.joint_state()
        coil = bool(getattr(mcu, "brake_released", mcu.servo_on))  # v3: MBR follows SON
        tau = np.asarray(mcu.torque, dtype=float) if mcu.servo_on else np.zeros(4)
        if not self.supported:
            self.plant.step(tau + self.brake.torque(coil, q, dq))
        self.now_us += 1000
        q, _ = self.plant.joint_state()
        self.inbox += self.parser.feed(mcu.tick(self.now_us, self.config.timer_counts(q), 0))
        st = mcu.status()
        self.rows.append(
            (
                self.now_us * 1e-6,
                int(st.state),
                int(getattr(st, "mode", 0)),
                int(getattr(st, "brake", 0)),
                coil,
                self.brake.gripping,
                q.copy(),
                np.asarray(mcu.torque, dtype=float) * mcu.servo_on,
                bool(mcu.servo_on),
            )
        )

    def run(self, seconds: float, each: Callable[[], None] | None = None) -> None:
        for _ in range(round(seconds / DT)):
            if each is not None:
                each()
            self.tick()

    # ---- the host's knowledge --------------------------------------------------------------
    def gravity(self, q: np.ndarray) -> np.ndarray:
        """The torque that holds the plant still at ``q`` (N*m): one step from rest with zero
        torque and with a unit torque on each joint, solved for zero velocity."""
        b = self._scratch
        pose, _ = kinematics.forward(self.desc, q, self.pose)

        def dq_after(tau: np.ndarray) -> np.ndarray:
            b.reset(q, np.zeros(4), pose)
            b.step(tau)
            return b.joint_state()[1]

        d0 = dq_after(np.zeros(4))
        a = np.column_stack([dq_after(np.eye(4)[i]) - d0 for i in range(4)])
        return -np.linalg.solve(a, d0)

    def q(self) -> np.ndarray:
        return self.plant.joint_state()[0]

    def state(self) -> proto.Message:
        (st,) = self.send(M.HEARTBEAT)
        return st

    def hello(self) -> proto.Message:
        (ack,) = self.send(
            M.HELLO,
            version=proto.PROTOCOL_VERSION,
            schema_hash=proto.SCHEMA_HASH,
            control_period_us=1000,
        )
        return ack

    def enable(self) -> None:
        """ENABLE (with the model's gravity in v4), then wait for the brake to release."""
        if V4:
            g = np.clip(self.gravity(self.q()), -0.99, 0.99)
            self.send(M.ENABLE, gravity=[float(x) for x in g])
            for _ in range(200):
                if self.state().brake in (proto.Brake.RELEASED, proto.Brake.NONE):
                    return
                self.tick()
        else:
            self.send(M.ENABLE)

    def close(self) -> None:
        self.mcu.close()


class TorqueHost:
    """A host in torque mode: joint PD + integral around ``ref(t)`` plus the model's gravity,
    one TORQUE per period while :attr:`alive`."""

    def __init__(self, rig: Rig, ref: Callable[[float], tuple[np.ndarray, np.ndarray]]) -> None:
        self.rig, self.ref = rig, ref
        self.t = 0.0
        self.alive = True
        self.integral = np.zeros(4)

    def __call__(self) -> None:
        self.t += DT
        if not self.alive:
            return
        q_d, dq_d = self.ref(self.t)
        q, dq = self.rig.plant.joint_state()
        e = q_d - q
        self.integral = np.clip(self.integral + e * DT, -0.01, 0.01)
        tau = self.rig.gravity(q) + 60.0 * e + 1.5 * (dq_d - dq) + 300.0 * self.integral
        self.rig.send(M.TORQUE, tau=[float(x) for x in tau])


class LawHost:
    """A host running the Table 1 PID on the MCU: LAW, prefill, RUN, one sample per tick
    ``lead`` ahead while :attr:`streaming`; RESIDUAL frames every 10 ms while :attr:`agent`."""

    def __init__(self, rig: Rig, ref: Callable[[int], tuple[np.ndarray, np.ndarray]]) -> None:
        self.rig, self.ref = rig, ref
        self.sent = 0
        self.tick = 0
        self.streaming = True
        self.agent: np.ndarray | None = None
        self.lead = 200

    def law(self, gains: tuple = PID_GAINS) -> proto.Message:
        flat = [float(g) for row in gains for g in row]
        extra = {"residual_limit": 0.3} if V4 else {}
        (st,) = self.rig.send(M.LAW, law=1, time_unit=1.0, boundary_layer=0.0, gains=flat, **extra)
        return st

    def sample(self, k: int) -> None:
        q, dq = self.ref(k)
        z = [0.0] * 4
        self.rig.send(
            M.REFERENCE, index=k, q=[float(x) for x in q], dq=[float(x) for x in dq], ddq=z
        )

    def start(self) -> proto.Message:
        for k in range(self.lead):
            self.sample(k)
        self.sent = self.lead
        extra = {} if V4 else {"ramp_periods": 50}
        (st,) = self.rig.send(M.RUN, run=1, report_every=1, hold_periods=5, **extra)
        return st

    def __call__(self) -> None:
        self.tick += 1
        if self.streaming:
            while self.sent < self.tick + self.lead:
                self.sample(self.sent)
                self.sent += 1
        if self.agent is not None and self.tick % 10 == 0:
            self.rig.send(M.RESIDUAL, tau=[float(x) for x in self.agent])


@dataclasses.dataclass
class Result:
    scenario: str
    mcu: str
    brake: str
    version: int
    sag_deg: float  # the largest joint deviation from the pose at the trigger
    settle_sag_deg: float  # the largest deviation after standstill from the standstill pose
    standstill_s: float | None  # trigger -> the plant at rest for good
    stop_s: float | None  # trigger -> servo off (or the end of the stop in a powered hold)
    tau_at_grip: float | None  # N*m: the motor torque when the brake gripped
    peak_rate: float  # N*m/s: the largest torque change over one period after the trigger
    limit_reached: bool
    end: str  # braked, powered hold, falling/moving, ...
    state: str
    flags: str
    note: str = ""


def _measure(rig: Rig, name: str, kind: str, brake: str, i0: int, note: str = "") -> Result:
    rows = rig.rows[i0:]
    q = np.array([r[6] for r in rows])
    tau = np.array([r[7] for r in rows])
    t = np.array([r[0] for r in rows]) - rows[0][0]
    dq = np.vstack([np.zeros((1, 4)), np.diff(q, axis=0) / DT])
    sag = float(np.degrees(np.max(np.abs(q - q[0])))) if len(q) else 0.0
    moving = np.any(np.abs(dq) > STILL, axis=1)
    last_move = int(np.nonzero(moving)[0][-1]) if np.any(moving) else -1
    at_rest = last_move + 1 < len(rows) - 20
    standstill = float(t[last_move + 1]) if at_rest else None
    settle = (
        float(np.degrees(np.max(np.abs(q[last_move + 1 :] - q[last_move + 1]))))
        if at_rest
        else math.nan
    )
    son = np.array([r[8] for r in rows])
    off = np.nonzero(~son)[0]
    stop_s = float(t[off[0]]) if len(off) else None
    if V4:
        ends = [
            k for k, r in enumerate(rows) if r[2] in (int(proto.Mode.OFF), int(proto.Mode.HOLD))
        ]
        started = [k for k, r in enumerate(rows) if r[2] == int(proto.Mode.STOP)]
        if started:
            after = [k for k in ends if k > started[0]]
            stop_s = float(t[after[0]]) if after else None
    grips = [k for k in range(1, len(rows)) if rows[k][5] and not rows[k - 1][5]]
    tau_grip = float(np.max(np.abs(tau[grips[0]]))) if grips else None
    rate = float(np.max(np.abs(np.diff(tau, axis=0)))) / DT if len(tau) > 1 else 0.0
    lo, hi = rig.desc.joint_lower, rig.desc.joint_upper
    limit = bool(np.any(q < lo) or np.any(q > hi))
    last = rows[-1]
    servo = bool(last[8])
    if not at_rest:
        end = "moving"
    elif last[5] and not servo:
        end = "braked"
    elif servo:
        end = "powered hold"
    else:
        end = "at rest, no brake, no torque"
    st = rig.mcu.status()
    return Result(
        name,
        kind,
        brake,
        proto.PROTOCOL_VERSION,
        round(sag, 4),
        round(settle, 4) if at_rest else math.nan,
        standstill,
        stop_s,
        tau_grip,
        round(rate, 1),
        limit,
        end,
        proto.McuState(st.state).name,
        proto.describe_faults(st.flags),
        note,
    )
