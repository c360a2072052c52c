"""Link fault injection for the emulator: dropped bytes, corrupted frames, added latency.

Faults act on the bytes between the pseudo-terminal and the emulated MCU, in both directions
(latency only on MCU -> host, so it lengthens the round trip). The rig-side faults (e-stop
button, drive alarms, a hung MCU) are methods of :class:`~.emulator.Emulator`.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import random

from delta4_env.backends.serial.protocol import mcu_parser


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """What goes wrong on the link. Fractions are probabilities in [0, 1]."""

    drop_bytes: float = 0.0  # each byte, either direction, is lost with this probability
    corrupt_frames: float = 0.0  # this fraction of frames, each direction, gets one byte changed
    latency_s: float = 0.0  # added to every MCU -> host frame
    seed: int | None = 0

    def __post_init__(self) -> None:
        for name in ("drop_bytes", "corrupt_frames"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a fraction in [0, 1], got {v!r}")
        if not (math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= 10.0):
            raise ValueError(f"latency must be within 0..10 s, got {self.latency_s!r}")

    @property
    def active(self) -> bool:
        return bool(self.drop_bytes or self.corrupt_frames or self.latency_s)


@dataclasses.dataclass
class FaultStats:
    frames_corrupted_rx: int = 0
    frames_corrupted_tx: int = 0
    bytes_dropped_rx: int = 0
    bytes_dropped_tx: int = 0
    frames_delayed: int = 0


class FaultInjector:
    """Mangles the host -> MCU byte stream and delays/mangles MCU -> host frames."""

    def __init__(self, config: FaultConfig | None = None) -> None:
        self.config = config or FaultConfig()
        self.stats = FaultStats()
        self._rng = random.Random(self.config.seed)
        self._splitter = mcu_parser()  # finds frame boundaries in the (clean) host stream
        self._queue: collections.deque[tuple[float, bytes]] = collections.deque()

    def _mangle(self, data: bytes, corrupt: bool) -> tuple[bytes, int, int]:
        """(new bytes, 1 if a byte was changed, number of bytes dropped)."""
        cfg, rng = self.config, self._rng
        changed = 0
        if corrupt and data and rng.random() < cfg.corrupt_frames:
            b = bytearray(data)
            i = rng.randrange(len(b))
            b[i] ^= rng.randrange(1, 256)
            data = bytes(b)
            changed = 1
        dropped = 0
        if cfg.drop_bytes:
            kept = bytes(x for x in data if rng.random() >= cfg.drop_bytes)
            dropped = len(data) - len(kept)
            data = kept
        return data, changed, dropped

    def rx(self, data: bytes) -> bytes:
        """Host -> MCU bytes, after the link's faults."""
        cfg = self.config
        if not (cfg.drop_bytes or cfg.corrupt_frames):
            return data
        out = []
        for f in self._splitter.feed_raw(data):
            mangled, changed, dropped = self._mangle(f.raw, corrupt=True)
            self.stats.frames_corrupted_rx += changed
            self.stats.bytes_dropped_rx += dropped
            out.append(mangled)
        return b"".join(out)

    def tx(self, frame: bytes, now: float) -> bytes | None:
        """MCU -> host frame: the bytes to write now, or None if it was queued (latency)."""
        mangled, changed, dropped = self._mangle(frame, corrupt=True)
        self.stats.frames_corrupted_tx += changed
        self.stats.bytes_dropped_tx += dropped
        if self.config.latency_s > 0.0:
            self._queue.append((now + self.config.latency_s, mangled))
            self.stats.frames_delayed += 1
            return None
        return mangled

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def pop_due(self, now: float) -> bytes:
        """Delayed MCU -> host bytes whose time has come."""
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(self._queue.popleft()[1])
        return b"".join(out)
