"""Silence C-level output (PyBullet prints banners there, which would corrupt ``--json``)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_stdout(stderr: bool = True) -> Iterator[None]:
    """Redirect file descriptor 1 (and 2) to /dev/null for the duration of the block."""
    streams = [sys.stdout] + ([sys.stderr] if stderr else [])
    fds = []
    for stream in streams:
        try:
            stream.flush()
            fds.append(stream.fileno())
        except (AttributeError, OSError, ValueError):  # no real file descriptor (captured)
            pass
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as devnull:
            for fd in fds:
                os.dup2(devnull.fileno(), fd)
        yield
    finally:
        _flush_c_stdio()  # C's buffered stdout would otherwise print the banner at exit
        for fd, old in zip(fds, saved, strict=True):
            os.dup2(old, fd)
            os.close(old)


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass
