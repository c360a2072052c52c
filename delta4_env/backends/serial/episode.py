"""The EPISODE frame (docs/protocol.md section 18): the episode, to an emulated plant only.

A real rig's plant has nothing to seed or reset; an emulated one draws each episode's
quantities (torque-ripple phases, encoder noise) from the episode seed, as the simulation does
(:data:`delta4_env.plant_spec.SEED_RULE`), and starts each episode from its power-on state, so
that an episode is a function of its seed alone. The host sends EPISODE only to an MCU whose
HELLO_ACK reported ``simulated`` = 1; the emulator's board takes it out of the byte stream
before the MCU's receiver, so no MCU state machine ever sees it. Same framing as every frame::

    A5 5A | LEN = 9 | TYPE = 0x7F | SEQ u16 | seed u32 | flags u8 | start_tick u32 | CRC32

``flags`` bit 0 (SEED_GIVEN): the seed is given (else the plant draws from fresh entropy);
bit 1 (RESTART): the plant goes back to its power-on state (at rest at its initial pose, brakes
engaged) and is held there, not integrated, until the MCU applies its first command (a fresh
TORQUE, or the first tick of a run), so that the host's round trips before it (ENABLE, LAW,
the reference's prefill) do not move it by a wall-clock-dependent amount. Sent only while the
MCU's drives are off. ``start_tick``: when the episode's clock (an actuator fault's time)
starts: :data:`START_NOW` (the next tick: the law on the host), :data:`START_LATER` (a later
EPISODE says), or the run tick of an on-board run (section 16) whose REPORT marks it.
"""

from __future__ import annotations

import dataclasses
import struct
import time
from typing import Any

import numpy as np

from delta4_env.backends.serial.approach import lead_in
from delta4_env.backends.serial.protocol import (
    CRC,
    HEADER,
    HEADER_SIZE,
    SYNC,
    McuState,
    Mode,
    MsgType,
    crc32,
    encode,
    frame,
)
from delta4_env.errors import BackendError

EPISODE = 0x7F  # host -> board; the top of the host range, outside the MCU's message table
PAYLOAD = struct.Struct("<IBI")
SIZE = PAYLOAD.size  # 9
FRAME_SIZE = HEADER_SIZE + SIZE + CRC.size  # 19
PREFIX = SYNC + bytes([SIZE, EPISODE])  # what starts every EPISODE frame
START_NOW = 0xFFFFFFFF
STOP_WAIT = 1.0  # s: the longest controlled stop awaited before a RESTART (~0.2-0.5 s)
START_LATER = 0xFFFFFFFE
SEED_GIVEN = 1
RESTART = 2


@dataclasses.dataclass(frozen=True)
class EpisodeFrame:
    """A decoded EPISODE: the seed (None: not given), where the episode's clock starts, and
    whether the plant restarts from its power-on state."""

    seed: int | None
    start_tick: int = START_NOW
    restart: bool = False


def encode_episode(
    seq: int, seed: int | None, start_tick: int = START_NOW, restart: bool = False
) -> bytes:
    """One EPISODE frame; ``seed`` must fit a u32 (None: not given)."""
    if seed is not None and not (isinstance(seed, int) and 0 <= seed <= 0xFFFFFFFF):
        raise ValueError(f"episode seed must be an integer 0..2**32-1 or None, got {seed!r}")
    if not 0 <= start_tick <= 0xFFFFFFFF:
        raise ValueError(f"start_tick must be a u32, got {start_tick!r}")
    flags = (SEED_GIVEN if seed is not None else 0) | (RESTART if restart else 0)
    return frame(EPISODE, seq, PAYLOAD.pack(seed or 0, flags, start_tick))


def decode_episode(payload: bytes) -> EpisodeFrame:
    seed, flags, start = PAYLOAD.unpack(payload)
    return EpisodeFrame(seed if flags & SEED_GIVEN else None, start, bool(flags & RESTART))


def parse_at(buf: bytes | bytearray, j: int) -> EpisodeFrame | None:
    """The EPISODE frame starting at ``buf[j]`` (``PREFIX`` there, FRAME_SIZE bytes present),
    or None when its CRC is wrong."""
    body = bytes(buf[j + len(SYNC) : j + HEADER_SIZE + SIZE])
    (crc,) = CRC.unpack_from(buf, j + HEADER_SIZE + SIZE)
    if crc32(body) != crc:
        return None
    return decode_episode(body[HEADER.size :])


@dataclasses.dataclass(frozen=True)
class McuPlant:
    """The plant an MCU reports in its HELLO_ACK (protocol v4): ``simulated`` (an emulator;
    a real board reports False and the label "real rig"), its label and the 32-bit hash of its
    specification (:meth:`delta4_env.plant_spec.PlantSpec.hash`)."""

    simulated: bool
    label: str
    hash: int


def plant_of(info: Any) -> McuPlant | None:
    """The plant report of a handshake's :class:`~.channel.McuInfo` (None: the MCU speaks a
    protocol without one)."""
    simulated = getattr(info, "simulated", None)
    if simulated is None or getattr(info, "version", 4) < 4:
        return None
    label = getattr(info, "plant_label", "")
    if isinstance(label, bytes):
        label = label.rstrip(b"\0").decode("utf-8", errors="replace")
    return McuPlant(bool(simulated), str(label), int(getattr(info, "plant_hash", 0)))


