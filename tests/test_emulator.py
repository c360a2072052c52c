"""The emulated MCU: its state machine on a fake clock, then the emulator on a real pty."""

from __future__ import annotations

import math
import os
import select
import time
import tty

import numpy as np
import pytest

from delta4_env import description
from delta4_env.hardware import protocol as proto
from delta4_env.hardware.emulator import Emulator
from delta4_env.hardware.faults import FaultConfig, FaultInjector
from delta4_env.hardware.mcu import Mcu, McuConfig
from delta4_env.hardware.toy_plant import DoubleIntegratorBackend

DT = 1e-3
DESC = description.load()
S = proto.McuState


class Bench:
    """An MCU on a fake clock: send frames, read back decoded replies."""

    def __init__(self, **changes: object) -> None:
        self.mcu = Mcu(McuConfig.from_description(DESC, DT, 5, **changes), now=0.0)
        self.mcu.set_measurement([0.4] * 4, [0.0] * 4)
        self.now = 0.0
        self.seq = 0
        self.parser = proto.host_parser()

    def send(self, t: proto.MsgType, **fields: object) -> list[proto.Message]:
        self.seq += 1
        (msg,) = proto.mcu_parser().feed(proto.encode(t, self.seq, **fields))
        return self.parser.feed(b"".join(self.mcu.on_frame(msg, self.now)))

    def one(self, t: proto.MsgType, **fields: object) -> proto.Message:
        (reply,) = self.send(t, **fields)
        return reply

    def hello(self, **override: object) -> proto.Message:
        fields = {"version": 1, "schema_hash": proto.SCHEMA_HASH, "control_period_us": 1000}
        fields.update(override)
        return self.one(proto.MsgType.HELLO, **fields)

    def advance(self, seconds: float) -> list[proto.Message]:
        """Tick at every period boundary up to now + seconds."""
        out = []
        end = self.now + seconds
        k = round(self.now / DT)
        while (k + 1) * DT <= end + 1e-12:
            k += 1
            self.now = k * DT
            out += self.parser.feed(b"".join(self.mcu.tick(self.now)))
        self.now = end
        return out

    def enabled(self) -> Bench:
        assert self.hello().reply == proto.Reply.OK
        assert self.one(proto.MsgType.ENABLE).mcu_state == S.ENABLED
        return self


# ---- the state machine ------------------------------------------------------------------
def test_handshake_and_refusals_before_it() -> None:
    b = Bench()
    assert b.mcu.state == S.IDLE
    assert b.one(proto.MsgType.ENABLE).reply == proto.Reply.REFUSED_STATE
    assert b.one(proto.MsgType.TORQUE, tau=[1.0] * 4).reply == proto.Reply.REFUSED_STATE
    assert b.mcu.applied == [0.0] * 4
    ack = b.hello()
    assert ack.type == proto.MsgType.HELLO_ACK and ack.echo_seq == b.seq
    assert (ack.reply, ack.mcu_state, ack.watchdog_periods, ack.encoder_bits) == (0, 1, 5, 17)
    assert ack.schema_hash == proto.SCHEMA_HASH and ack.control_period_us == 1000
    assert b.one(proto.MsgType.TORQUE, tau=[1.0] * 4).reply == proto.Reply.REFUSED_STATE


@pytest.mark.parametrize(
    ("field", "value", "code"),
    [
        ("version", 2, proto.Reply.VERSION_MISMATCH),
        ("schema_hash", proto.SCHEMA_HASH ^ 1, proto.Reply.SCHEMA_MISMATCH),
        ("control_period_us", 2000, proto.Reply.PERIOD_MISMATCH),
    ],
)
def test_handshake_mismatch(field: str, value: int, code: proto.Reply) -> None:
    b = Bench()
    ack = b.hello(**{field: value})
    assert ack.reply == code and ack.mcu_state == S.IDLE
    assert b.one(proto.MsgType.ENABLE).reply == proto.Reply.REFUSED_STATE


def test_torque_applied_clamped_and_echoed() -> None:
    b = Bench().enabled()
    st = b.one(proto.MsgType.TORQUE, tau=[1.0, -2.0, 10.0, -10.0])
    assert st.echo_seq == b.seq and st.reply == proto.Reply.OK
    limit = DESC.peak_torque
    assert b.mcu.applied == [1.0, -2.0, limit, -limit]
    assert st.fault_flags & proto.Fault.TORQUE_CLAMPED
    assert st.tau_applied == pytest.approx([1.0, -2.0, limit, -limit], rel=1e-6)
    assert st.counts == (round(0.4 / DESC.encoder_resolution),) * 4
    st = b.one(proto.MsgType.TORQUE, tau=[0.5] * 4)
    assert not st.fault_flags & proto.Fault.TORQUE_CLAMPED


