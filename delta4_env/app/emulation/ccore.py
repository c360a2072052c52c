"""The C core (``firmware/``, host build) as an :class:`~.mcu.McuCore`, through ctypes.

``CMcu(config)`` builds the shared library if needed (:mod:`.firmware_build`, zig from PyPI),
loads a private copy of it (its globals, the mailbox and the core, are then this instance's
own, so several C MCUs can live in one process) and serves the mailbox protocol of
:mod:`.mailbox` in-process.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import tempfile

from delta4_env.app.emulation.firmware_build import host_library
from delta4_env.app.emulation.mailbox import LAYOUT, MAGIC, Mailbox, MailboxMcu
from delta4_env.app.emulation.mcu import McuConfig

ENTRIES = ("d4_mb_init", "d4_mb_poll", "d4_mb_tick", "d4_mb_plant_fault")


class CMcu(MailboxMcu):
    """The C core behind the mailbox board, on this machine's CPU."""

    kind = "c"

    def __init__(self, config: McuConfig) -> None:
        super().__init__(config)
        src = host_library()
        fd, self._copy = tempfile.mkstemp(prefix="d4fw-", suffix=".so")
        os.close(fd)
        shutil.copyfile(src, self._copy)
        try:
            self._lib = ctypes.CDLL(self._copy)
        finally:
            os.unlink(self._copy)  # the mapping stays; nothing left on disk
        layout = tuple((ctypes.c_uint32 * 8).in_dll(self._lib, "d4_mb_layout"))
        if layout != LAYOUT:
            raise RuntimeError(f"mailbox layout mismatch: library {layout}, host {LAYOUT}")
        self._mb = Mailbox.in_dll(self._lib, "d4_mailbox")
        self._base = ctypes.addressof(self._mb)
        self._fns = {}
        for name in ENTRIES:
            fn = getattr(self._lib, name)
            fn.restype = ctypes.c_int if name == "d4_mb_init" else None
            fn.argtypes = []
            self._fns[name] = fn
        self._start()
        if self._mb.magic != MAGIC:
            raise RuntimeError("mailbox magic missing after d4_mb_init")

    def _write(self, offset: int, data: bytes) -> None:
        ctypes.memmove(self._base + offset, data, len(data))

    def _read(self, offset: int, size: int) -> bytes:
        return ctypes.string_at(self._base + offset, size)

    def _call(self, name: str) -> int:
        rc = self._fns[name]()
        return 0 if rc is None else int(rc)

    def close(self) -> None:
        """Drop the library (dlclose happens when the last reference goes)."""
        with contextlib.suppress(AttributeError):
            del self._fns, self._mb, self._lib
