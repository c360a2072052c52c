"""The serial transport: a pyserial port read and written with deadlines, never blocking forever.

pyserial opens and configures the port (raw 8N1, exclusive, any baud rate: a pty ignores it);
reads and writes then go through ``select`` on its file descriptor so that every call is bounded
by a deadline on :func:`time.perf_counter`. A hang-up (device unplugged, emulator killed, pty
closed) raises :class:`LinkError` at once.
"""

from __future__ import annotations

import contextlib
import os
import select
import time

from delta4_env.errors import BackendError

try:
    import serial
except ModuleNotFoundError:  # pragma: no cover - pyserial is the 'hardware' extra
    serial = None


class LinkError(BackendError):
    """The serial link is dead or unusable."""


class SerialLink:
    """One open serial port. Not thread-safe."""

    def __init__(self, port: str, baudrate: int = 2_000_000) -> None:
        self.port = port
        self.baudrate = int(baudrate)
        self._serial: serial.Serial | None = None
        self._fd = -1
        self.bytes_out = 0
        self.bytes_in = 0

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def open(self) -> None:
        if serial is None:
            raise LinkError("the serial backend needs pyserial: pip install 'delta4[hardware]'")
        if self._serial is not None:
            return
        try:
            ser = serial.Serial(self.port, self.baudrate, timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open serial port {self.port}: {exc}") from None
        with contextlib.suppress(serial.SerialException, OSError):
            ser.reset_input_buffer()  # stale frames of an earlier session
        self._serial = ser
        self._fd = ser.fileno()
        os.set_blocking(self._fd, False)

    def close(self) -> None:
        ser, self._serial, self._fd = self._serial, None, -1
        if ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                ser.close()

    def _require(self) -> int:
        if self._serial is None:
            raise LinkError(f"serial port {self.port} is not open")
        return self._fd

    def write(self, data: bytes, deadline: float) -> None:
        """Write all of ``data`` before ``deadline`` or raise LinkError."""
        fd = self._require()
        view = memoryview(data)
        while view:
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                n = 0
            except OSError as exc:
                raise LinkError(f"serial link {self.port} lost on write: {exc}") from None
            view = view[n:]
            self.bytes_out += n
            if view:
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    raise LinkError(
                        f"serial link {self.port}: write stalled (output buffer full): "
                        "the MCU is not reading"
                    )
                select.select([], [fd], [], remaining)

    def read(self, deadline: float) -> bytes:
        """Bytes available now, or the first ones to arrive before ``deadline`` (else b"").

        The port is in VMIN=0 mode, where an empty read means 'nothing yet'; only an empty read
        *after select reported the fd readable* is a hang-up.
        """
        fd = self._require()
        while True:
            remaining = max(0.0, deadline - time.perf_counter())
            try:
                readable, _, _ = select.select([fd], [], [], remaining)
            except (OSError, ValueError) as exc:
                raise LinkError(f"serial link {self.port} lost: {exc}") from None
            if not readable:
                return b""
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                continue
            except OSError as exc:
                raise LinkError(f"serial link {self.port} lost on read: {exc}") from None
            if not data:
                raise LinkError(
                    f"serial link {self.port} hung up (device disconnected or emulator gone)"
                )
            self.bytes_in += len(data)
            return data