def test_nan_torque_faults_and_is_not_applied() -> None:
    b = Bench().enabled()
    b.one(proto.MsgType.TORQUE, tau=[1.0] * 4)
    st = b.one(proto.MsgType.TORQUE, tau=[math.nan, 0.0, 0.0, 0.0])
    assert st.reply == proto.Reply.BAD_VALUE and st.mcu_state == S.FAULT
    assert st.fault_flags & proto.Fault.BAD_COMMAND and b.mcu.applied == [0.0] * 4
    assert b.one(proto.MsgType.ENABLE).reply == proto.Reply.REFUSED_FAULT
    assert b.one(proto.MsgType.DISABLE).mcu_state == S.DISABLED  # acknowledged
    assert b.one(proto.MsgType.ENABLE).mcu_state == S.ENABLED


def test_stale_sequence_dropped() -> None:
    b = Bench().enabled()
    b.one(proto.MsgType.TORQUE, tau=[1.0] * 4)
    b.seq -= 2  # a delayed duplicate
    st = b.one(proto.MsgType.TORQUE, tau=[2.0] * 4)
    assert st.reply == proto.Reply.STALE_SEQ and b.mcu.applied == [1.0] * 4


def test_watchdog_trips_between_n_and_n_plus_one_periods() -> None:
    b = Bench().enabled()
    assert b.advance(0.1) == []  # not armed before the first command
    assert b.mcu.state == S.ENABLED
    b.now += 0.4e-3  # command mid-period
    b.one(proto.MsgType.TORQUE, tau=[1.0] * 4)
    t_cmd = b.now
    events = b.advance(0.0045)
    assert events == [] and b.mcu.applied == [1.0] * 4
    b.one(proto.MsgType.HEARTBEAT)  # heartbeats never feed the watchdog
    events = b.advance(0.002)
    (ev,) = events
    assert ev.reply == proto.Reply.EVENT and ev.mcu_state == S.FAULT
    assert ev.fault_flags & proto.Fault.WATCHDOG and ev.tau_applied == (0.0,) * 4
    (lat,) = b.mcu.watchdog_latencies
    assert 5 * DT < lat <= 6 * DT
    assert lat == pytest.approx(math.ceil((t_cmd + 5 * DT) / DT) * DT - t_cmd)


def test_estop_latched_until_explicit_clear() -> None:
    b = Bench().enabled()
    b.one(proto.MsgType.TORQUE, tau=[1.0] * 4)
    st = b.one(proto.MsgType.ESTOP, reason=int(proto.EstopReason.OPERATOR))
    assert st.mcu_state == S.ESTOP and b.mcu.applied == [0.0] * 4
    assert st.fault_flags & proto.Fault.ESTOP_HOST
    for t in (proto.MsgType.ENABLE, proto.MsgType.DISABLE):
        assert b.one(t).reply == proto.Reply.REFUSED_FAULT
    assert b.one(proto.MsgType.TORQUE, tau=[1.0] * 4).reply == proto.Reply.REFUSED_FAULT
    assert b.hello().mcu_state == S.ESTOP  # reconnecting does not clear it
    b.advance(0.05)
    assert b.mcu.state == S.ESTOP
    st = b.one(proto.MsgType.ESTOP_CLEAR)
    assert st.mcu_state == S.DISABLED and not st.fault_flags & proto.ESTOP_FAULTS
    assert b.one(proto.MsgType.ENABLE).mcu_state == S.ENABLED


def test_estop_button() -> None:
    b = Bench().enabled()
    b.mcu.estop_button = True
    (ev,) = b.advance(DT)
    assert ev.mcu_state == S.ESTOP and ev.fault_flags & proto.Fault.ESTOP_BUTTON
    assert b.one(proto.MsgType.ESTOP_CLEAR).reply == proto.Reply.ESTOP_ACTIVE
    b.mcu.estop_button = False
    assert b.one(proto.MsgType.ESTOP_CLEAR).mcu_state == S.DISABLED


def test_drive_alarm_fault() -> None:
    b = Bench().enabled()
    b.one(proto.MsgType.TORQUE, tau=[1.0] * 4)
    b.mcu.drive_alarm[1] = True
    (ev,) = b.advance(DT)
    assert ev.mcu_state == S.FAULT and ev.fault_flags & proto.Fault.DRIVE_ALARM_2
    assert b.one(proto.MsgType.DISABLE).reply == proto.Reply.REFUSED_FAULT  # alarm still active
    b.mcu.drive_alarm[1] = False
    st = b.one(proto.MsgType.DISABLE)
    assert st.mcu_state == S.DISABLED and st.fault_flags == 0


def test_hard_joint_limit() -> None:
    b = Bench().enabled()
    b.mcu.set_measurement([DESC.joint_upper + 0.2, 0.4, 0.4, 0.4], [0.0] * 4)
    (ev,) = b.advance(DT)
    assert ev.fault_flags & proto.Fault.JOINT_LIMIT and ev.mcu_state == S.FAULT