def _check_seed(seed: int | None) -> None:
    if seed is not None and not 0 <= seed <= 0xFFFFFFFF:
        raise ValueError(
            f"reset: the episode seed {seed} does not fit the 32 bits an emulated plant takes"
        )


def send_episode(
    channel: Any, seed: int | None, start_tick: int = START_NOW, restart: bool = False
) -> None:
    """Send one EPISODE frame on a :class:`~.channel.McuChannel` (its SEQ counter, its link).
    A seed that does not fit 32 bits is a ValueError naming it (the plant could not follow)."""
    _check_seed(seed)
    channel.seq = (channel.seq + 1) & 0xFFFF
    data = encode_episode(channel.seq, seed, start_tick, restart)
    channel.link.write(data, time.perf_counter() + channel.timeout)
    channel.frames_sent += 1


def restart_plant(channel: Any, seed: int | None, period_us: int, timeout: float) -> None:
    """EPISODE(RESTART) to an emulated plant, then wait for an encoder sample taken after it
    (the host's approach starts from the pose the MCU reports).

    EPISODE and a HEARTBEAT go in one write: the HEARTBEAT's STATE is stamped no earlier than
    the restart. A STATE stamped a period later, then one stamped later still (another read of
    the emulator's, with its tick check between), carries counts sampled after the restart."""
    _check_seed(seed)
    channel.seq = (channel.seq + 1) & 0xFFFF
    data = encode_episode(channel.seq, seed, START_LATER, restart=True)
    channel.seq = (channel.seq + 1) & 0xFFFF
    data += encode(MsgType.HEARTBEAT, channel.seq)
    deadline = time.perf_counter() + timeout
    channel.link.write(data, deadline)
    channel.frames_sent += 2
    first = _state(channel, channel.seq, deadline)
    stamp = (first.mcu_time_us + 2 * period_us) & 0xFFFFFFFF
    later = None
    while True:
        st = _state(channel, channel.send(MsgType.HEARTBEAT), deadline)
        if later is None:
            if _not_before(st.mcu_time_us, stamp):
                later = st.mcu_time_us
        elif st.mcu_time_us != later:
            return
        time.sleep(period_us * 1e-6)


def _not_before(t: int, ref: int) -> bool:
    return ((t - ref) & 0xFFFFFFFF) < 0x80000000


def _state(channel: Any, seq: int, deadline: float) -> Any:
    st = channel.await_frame(lambda m: m.type == MsgType.STATE and m.echo_seq == seq, deadline)
    if st is None:
        raise BackendError(
            f"serial link {channel.port}: no STATE while the emulated plant restarted"
        )
    return st


class EpisodeStart:
    """The episode-start part of :class:`~.backend.SerialBackend`: the state's age, the lead-in
    onto a moving start, the EPISODE frame."""

    mcu_plant: McuPlant | None
    control_dt: float
    _ch: Any
    _onboard: Any

    @property
    def state_delay(self) -> int:
        """1 with the law on the host (a STATE carries the encoders of the tick before the
        TORQUE it answers acts), 0 with the law on the MCU (a REPORT is its tick's own)."""
        return 0 if self._onboard is not None else 1

    @property
    def _emulated(self) -> bool:
        return self.mcu_plant is not None and self.mcu_plant.simulated

    def _episode_frame(self, seed: int | None, start_tick: int = START_NOW) -> None:
        """An emulated plant learns when the episode starts (docs/protocol.md section 18); a
        real rig is never sent one."""
        if self._emulated:
            send_episode(self._ch, seed, start_tick)

    def _restart_plant(self, seed: int | None) -> bool:
        """An emulated plant back at its power-on state for a new episode (with the drives
        off; then the host approaches from there); True if it was one."""
        if not self._emulated:
            return False
        if self._ch.mcu_state == McuState.ENABLED:  # drives off before the plant is reset
            if self.state.name == "ACTIVE":  # type: ignore[attr-defined]
                self.deactivate()  # type: ignore[attr-defined]
            else:
                self._command(MsgType.DISABLE)  # type: ignore[attr-defined]
        self._await_stop()
        period = round(self.control_dt * 1e6)
        restart_plant(self._ch, seed, period, max(1.0, self._ch.timeout))
        return True

    def _await_stop(self) -> None:
        """Until the MCU's controlled stop (protocol v4, section 8b) is over: the plant is not
        put back under a stop that still watches its brake."""
        end = time.perf_counter() + STOP_WAIT
        st = self._poll()  # type: ignore[attr-defined]
        while getattr(st, "mode", Mode.OFF) == Mode.STOP and time.perf_counter() < end:
            time.sleep(0.005)
            st = self._poll()  # type: ignore[attr-defined]

    def _lead_in(self, episode: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The lead-in onto a start that moves (:func:`.approach.lead_in`), or None."""
        ref = episode.reference
        ddq = ref.ddq[0] if ref is not None else np.zeros(4)
        lead = lead_in(episode.q, episode.dq, ddq, self.control_dt)
        return lead if len(lead[0]) else None


__all__ = [
    "EPISODE",
    "FRAME_SIZE",
    "PREFIX",
    "START_NOW",
    "EpisodeFrame",
    "EpisodeStart",
    "McuPlant",
    "decode_episode",
    "encode_episode",
    "parse_at",
    "plant_of",
    "send_episode",
]
