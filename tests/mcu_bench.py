"""An MCU (python, c or thumb) on a fake microsecond clock: send frames, tick, read replies."""

from __future__ import annotations

import math

import pytest

from delta4_env import description
from delta4_env.app.emulation.mcu import McuConfig
from delta4_env.app.emulation.mcu_select import MCU_KINDS, make_mcu
from delta4_env.backends.serial import protocol as proto

DT = 1e-3
DESC = description.load()
S = proto.McuState
R = proto.Reply
M = proto.MsgType


def have_firmware_tools() -> str | None:
    """None when zig and unicorn are installed, else the reason the C/Thumb MCUs cannot run."""
    try:
        import unicorn  # noqa: F401
        import ziglang  # noqa: F401
    except ModuleNotFoundError as exc:
        return f"firmware toolchain missing ({exc.name}): pip install -e '.[firmware]'"
    return None


#: pytest parameters over the three MCUs
KINDS = [pytest.param(k, id=k) for k in MCU_KINDS]


class Bench:
    """One MCU of ``kind``; the joints at ``q`` (rad), board inputs in :attr:`inputs`."""

    def __init__(self, kind: str, **changes: object) -> None:
        self.config = McuConfig.from_description(DESC, DT, 5, **changes)
        self.mcu = make_mcu(kind, self.config)
        self.now_us = 0
        self.seq = 0
        self.parser = proto.host_parser()
        self.q = [0.4] * 4
        self.inputs = 0
        self.tick()

    def raw(self, data: bytes) -> list[proto.Message]:
        return self.parser.feed(self.mcu.receive(data, self.now_us))

    def send(self, t: proto.MsgType, seq: int | None = None, **fields: object) -> list:
        if seq is None:
            self.seq += 1
            seq = self.seq
        return self.raw(proto.encode(t, seq, **fields))

    def one(self, t: proto.MsgType, seq: int | None = None, **fields: object) -> proto.Message:
        (reply,) = self.send(t, seq, **fields)
        return reply

    def hello(self, **override: object) -> proto.Message:
        fields = {
            "version": proto.PROTOCOL_VERSION,
            "schema_hash": proto.SCHEMA_HASH,
            "control_period_us": 1000,
        }
        fields.update(override)
        return self.one(M.HELLO, **fields)

    def torque(self, tau: float | list[float], seq: int | None = None) -> proto.Message:
        values = tau if isinstance(tau, list) else [tau] * 4
        return self.one(M.TORQUE, seq, tau=values)

    def tick(self) -> list[proto.Message]:
        """Advance to the next period boundary and run the tick there."""
        self.now_us = (self.now_us // 1000 + 1) * 1000
        out = self.mcu.tick(self.now_us, self.config.timer_counts(self.q), self.inputs)
        return self.parser.feed(out)

    def advance(self, seconds: float) -> list[proto.Message]:
        """Tick at every period boundary up to now + seconds."""
        end = self.now_us + round(seconds * 1e6)
        out = []
        while (self.now_us // 1000 + 1) * 1000 <= end:
            out += self.tick()
        self.now_us = end
        return out

    def enable(self, gravity: float | list[float] = 0.0) -> proto.Message:
        values = gravity if isinstance(gravity, list) else [gravity] * 4
        return self.one(M.ENABLE, gravity=values)

    def enabled(self, gravity: float | list[float] = 0.0) -> Bench:
        """HELLO, ENABLE, and the ticks until the brake has released (TORQUE accepted)."""
        assert self.hello().reply == R.OK
        assert self.enable(gravity).mcu_state == S.ENABLED
        self.release_brake()
        return self

    def release_brake(self) -> None:
        for _ in range(200):
            if self.mcu.status().brake in (proto.Brake.RELEASED, proto.Brake.NONE):
                return
            self.tick()
        raise AssertionError("the brake did not release")

    def stopped(self, limit: float = 1.0) -> list[proto.Message]:
        """Tick until the controlled stop is over (mode OFF or a powered hold)."""
        out: list[proto.Message] = []
        for _ in range(round(limit / DT)):
            if self.mcu.status().mode != proto.Mode.STOP:
                return out
            out += self.tick()
        raise AssertionError("the controlled stop did not end")

    def close(self) -> None:
        self.mcu.close()


def limit_q() -> tuple[float, float]:
    """The firmware's hard joint band (rad), as in McuConfig.from_description."""
    return DESC.joint_lower - math.radians(5.0), DESC.joint_upper + math.radians(5.0)