def test_new_session_never_inherits_enable() -> None:
    b = Bench().enabled()
    b.one(proto.MsgType.TORQUE, tau=[1.0] * 4)
    assert b.hello().mcu_state == S.DISABLED and b.mcu.applied == [0.0] * 4


def test_rx_errors_reported() -> None:
    b = Bench().enabled()
    b.mcu.on_bad_frame(3)
    st = b.one(proto.MsgType.HEARTBEAT)
    assert st.rx_bad_frames == 3 and st.fault_flags & proto.Fault.RX_ERROR
    assert not b.one(proto.MsgType.HEARTBEAT).fault_flags & proto.Fault.RX_ERROR


# ---- fault injection --------------------------------------------------------------------
def _frames(n: int) -> list[bytes]:
    return [proto.encode(proto.MsgType.TORQUE, i, tau=[0.1 * i, 0.0, 0.0, 0.0]) for i in range(n)]


def test_injector_corrupts_given_fraction_and_parser_rejects_them() -> None:
    inj = FaultInjector(FaultConfig(corrupt_frames=0.2, seed=3))
    frames = _frames(2000)
    out = b"".join(inj.rx(f) for f in frames)
    got = proto.mcu_parser().feed_raw(out)
    bad = inj.stats.frames_corrupted_rx
    assert 300 < bad < 500
    assert len(got) == len(frames) - bad
    assert {g.raw for g in got} <= set(frames)


def test_injector_drops_bytes_and_delays() -> None:
    inj = FaultInjector(FaultConfig(drop_bytes=0.01, latency_s=0.002, seed=1))
    frames = _frames(1000)
    total = sum(len(f) for f in frames)
    assert all(inj.tx(f, now=1.0) is None for f in frames)
    assert inj.pop_due(1.0019) == b"" and inj.next_due() == pytest.approx(1.002)
    out = inj.pop_due(1.002)
    assert len(out) == total - inj.stats.bytes_dropped_tx
    assert 0.5 * total * 0.01 < inj.stats.bytes_dropped_tx < 2 * total * 0.01
    got = proto.mcu_parser().feed_raw(out)
    assert {g.raw for g in got} <= set(frames) and len(got) > 700


def test_fault_config_validation() -> None:
    with pytest.raises(ValueError, match="fraction"):
        FaultConfig(corrupt_frames=1.5)
    with pytest.raises(ValueError, match="latency"):
        FaultConfig(latency_s=-1.0)


# ---- the emulator on a real pseudo-terminal ---------------------------------------------
class RawClient:
    """A minimal host speaking the protocol through the pty with plain os calls."""

    def __init__(self, device: str) -> None:
        self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.parser = proto.host_parser()
        self.seq = 0

    def send(self, t: proto.MsgType, **fields: object) -> int:
        self.seq += 1
        os.write(self.fd, proto.encode(t, self.seq, **fields))
        return self.seq

    def read(self, timeout: float, until: int | None = None) -> list[proto.Message]:
        """Frames arriving within ``timeout`` s (returns early once one echoes ``until``)."""
        out: list[proto.Message] = []
        end = time.monotonic() + timeout
        while (remaining := end - time.monotonic()) > 0:
            r, _, _ = select.select([self.fd], [], [], remaining)
            if not r:
                break
            try:
                data = os.read(self.fd, 4096)
            except BlockingIOError:
                continue
            if not data:
                raise EOFError("pty hung up")
            out += self.parser.feed(data)
            if until is not None and any(m.echo_seq == until for m in out):
                break
        return out

    def request(self, t: proto.MsgType, timeout: float = 0.5, **fields: object) -> proto.Message:
        seq = self.send(t, **fields)
        for m in self.read(timeout, until=seq):
            if m.echo_seq == seq:
                return m
        raise TimeoutError(f"no reply to {t.name}")

    def close(self) -> None:
        os.close(self.fd)


def _serve(watchdog_periods: int):
    plant = DoubleIntegratorBackend(DT)
    emu = Emulator(plant, DESC, watchdog_periods=watchdog_periods)
    emu.start()
    client = RawClient(emu.device)
    yield emu, client, plant
    client.close()
    emu.stop()


@pytest.fixture
def served():
    """Emulator + raw client, with a tolerant watchdog (50 ms: this box is shared and loaded)."""
    yield from _serve(50)


@pytest.fixture
def strict_served():
    """The spec's 5-period watchdog."""
    yield from _serve(5)


def _hello(client: RawClient) -> proto.Message:
    return client.request(
        proto.MsgType.HELLO, version=1, schema_hash=proto.SCHEMA_HASH, control_period_us=1000
    )


