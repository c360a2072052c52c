"""The EPISODE frame (docs/protocol.md section 17): the episode seed, to an emulated plant only.

A real rig's plant has nothing to seed; an emulated one draws each episode's quantities (torque
ripple phases, encoder noise) from the episode seed, as the simulation does
(:data:`delta4_env.plant_spec.SEED_RULE`). The host sends EPISODE only to an MCU whose
HELLO_ACK reported ``simulated`` = 1; the emulator's board takes it out of the byte stream
before the MCU's receiver, so no MCU state machine ever sees it. Same framing as every frame::

    A5 5A | LEN = 9 | TYPE = 0x7F | SEQ u16 | seed u32 | flags u8 | start_tick u32 | CRC32

``flags`` bit 0: the seed is given (else the plant draws from fresh entropy). ``start_tick``:
when the episode's first period begins: :data:`START_NOW` (the host's law: the next tick), or
the run tick of an on-board run (docs/protocol.md section 16) whose REPORT marks it.
"""

from __future__ import annotations

import dataclasses
import struct

from delta4_env.backends.serial.protocol import CRC, HEADER, HEADER_SIZE, SYNC, crc32, frame

EPISODE = 0x7F  # host -> board; the top of the host range, outside the MCU's message table
PAYLOAD = struct.Struct("<IBI")
SIZE = PAYLOAD.size  # 9
FRAME_SIZE = HEADER_SIZE + SIZE + CRC.size  # 19
PREFIX = SYNC + bytes([SIZE, EPISODE])  # what starts every EPISODE frame
START_NOW = 0xFFFFFFFF
SEED_GIVEN = 1


@dataclasses.dataclass(frozen=True)
class EpisodeFrame:
    """A decoded EPISODE: the seed (None: not given) and where the episode starts."""

    seed: int | None
    start_tick: int = START_NOW

    @property
    def starts_now(self) -> bool:
        return self.start_tick == START_NOW


def encode_episode(seq: int, seed: int | None, start_tick: int = START_NOW) -> bytes:
    """One EPISODE frame; ``seed`` must fit a u32 (None: not given)."""
    if seed is not None and not (isinstance(seed, int) and 0 <= seed <= 0xFFFFFFFF):
        raise ValueError(f"episode seed must be an integer 0..2**32-1 or None, got {seed!r}")
    if not 0 <= start_tick <= 0xFFFFFFFF:
        raise ValueError(f"start_tick must be a u32, got {start_tick!r}")
    flags = SEED_GIVEN if seed is not None else 0
    return frame(EPISODE, seq, PAYLOAD.pack(seed or 0, flags, start_tick))


def decode_episode(payload: bytes) -> EpisodeFrame:
    seed, flags, start = PAYLOAD.unpack(payload)
    return EpisodeFrame(seed if flags & SEED_GIVEN else None, start)


def parse_at(buf: bytes | bytearray, j: int) -> EpisodeFrame | None:
    """The EPISODE frame starting at ``buf[j]`` (``PREFIX`` there, FRAME_SIZE bytes present),
    or None when its CRC is wrong."""
    body = bytes(buf[j + len(SYNC) : j + HEADER_SIZE + SIZE])
    (crc,) = CRC.unpack_from(buf, j + HEADER_SIZE + SIZE)
    if crc32(body) != crc:
        return None
    return decode_episode(body[HEADER.size :])


__all__ = [
    "EPISODE",
    "FRAME_SIZE",
    "PREFIX",
    "START_NOW",
    "EpisodeFrame",
    "decode_episode",
    "encode_episode",
    "parse_at",
]
