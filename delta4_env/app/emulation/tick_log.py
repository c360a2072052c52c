"""``delta4 hil --log FILE.csv``: one CSV row per tick of the emulated rig, to measure sag.

Columns: ``time_s`` (the emulator's clock since start), ``state`` and ``mode`` (the MCU's, as
names), ``brake`` (the MCU's brake state), ``brake_out`` (1: coil energised), ``gripping`` (1:
the emulated disc holds), ``q1..q4`` (rad, the plant's joints), ``tau1..tau4`` (N*m, the torque
the MCU outputs). Rows are buffered and flushed every 0.1 s of ticks and at close, so a killed
host loses nothing; a killed emulator loses at most that.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

from delta4_env.backends.serial.protocol import Brake, McuState, Mode

HEADER = "time_s,state,mode,brake,brake_out,gripping,q1,q2,q3,q4,tau1,tau2,tau3,tau4\n"
FLUSH_EVERY = 100


class TickLog:
    """Append one row per tick to ``path`` (created or truncated)."""

    def __init__(self, path: str) -> None:
        try:
            self._f: io.TextIOBase = open(path, "w", encoding="utf-8")  # noqa: SIM115
        except OSError as exc:
            raise ValueError(f"log: cannot write {path!r} ({exc.strerror})") from None
        self._f.write(HEADER)
        self._rows = 0

    def row(
        self,
        t: float,
        state: int,
        mode: int,
        brake: int,
        brake_out: bool,
        gripping: bool,
        q: Sequence[float],
        tau: Sequence[float],
    ) -> None:
        qs = ",".join(f"{float(x):.7f}" for x in q)
        ts = ",".join(f"{float(x):.5f}" for x in tau)
        self._f.write(
            f"{t:.6f},{McuState(state).name},{Mode(mode).name},{Brake(brake).name},"
            f"{int(brake_out)},{int(gripping)},{qs},{ts}\n"
        )
        self._rows += 1
        if self._rows % FLUSH_EVERY == 0:
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()