@pytest.mark.timeout(20)
def test_emulator_serves_the_protocol_and_steps_per_command(served) -> None:
    emu, client, plant = served
    assert emu.device.startswith("/dev/pts/")
    assert _hello(client).reply == proto.Reply.OK
    assert client.request(proto.MsgType.ENABLE).mcu_state == S.ENABLED
    q_home = plant.joint_state()[0]
    first = client.request(proto.MsgType.TORQUE, tau=[0.01] * 4)
    # the reply samples the state at the instant the command is applied: before the step
    assert np.allclose(np.asarray(first.counts) * DESC.encoder_resolution, q_home, atol=1e-4)
    for _ in range(9):
        client.request(proto.MsgType.TORQUE, tau=[0.01] * 4)
    st = client.request(proto.MsgType.HEARTBEAT)  # answered after the last step completed
    assert plant.steps == 10 and np.allclose(plant.last_tau, 0.01)
    assert emu.stats().plant_steps == 10
    assert np.all(np.asarray(st.counts) > first.counts[0])  # it moved under +torque


@pytest.mark.timeout(20)
def test_emulator_watchdog_on_stalled_host(strict_served) -> None:
    """The host stops sending: zero torque within the watchdog time, on the emulator's clock."""
    emu, client, _ = strict_served
    _hello(client)
    for _attempt in range(5):  # a loaded machine may itself stall us > 5 ms before we mean to
        client.request(proto.MsgType.DISABLE)
        client.request(proto.MsgType.ENABLE)
        for _ in range(20):
            client.request(proto.MsgType.TORQUE, tau=[0.2] * 4)
            time.sleep(DT / 2)
        before = emu.stats()
        if before.mcu_state == S.ENABLED:
            break
    else:
        pytest.skip("machine too loaded to send 20 commands without a 5 ms gap")
    assert np.allclose(before.applied_torque, 0.2)
    events = [m for m in client.read(0.05) if m.reply == proto.Reply.EVENT]  # stall: 50 ms
    st = emu.stats()
    assert st.watchdog_trips == before.watchdog_trips + 1 and st.mcu_state == S.FAULT
    assert st.applied_torque == (0.0,) * 4
    latency = st.watchdog_latencies_s[-1]
    print(f"watchdog latency (emulator clock): {latency * 1e3:.3f} ms")
    assert 5 * DT < latency <= 6 * DT + 4e-3  # (N, N+1] periods, plus OS wake-up slack
    assert events and events[-1].fault_flags & proto.Fault.WATCHDOG


@pytest.mark.timeout(20)
def test_emulator_rig_faults(served) -> None:
    emu, client, _ = served
    _hello(client)
    client.request(proto.MsgType.ENABLE)
    client.request(proto.MsgType.TORQUE, tau=[0.1] * 4)
    emu.set_drive_alarm(2)
    events = client.read(0.02)
    assert any(m.fault_flags & proto.Fault.DRIVE_ALARM_3 for m in events)
    emu.set_drive_alarm(2, False)
    assert client.request(proto.MsgType.DISABLE).mcu_state == S.DISABLED
    emu.press_estop()
    events = client.read(0.02)
    assert any(m.mcu_state == S.ESTOP for m in events)
    assert client.request(proto.MsgType.ESTOP_CLEAR).reply == proto.Reply.ESTOP_ACTIVE
    emu.release_estop()
    assert client.request(proto.MsgType.ESTOP_CLEAR).mcu_state == S.DISABLED


@pytest.mark.timeout(20)
def test_emulator_frozen_then_killed(served) -> None:
    emu, client, _ = served
    _hello(client)
    emu.freeze()
    client.send(proto.MsgType.HEARTBEAT)
    assert client.read(0.05) == []
    emu.freeze(False)
    assert any(m.type == proto.MsgType.STATE for m in client.read(0.05))  # answers the backlog
    emu.kill()
    with pytest.raises((EOFError, OSError)):
        client.send(proto.MsgType.HEARTBEAT)
        client.read(0.5)


@pytest.mark.timeout(20)
def test_emulator_counts_corrupted_frames() -> None:
    emu = Emulator(
        DoubleIntegratorBackend(DT), DESC, faults=FaultConfig(corrupt_frames=0.3, seed=5)
    )
    emu.start()
    client = RawClient(emu.device)
    try:
        got = 0
        for _ in range(200):
            client.send(proto.MsgType.HEARTBEAT)
            got += len(client.read(0.003))
        time.sleep(0.02)
        got += len(client.read(0.01))
        st = emu.stats()
        assert st.link.frames_corrupted_rx > 30 and st.link.frames_corrupted_tx > 20
        answered = 200 - st.link.frames_corrupted_rx
        assert st.frames_rx == answered
        assert got == answered - st.link.frames_corrupted_tx
        assert client.parser.stats.bad_frames >= 1
    finally:
        client.close()
        emu.stop()
