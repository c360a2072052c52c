"""The emulator on a real pseudo-terminal (each of the three MCUs), and the link fault injector.

The MCU state machine itself is tested in tests/test_firmware_spec.py.
"""

from __future__ import annotations

import os
import select
import time
import tty

import numpy as np
import pytest
from mcu_bench import KINDS, have_firmware_tools

from delta4_env import description
from delta4_env.app.emulation.emulator import Emulator
from delta4_env.app.emulation.faults import FaultConfig, FaultInjector
from delta4_env.app.emulation.toy_plant import DoubleIntegratorBackend
from delta4_env.backends.serial import protocol as proto

DT = 1e-3
DESC = description.load()
S = proto.McuState
NO_TOOLS = have_firmware_tools()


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


def _kind_param(request: pytest.FixtureRequest) -> str:
    kind = request.param
    if kind != "python" and NO_TOOLS:
        pytest.skip(NO_TOOLS)
    return kind


def _serve(kind: str, watchdog_periods: int):
    plant = DoubleIntegratorBackend(DT)
    emu = Emulator(plant, DESC, watchdog_periods=watchdog_periods, mcu=kind)
    emu.start()
    client = RawClient(emu.device)
    yield emu, client, plant
    client.close()
    emu.stop()
    assert emu.error is None, f"emulator thread crashed: {emu.error!r}"


@pytest.fixture(params=KINDS)
def served(request: pytest.FixtureRequest):
    """Emulator + raw client, with a tolerant watchdog (200 ms: this box is shared and loaded)."""
    yield from _serve(_kind_param(request), 200)


@pytest.fixture(params=KINDS)
def strict_served(request: pytest.FixtureRequest):
    """The spec's 5-period watchdog."""
    yield from _serve(_kind_param(request), 5)


def _hello(client: RawClient) -> proto.Message:
    return client.request(
        proto.MsgType.HELLO,
        version=proto.PROTOCOL_VERSION,
        schema_hash=proto.SCHEMA_HASH,
        control_period_us=1000,
    )


def _enable(client: RawClient) -> proto.Message:
    """ENABLE (v4: with a gravity feed-forward), then wait for the brake to release."""
    st = client.request(proto.MsgType.ENABLE, gravity=[0.0] * 4)
    deadline = time.monotonic() + 2.0
    while st.brake not in (proto.Brake.RELEASED, proto.Brake.NONE):
        assert time.monotonic() < deadline, "the brake did not release"
        time.sleep(0.005)
        st = client.request(proto.MsgType.HEARTBEAT)
    return st


def _wait_ticks(emu: Emulator, n: int) -> None:
    t0 = emu.stats().ticks
    deadline = time.monotonic() + 2.0
    while emu.stats().ticks < t0 + n and time.monotonic() < deadline:
        time.sleep(0.002)


@pytest.mark.timeout(20)
def test_plant_runs_on_the_tick_with_the_torque_held(served) -> None:
    """Spec point (e): the plant advances one period per tick under the held torque plus the
    brakes' (v4: no implicit brake), whatever the frames; stale and refused TORQUEs change
    nothing; after the controlled stop the brake holds it."""
    emu, client, plant = served
    assert emu.device.startswith("/dev/pts/")
    assert _hello(client).reply == proto.Reply.OK
    q_home = plant.joint_state()[0]
    _wait_ticks(emu, 20)
    assert np.allclose(plant.joint_state()[0], q_home, atol=1e-4)  # the brakes hold it
    assert _enable(client).mcu_state == S.ENABLED
    first = client.request(proto.MsgType.TORQUE, tau=[0.02] * 4)
    assert np.allclose(np.asarray(first.counts) * DESC.encoder_resolution, q_home, atol=1e-4)
    steps0, ticks0 = emu.stats().plant_steps, emu.stats().ticks
    stale = client.request(proto.MsgType.TORQUE, tau=[-0.4] * 4)  # newer: applied
    assert stale.reply == proto.Reply.OK
    client.seq -= 5
    assert client.request(proto.MsgType.TORQUE, tau=[0.4] * 4).reply == proto.Reply.STALE_SEQ
    client.seq += 10
    assert emu.stats().applied_torque == pytest.approx((-0.4,) * 4)
    _wait_ticks(emu, 30)  # no more commands: the torque is held until the watchdog (200 ms)
    st = emu.stats()
    assert st.mcu_state == S.ENABLED
    assert st.plant_steps - steps0 == pytest.approx(st.ticks - ticks0, abs=2)
    assert st.torque_commands == 2
    q_now = client.request(proto.MsgType.HEARTBEAT).counts
    assert np.all(np.asarray(q_now) < first.counts[0])  # it moved under the held -0.4 N*m
    client.request(proto.MsgType.DISABLE)  # the controlled stop: decelerate, brake, servo off
    deadline = time.monotonic() + 3.0
    while client.request(proto.MsgType.HEARTBEAT).mode != proto.Mode.OFF:
        assert time.monotonic() < deadline, "the controlled stop did not end"
        time.sleep(0.01)
    q_braked = plant.joint_state()[0]
    _wait_ticks(emu, 20)
    assert np.allclose(plant.joint_state()[0], q_braked, atol=1e-4)  # braked (its play)


@pytest.mark.timeout(20)
def test_emulator_watchdog_on_stalled_host(strict_served) -> None:
    """The host stops sending after one command: zero torque after (N, N+1] periods on the
    emulator's clock. One command arms the watchdog, so no earlier gap can trip it (no retry,
    no skip); the bound allows for the emulator's own scheduling: the trip comes at the first
    tick more than N periods after the command, however late that tick runs."""
    emu, client, _ = strict_served
    _hello(client)
    _enable(client)
    cmd = client.request(proto.MsgType.TORQUE, tau=[0.2] * 4)
    assert cmd.reply == proto.Reply.OK and cmd.mcu_state == S.ENABLED
    events = [m for m in client.read(0.05) if m.reply == proto.Reply.EVENT]  # stall: 50 ms
    st = emu.stats()
    assert st.watchdog_trips == 1 and st.mcu_state == S.FAULT
    (latency,) = st.watchdog_latencies_s
    ev = events[0]  # then the stop's own EVENTs (the brake engaging)
    assert ev.fault_flags & proto.Fault.WATCHDOG and ev.mode == proto.Mode.STOP
    assert (ev.mcu_time_us - cmd.mcu_time_us) * 1e-6 == pytest.approx(latency, abs=1e-6)
    print(f"watchdog latency ({st.mcu_kind}, emulator clock): {latency * 1e3:.3f} ms")
    assert latency > 5 * DT
    assert latency <= 6 * DT or st.ticks_late_max_s > 0  # a late tick is the only excuse
    assert latency <= 6 * DT + st.ticks_late_max_s + 1e-6


@pytest.mark.timeout(20)
def test_emulator_rig_faults(served) -> None:
    emu, client, _ = served
    _hello(client)
    _enable(client)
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
@pytest.mark.parametrize("kind", KINDS)
def test_emulator_counts_corrupted_frames(kind: str) -> None:
    if kind != "python" and NO_TOOLS:
        pytest.skip(NO_TOOLS)
    emu = Emulator(
        DoubleIntegratorBackend(DT), DESC, faults=FaultConfig(corrupt_frames=0.3, seed=5), mcu=kind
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
        # a hit on a SYNC byte is skipped, not counted: at most one bad frame per corruption
        assert 0 < st.bad_frames_rx <= st.link.frames_corrupted_rx + 2
        assert got == answered - st.link.frames_corrupted_tx
        assert client.parser.stats.bad_frames >= 1
    finally:
        client.close()
        emu.stop()
